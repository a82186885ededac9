"""The manipulators as the log records them: each one's description and window (``manipulator`` events at its
window's start and end) and a warning per switching graph failing Assumption 1."""

from __future__ import annotations

from typing import Any

from cosim.manipulators.base import kind_of
from cosim.manipulators.checks import assumption1_warnings
from cosim.manipulators.spec import ManipulatorSpec

__all__ = ["describe", "log_windows", "target_text", "windows"]


def target_text(m: ManipulatorSpec) -> str:
    return kind_of(m).target_text(m)


def describe(m: ManipulatorSpec) -> str:
    return kind_of(m).describe(m)


def windows(s: Any) -> list[dict[str, Any]]:
    """Every manipulator's window, as the log's ``manipulator`` events record it."""
    out = []
    for i, m in enumerate(s.spec.manipulators):
        kind = kind_of(m)
        t0, t1 = kind.event_window_ns(m, s.h_ns)
        out.append({"index": i, "manipulator": m.kind, "target": kind.target_text(m), "description": kind.describe(m),
                    "t_start_ns": t0, "t_end_ns": t1 if t1 is not None else s.steps * s.h_ns,
                    "open_end": t1 is None, "agents": list(m.agents) if m.agents else None,
                    "edges": [list(e) for e in m.edges] if m.edges else None})
    return out


def log_windows(log: Any, s: Any) -> None:
    """Write the manipulators' windows to the log: one ``manipulator`` event at each window's start and end
    (``/run/events`` and Foxglove's ``/run/log``), plus a ``warning`` per switching graph failing Assumption 1."""
    horizon = s.steps * s.h_ns
    for w in windows(s):
        if not kind_of(s.spec.manipulators[w["index"]]).logs_window or w["t_start_ns"] > horizon:
            continue  # e.g. a fault names itself when it fires (the run's fault event); a window after the end
        w["t_end_ns"] = min(w["t_end_ns"], horizon)
        fields = {k: v for k, v in w.items() if v is not None}
        log.event(w["t_start_ns"], "manipulator", f"manipulators[{w['index']}] {w['description']}: active",
                  phase="start", **fields)
        log.event(w["t_end_ns"], "manipulator", f"manipulators[{w['index']}] {w['description']}: inactive",
                  phase="end", **fields)
    for msg in assumption1_warnings(s):
        log.event(0, "warning", msg)
