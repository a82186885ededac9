"""Per-agent controller periods of a multi-rate run, from the run metadata (issue 27).

The runners write the run-metadata key ``agent_periods`` -- JSON ``{agent: [period, phase]}``, whole
base steps -- only when some agent's period is not 1 (a single-rate log has no such key and stays
byte-identical to the logs before multi-rate runs). Agent i's controller acts at base step k iff
``k >= phase`` and ``(k - phase) % period == 0``; between its updates its ``u`` and its exchanged value
are held. Agents absent from the key have period 1 and phase 0.
"""
from __future__ import annotations

import json
from collections.abc import Iterable

import numpy as np

from .errors import LogError

__all__ = ["AGENT_PERIODS_KEY", "parse_agent_periods", "update_steps"]

AGENT_PERIODS_KEY = "agent_periods"


def parse_agent_periods(raw: str | None, agents: Iterable[str], where: str = "<log>") -> dict[str, tuple[int, int]]:
    """``{agent: (period, phase)}`` for every agent of ``agents`` (and any other agent the key names);
    ``(1, 0)`` where the key is absent. A malformed key raises :class:`cosim.log.LogError`."""
    out = {str(a): (1, 0) for a in agents}
    if raw in (None, ""):
        return out
    try:
        data = json.loads(raw)
        if not isinstance(data, dict):
            raise ValueError("not a JSON object")
        for a, v in data.items():
            q, m = (int(v[0]), int(v[1])) if isinstance(v, list) else (int(v), 0)
            if q < 1 or m < 0:
                raise ValueError(f"agent {a}: period {q} must be >= 1 and phase {m} >= 0")
            out[str(a)] = (q, m)
    except (ValueError, TypeError, IndexError) as exc:
        raise LogError(f"{where}: run metadata {AGENT_PERIODS_KEY} = {raw!r} is not "
                       f"{{agent: [period, phase]}}: {exc}") from None
    return out


def update_steps(period: int, phase: int, steps: int) -> np.ndarray:
    """The base steps ``k < steps`` at which an agent with this period and phase acts (its update instants)."""
    return np.arange(phase, max(int(steps), phase), period, dtype=np.int64)
