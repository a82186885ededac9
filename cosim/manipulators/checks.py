"""The manipulators' load-time checks (every problem at once, each naming ``manipulators[i].key``) and the
warnings of a run: switching graphs failing Assumption 1, manipulators that cannot act within the horizon."""

from __future__ import annotations

from typing import Any

from cosim.manipulators.base import KINDS, CheckContext, kind_of
from cosim.manipulators.spec import ManipulatorSpec

__all__ = ["assumption1_warnings", "horizon_warnings", "manipulator_problems"]

_TARGETS = ("agents", "edges", "signal")


def _common_problems(at: str, m: ManipulatorSpec, ctx: CheckContext) -> list[str]:
    """What every kind checks: its parameters, its targets, the window, the agents and the edges named."""
    kind = kind_of(m)
    out = [f"{at}.{key}: a {m.kind!r} manipulator needs {key}" for key in sorted(kind.needs)
           if getattr(m, key) is None]
    every = set().union(*(k.needs | k.optional for k in KINDS.values()))
    takes = kind.needs | kind.optional
    out += [f"{at}.{key}: not a parameter of a {m.kind!r} manipulator" for key in sorted(every - takes)
            if getattr(m, key) is not None]
    out += [f"{at}.{key}: a {m.kind!r} manipulator does not take {key}" for key in _TARGETS
            if getattr(m, key) is not None and key not in kind.targets]
    w = m.window
    if len(w) not in (1, 2):
        out.append(f"{at}.window: give [t_start] or [t_start, t_end] in seconds, got {len(w)} numbers")
    elif w[0] < 0 or (len(w) == 2 and w[1] <= w[0]):
        out.append(f"{at}.window: needs 0 <= t_start < t_end, got {w}")
    if m.agents is not None:
        unknown = [a for a in m.agents if a not in ctx.names]
        if unknown:
            out.append(f"{at}.agents: unknown agents {unknown} (agents are {ctx.names})")
        if not m.agents:
            out.append(f"{at}.agents: empty (omit it to mean every agent)")
    if m.edges is not None:
        bad = [list(e) for e in m.edges if tuple(e) not in ctx.edges]
        if bad:
            out.append(f"{at}.edges: {bad} are not edges [from, to] of the graph")
        if m.agents is not None:
            out.append(f"{at}.edges: give agents or edges, not both")
        if m.signal not in (None, "v"):
            out.append(f"{at}.signal: an edge carries the exchanged value v, not {m.signal!r}")
    return out


def manipulator_problems(spec: Any) -> list[str]:
    """``manipulators[i].key: reason`` for every problem of the scenario's manipulators (file prefix added
    by the caller). ``spec`` is a validated :class:`cosim.scenario.ScenarioModel`."""
    edges = set(spec.graph.directed_edges())
    for m in spec.manipulators:
        edges |= set(kind_of(m).graph_edges(m))
    ctx = CheckContext(names=[a.name for a in spec.agents],
                       followers=[a.name for a in spec.agents if a.role == "follower"],
                       leaders=[a.name for a in spec.agents if a.role == "leader"], edges=edges)
    out: list[str] = []
    for i, m in enumerate(spec.manipulators):
        at = f"manipulators[{i}]"
        ctx.index = i
        out += _common_problems(at, m, ctx)
        out += kind_of(m).problems(at, m, ctx)
    return out


def assumption1_warnings(s: Any) -> list[str]:
    """Switching graphs that do not satisfy Assumption 1 (flagged, not refused: the point of the study)."""
    found = (kind_of(m).assumption1_warning(i, m, s) for i, m in enumerate(s.spec.manipulators))
    return [w for w in found if w is not None]


def horizon_warnings(s: Any) -> list[str]:
    """Manipulators that cannot act in this run: a window that starts at or after t_end, a fault whose step is
    past the last step (a scenario's horizon is often shortened with ``--t-end``, so a warning, not an error)."""
    found = (kind_of(m).horizon_warning(i, m, s) for i, m in enumerate(s.spec.manipulators))
    return [w for w in found if w is not None]
