"""Foxglove panels for a multi-rate run (issue 27): one Plot per period group.

A multi-rate log (run metadata ``agent_periods``, :mod:`cosim.log.periods`) has agents whose controllers
act every ``period`` base steps and hold ``u`` between. :func:`add_rate_panels` adds to a layout of
:func:`cosim.live.layout.foxglove_layout` one Plot per period group, ``Plot!cosim_rate_p<period>``,
titled with the period in base steps and seconds, with the first component of every agent's ``u``
in that group: its staircase shows the agent's update instants at its own rate. The panels form a
third column of the layout; a single-rate run gets no such panels (its layout is unchanged).
"""
from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

from cosim.live.panels import plot_panel, split_tree

__all__ = ["add_rate_panels", "rate_panel_ids"]


def rate_panel_ids(layout: Mapping[str, Any]) -> list[str]:
    """The ids of the period-group panels of a layout (``Plot!cosim_rate_p<period>``)."""
    return [k for k in layout.get("configById", {}) if k.startswith("Plot!cosim_rate_p")]


def add_rate_panels(layout: dict[str, Any], periods: Mapping[str, tuple[int, int]], topics: Iterable[str],
                    h_s: float | None, *, leaders: Iterable[str] = ()) -> dict[str, Any]:
    """Add one Plot per period group of ``periods`` (``{agent: (period, phase)}``) to ``layout`` (in
    place, also returned); nothing when every period is 1 or no agent's ``u`` is among ``topics``."""
    if all(q == 1 for q, _ in periods.values()):
        return layout
    have = set(topics)
    lead = set(leaders)
    groups: dict[int, list[str]] = {}
    for a, (q, _) in periods.items():
        if f"/agent/{a}/u" in have:
            groups.setdefault(q, []).append(a)
    ids = []
    for q, agents in sorted(groups.items()):
        pid = f"Plot!cosim_rate_p{q}"
        when = f" = {q * h_s * 1e3:.4g} ms" if h_s else ""
        series = []
        for a in agents:
            s: dict[str, Any] = {"value": f"/agent/{a}/u.value[0]",
                                 "label": f"u {a} ({'leader' if a in lead else 'follower'}, period {q})"}
            if a in lead:
                s["line_style"] = "dashed"
            series.append(s)
        layout["configById"][pid] = plot_panel(f"period {q} base step{'s' if q > 1 else ''}{when}: u of "
                                          + ", ".join(agents) + " (held between updates)", series,
                                          y_axis_label="u[1]")
        ids.append(pid)
    if ids:
        layout["layout"] = {"direction": "row", "first": layout["layout"], "second": split_tree(ids, "column"),
                            "splitPercentage": 70.0}
    return layout
