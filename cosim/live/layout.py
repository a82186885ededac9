"""Foxglove layouts for cosim logs (``cosim layout SCENARIO|LOG -o layout.json``).

The file is the JSON that Foxglove's *Layouts > Import from file...* reads (the format its
*Export...* writes): ``configById`` (panel id ``Type!suffix`` -> the panel's config),
``globalVariables``, ``userNodes``, ``playbackConfig`` and ``layout``, a tree of splits
``{"direction": "row"|"column", "first": ..., "second": ..., "splitPercentage": ...}`` whose leaves
are panel ids. Each panel's config is produced by the typed panel configs of ``foxglove.layouts``
(foxglove-sdk, generated from Foxglove's panel schemas), so the keys are the app's own.

Panels (only for topics the log holds):

* one Plot per state component ``x_j``: leaders dashed, followers solid (the paper's Fig. 2);
* the adaptive gains ``d_i`` of the followers (Fig. 3), for adaptive laws;
* the containment metrics: hull distance per follower (and ``||xi_i||``);
* the phase plane ``x_2`` against ``x_1`` of every agent (a Plot with a custom x-axis path), when
  the state has two or more components;
* the Log panel on ``/run/log`` (events, warnings, faults).
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from cosim.live.panels import plot_panel as _plot
from cosim.live.panels import split_tree as _split

__all__ = ["foxglove_layout", "layout_for_log", "layout_for_scenario", "layout_topics"]

_LEADER_STYLE = "dashed"


def _log_panel(topic: str) -> dict[str, Any]:
    import foxglove.layouts as fl

    out = json.loads(fl.LogConfig(topic_to_render=topic, show_level=True, show_name=True, show_time=True).to_json())
    out["foxglovePanelTitle"] = "events"
    return out


def foxglove_layout(*, followers: list[str], leaders: list[str], topics: Iterable[str], state_signal: str = "x",
                    state_dim: int = 1, labels: list[str] | None = None) -> dict[str, Any]:
    """The layout (a JSON-ready dict) of a run with these agents, naming only ``topics``."""
    have = set(topics)
    configs: dict[str, dict[str, Any]] = {}
    left: list[str] = []
    right: list[str] = []

    def series(agent: str, path: str, role: str) -> dict[str, Any]:
        s = {"value": path, "label": f"{role} {agent}"}
        if role == "leader":
            s["line_style"] = _LEADER_STYLE
        return s

    agents = [(a, "follower") for a in followers] + [(a, "leader") for a in leaders]
    state = [(a, r) for a, r in agents if f"/agent/{a}/{state_signal}" in have]
    for j in range(state_dim):
        name = labels[j] if labels and j < len(labels) else f"{state_signal}[{j + 1}]"  # 1-based, as in load()
        pid = f"Plot!cosim_state{j}"
        configs[pid] = _plot(f"{name}: leaders (dashed) and followers",
                             [series(a, f"/agent/{a}/{state_signal}.value[{j}]", r) for a, r in state],
                             y_axis_label=name)
        left.append(pid)
    gains = [f for f in followers if f"/agent/{f}/d" in have]
    if gains:
        configs["Plot!cosim_gains"] = _plot("adaptive gains d_i", [
            {"value": f"/agent/{f}/d.value[0]", "label": f"d {f}"} for f in gains], y_axis_label="d_i")
        right.append("Plot!cosim_gains")
    hd = [f for f in followers if f"/metrics/{f}/hull_distance" in have]
    xi = [f for f in followers if f"/metrics/{f}/xi_norm" in have]
    if hd or xi:
        s = [{"value": f"/metrics/{f}/hull_distance.value[0]", "label": f"hull distance {f}"} for f in hd]
        s += [{"value": f"/metrics/{f}/xi_norm.value[0]", "label": f"||xi|| {f}", "line_style": "dotted"}
              for f in xi]
        configs["Plot!cosim_containment"] = _plot("containment: hull distance and ||xi||", s)
        right.append("Plot!cosim_containment")
    if state_dim >= 2 and state:
        import foxglove.layouts as fl

        s = [series(a, f"/agent/{a}/{state_signal}.value[1]", r)
             | {"x_value_path": f"/agent/{a}/{state_signal}.value[0]"} for a, r in state]
        configs["Plot!cosim_phase"] = _plot(
            f"phase plane {state_signal}[2] vs {state_signal}[1]", s, x_axis_val="custom",
            x_axis_path=fl.PlotXAxisPath(value=f"/agent/{state[0][0]}/{state_signal}.value[0]", enabled=True),
            x_axis_label=f"{state_signal}[0]", y_axis_label=f"{state_signal}[1]")
        right.append("Plot!cosim_phase")
    if "/run/log" in have:
        configs["Log!cosim_events"] = _log_panel("/run/log")
        right.append("Log!cosim_events")
    columns = [c for c in (left, right) if c]
    if not columns:
        raise ValueError("nothing to lay out: no agent state, gain, metric or log topic")
    tree = _split([_split(c, "column") for c in columns], "row")
    return {"configById": configs, "globalVariables": {}, "userNodes": {},
            "playbackConfig": {"speed": 1.0}, "layout": tree}


def layout_for_log(path: str | Path) -> dict[str, Any]:
    """The layout of the run log at ``path`` (agents, roles and signals as recorded)."""
    from cosim.analysis.containment import roles
    from cosim.log import read_log

    rl = read_log(path)
    followers, leaders, _ = roles(rl)
    sig = "x" if all(rl.has(a, "x") for a in followers + leaders) else "y"
    dims = [rl.signals(a, sig)[1].shape[1] for a in followers + leaders if rl.has(a, sig)]
    out = foxglove_layout(followers=followers, leaders=leaders, topics=rl.topics, state_signal=sig,
                          state_dim=min(dims) if dims else 0)
    if rl.multirate:  # issue 27: a panel per period group
        from cosim.live.rates import add_rate_panels

        add_rate_panels(out, rl.agent_periods, rl.topics, rl.h_ns * 1e-9 if rl.h_ns else None, leaders=leaders)
    return out


def layout_for_scenario(s) -> dict[str, Any]:
    """The layout of a run of scenario ``s`` (its topics, as ``cosim run`` writes them)."""
    from cosim.analysis.metrics import metric_topics
    from cosim.build import build_plants
    from cosim.scenario import ADAPTIVE_LAWS

    plants = build_plants(s)
    try:
        with_x = all(p.n_states for p in plants.values())
        dim = min((p.n_states if with_x else p.n_outputs) for p in plants.values())
    finally:
        for p in plants.values():
            p.close()
    sig = "x" if with_x else "y"
    topics = [f"/agent/{a}/{sig}" for a in s.agent_names] + ["/run/log"]
    if s.spec.law.kind in ADAPTIVE_LAWS:
        topics += [f"/agent/{f}/d" for f in s.followers]
    topics += metric_topics(s.followers, with_xi=True)
    out = foxglove_layout(followers=s.followers, leaders=s.leaders, topics=topics, state_signal=sig, state_dim=dim)
    if s.multirate:  # issue 27: a panel per period group of a multi-rate scenario
        from cosim.live.rates import add_rate_panels

        add_rate_panels(out, {a: (s.period_of(a), s.phase_of(a)) for a in s.agent_names},
                        [f"/agent/{a}/u" for a in s.agent_names], s.spec.run.step, leaders=s.leaders)
    return out


_PATH_KEYS = ("value", "xValuePath", "topicToRender")


def layout_topics(layout: dict[str, Any]) -> set[str]:
    """Every topic a layout names (message paths ``/topic.field[...]`` and the Log panel's topic)."""
    out: set[str] = set()

    def walk(o: Any) -> None:
        if isinstance(o, dict):
            for k, v in o.items():
                if k in _PATH_KEYS and isinstance(v, str) and v.startswith("/"):
                    out.add(re.split(r"[.\[{]", v, maxsplit=1)[0])
                else:
                    walk(v)
        elif isinstance(o, list):
            for v in o:
                walk(v)

    walk(layout.get("configById", {}))
    return out
