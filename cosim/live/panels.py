"""Foxglove panel configs and split trees, the pieces every layout of :mod:`cosim.live` is built from.

Shared by :mod:`cosim.live.layout` (the layouts) and :mod:`cosim.live.rates` (the period-group panels a
multi-rate layout adds), so that both import this module and not each other. Each config comes from the
typed panel configs of ``foxglove.layouts`` (foxglove-sdk), so the keys are the app's own."""
from __future__ import annotations

import json
from typing import Any

__all__ = ["plot_panel", "split_tree"]


def plot_panel(title: str, series: list[dict[str, Any]], **config: Any) -> dict[str, Any]:
    """A Plot panel's config titled ``title``, one ``PlotSeries`` per item of ``series`` (its keyword arguments)."""
    import foxglove.layouts as fl

    paths = [fl.PlotSeries(enabled=True, timestamp_method="receiveTime", **s) for s in series]
    cfg = fl.PlotConfig(paths=paths, show_legend=True, legend_display="floating", show_x_axis_labels=True,
                        show_y_axis_labels=True, is_synced=True, **config)
    out: dict[str, Any] = json.loads(cfg.to_json())
    out["foxglovePanelTitle"] = title
    return out


def split_tree(ids: list[Any], direction: str) -> Any:
    """A balanced binary split tree of ``ids`` (each gets an equal share)."""
    if len(ids) == 1:
        return ids[0]
    first, rest = ids[0], ids[1:]
    return {"direction": direction, "first": first, "second": split_tree(rest, direction),
            "splitPercentage": round(100.0 / len(ids), 3)}
