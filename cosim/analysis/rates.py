"""Multi-rate runs in the analysis: each agent's period, its update instants, and the common-rate note.

A multi-rate log has the run-metadata key ``agent_periods`` (:mod:`cosim.log.periods`): agent i's
controller acts at base step k iff ``k >= phase_i`` and ``(k - phase_i) % period_i == 0``. How the
analysis treats the samples (stated in ``docs/ARCHITECTURE.md``, section Log):

* the plants are stepped at every base step, so ``x`` (and ``y``) are fresh at every logged sample:
  the hull distance, ``||xi||`` and the verdict are computed at every logged sample, as for a
  single-rate run;
* ``u_i`` and the exchanged value ``v_i`` change only at agent i's **own update instants** (its acting
  base steps); a logged sample between two of them is the held value (ZOH), not a new measurement.
  The analysis counts each agent's update instants within the recorded steps and checks that its
  logged ``u`` changes only across samples that contain one of them (``u_changes_between_updates``,
  0 for a correct log);
* the residual-set bounds of Theorems 2-4 are bounds of the continuous-time laws, i.e. every agent
  at a common (vanishing) sampling step. When the agents run at different periods the run departs
  from that assumption: every bound row gets ``assumes`` saying so, and the ``rates`` section a note.
"""
from __future__ import annotations

import tomllib
from typing import Any

import numpy as np
from pydantic import ValidationError

from cosim.analysis.textfmt import table_text, wrap
from cosim.log import RunLog
from cosim.log.periods import update_steps
from cosim.manipulators.spec import ManipulatorSpec
from cosim.multirate import Window, acting_steps, step_windows

__all__ = ["COMMON_RATE_ASSUMPTION", "advisor_verdict", "annotate_followers", "column_rate_meta", "mark_bounds",
           "rates_lines", "rates_section"]

COMMON_RATE_ASSUMPTION = ("a common sampling rate for every agent (the continuous-time law, every agent "
                          "updated at every step)")


def _u_check(log: RunLog, agent: str, h_ns: int, period: int, phase: int,
             acts: list[int] | None = None) -> dict[str, Any]:
    """Update instants within the logged span and logged changes of ``u`` that no update explains (``acts``:
    the agent's acting steps when ``rate`` windows re-time it, :func:`cosim.multirate.acting_steps`)."""
    if not log.has(agent, "u"):
        return {"u_samples": 0, "u_changes": None, "u_changes_between_updates": None}
    t_ns, U = log.signals(agent, "u")
    k = np.asarray(t_ns, dtype=np.int64) // h_ns
    if k.size < 2:
        return {"u_samples": int(k.size), "u_changes": 0, "u_changes_between_updates": 0}
    changed = np.any(U[1:] != U[:-1], axis=1)
    # an update instant j with k_prev < j <= k_cur explains a change between the two samples
    first = np.maximum(k[:-1] + 1 - phase, 0)
    last = k[1:] - phase
    if acts is not None:
        a = np.asarray(acts, dtype=np.int64)
        n_upd = np.searchsorted(a, k[1:], side="right") - np.searchsorted(a, k[:-1], side="right")
    else:
        n_upd = np.where(last >= 0, last // period - (first + period - 1) // period + 1, 0)
    return {"u_samples": int(k.size), "u_changes": int(changed.sum()),
            "u_changes_between_updates": int(np.sum(changed & (n_upd <= 0)))}


def _rate_windows(log: RunLog, h_ns: int) -> dict[str, list[Window]]:
    """The ``rate`` manipulator windows of the log's scenario (:mod:`cosim.manipulators.rate`), in base steps;
    ``{}`` when it has none (or its scenario text does not read: its tables are then not judged here)."""
    try:
        tables = tomllib.loads(log.scenario_text or "").get("manipulators") or []
        specs = [ManipulatorSpec.model_validate(t) for t in tables if isinstance(t, dict) and t.get("kind") == "rate"]
    except (tomllib.TOMLDecodeError, ValidationError):
        return {}
    return step_windows(specs, h_ns)


def rates_section(log: RunLog, h_ns: int | None, steps: int | None = None) -> dict[str, Any]:
    """The ``rates`` part of an analysis: empty for a single-rate log (no ``agent_periods`` key). ``steps``:
    the run's planned steps (the controllers act at k = 0 .. steps - 1); an incomplete log counts the update
    instants before its last recorded step only."""
    if not log.multirate or not h_ns:
        return {}
    periods = log.agent_periods
    if steps is None or not log.complete:  # the steps that ran: up to the last recorded one
        last = max((int(log.signals(a, s)[0][-1]) for a in log.agents for s in log.agent_signals(a)
                    if log.signals(a, s)[0].size), default=0)
        steps = min(last // h_ns, steps) if steps is not None else last // h_ns
    agents: dict[str, Any] = {}
    groups: dict[int, list[str]] = {}
    windows = _rate_windows(log, h_ns)
    for a, (q, m) in periods.items():
        # through step `steps` itself: the last recorded step's command is computed (and logged) too
        acts = acting_steps(q, m, windows[a], steps + 1) if a in windows else None
        n_updates = sum(k < steps for k in acts) if acts is not None else int(update_steps(q, m, steps).size)
        agents[a] = {"period": q, "phase": m, "period_s": q * h_ns * 1e-9, "updates": n_updates,
                     **_u_check(log, a, h_ns, q, m, acts)}
        if a in windows:  # re-timed over windows (rate manipulators): the update instants count them
            agents[a]["rate_windows"] = [[k0, k1, pq, pm] for k0, k1, pq, pm in windows[a]]
        groups.setdefault(q, []).append(a)
    slow = max(periods, key=lambda a: periods[a][0])
    note = (f"the agents run at {len(groups)} different periods ("
            + "; ".join(f"{q} base step{'s' if q > 1 else ''} = {q * h_ns * 1e-9:.4g} s: {', '.join(g)}"
                        for q, g in sorted(groups.items()))
            + f"); the theorems' residual-set bounds assume {COMMON_RATE_ASSUMPTION}: this run departs from that "
            f"assumption (slowest agent {slow} holds its u and its exchanged value for "
            f"{periods[slow][0] * h_ns * 1e-9:.4g} s), so a bound is a reference here, not a guarantee")
    return {"common_rate": False, "base_step_s": h_ns * 1e-9, "steps": int(steps), "agents": agents,
            "advisor": advisor_verdict(log),
            "groups": {str(q): g for q, g in sorted(groups.items())}, "note": note,
            "held_values": "x and y are fresh at every base step (the plants step every h); u and v of agent i "
                           "change only at its own update instants and are held (ZOH) between them"}


def advisor_verdict(log: RunLog) -> dict[str, Any]:
    """The per-agent macro-step advisor on the log's design and scenario (each agent at its own sampling step,
    :mod:`controllers.advisor_rates`): ``{}`` when the log lacks either or its scenario no longer parses here
    (e.g. an FMU path that does not resolve on this machine: the reason is returned instead)."""
    from controllers.advisor_rates import advise_per_agent, check_per_agent
    from controllers.design import Design
    from cosim.build import build_graph
    from cosim.errors import CosimError
    from cosim.scenario import parse_scenario

    if not log.design or not log.scenario_text:
        return {}
    try:
        s = parse_scenario(log.scenario_text)
    except CosimError as exc:
        return {"level": None, "message": f"not judged: the log's scenario does not parse here ({exc})"}
    try:
        design = Design.from_dict(log.design)
    except (KeyError, TypeError, ValueError) as exc:  # a partial design record (a synthetic or older log)
        return {"level": None, "message": f"not judged: the log's design.json is not a complete design ({exc!r})"}
    law = s.spec.law
    periods = log.agent_periods  # the run's record (the scenario's periods, as the runner wrote them)
    adv = advise_per_agent(design, build_graph(s), s.spec.run.step, periods, law.kind, kappa=law.kappa, d0=law.d0)
    level, message = check_per_agent(adv)
    return {"level": level, "message": message, "limiting": adv.limiting, "rho_multirate": adv.rho_multirate,
            "max_period": {a: r.max_period for a, r in adv.agents.items() if r.role == "follower"}}


def annotate_followers(followers: dict[str, dict[str, Any]], rates: dict[str, Any]) -> None:
    """Each follower's period in its row of the analysis (in place; multi-rate runs only)."""
    for f, row in followers.items():
        if f in rates.get("agents", {}):
            row["period"] = rates["agents"][f]["period"]


def mark_bounds(bounds: list[dict[str, Any]], rates: dict[str, Any]) -> None:
    """Say in every bound row what it assumes, for a multi-rate run (in place)."""
    if rates:
        for b in bounds:
            b["assumes"] = COMMON_RATE_ASSUMPTION
            b["common_rate_departed"] = True


def rates_lines(rates: dict[str, Any]) -> list[str]:
    """The text lines of :func:`cosim.analysis.containment.format_text` for a multi-rate run."""
    if not rates:
        return []
    lines = ["agent periods (multi-rate run; update instants = each agent's own acting base steps)"]
    rows = [[a, str(r["period"]), f"{r['period_s']:.4g}", str(r["phase"]), str(r["updates"]),
             "-" if r["u_changes_between_updates"] is None else str(r["u_changes_between_updates"])]
            for a, r in rates["agents"].items()]
    lines += table_text(["agent", "period [steps]", "period [s]", "phase", "updates", "u changes off-update"], rows)
    adv = rates.get("advisor") or {}
    if adv.get("message"):
        lines += wrap(f"macro-step advisor per agent: {adv.get('level') or '-'}: {adv['message']}", "  ")
    lines += wrap(f"note: {rates['note']}.", "  ")
    lines += wrap(f"held values: {rates['held_values']}.", "  ")
    return lines


#: signals an agent's controller writes (held between its update instants); the others are the plant's
CONTROLLER_SIGNALS = ("u", "v", "d")


def column_rate_meta(log: RunLog, agent: str, signal: str) -> dict[str, Any]:
    """Column metadata of a multi-rate log's signal (:mod:`cosim.analysis.frames`): the agent's period,
    phase, and whether a sample between its update instants is a held value."""
    q, m = log.agent_periods.get(agent, (1, 0))
    held = signal in CONTROLLER_SIGNALS and q > 1
    return {"period": q, "phase": m,
            "sampling": ("held between the agent's update instants (ZOH)" if held else "fresh at every base step")}
