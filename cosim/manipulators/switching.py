"""``switching``: the graph is replaced over a window (the laws use the active graph's neighbours and weights).
A graph that fails Assumption 1 is flagged, not refused: switching to one is the point of such a study."""

from __future__ import annotations

import math
from typing import Any

from cosim.manipulators.base import CheckContext, Kind, register, window_text
from cosim.manipulators.spec import ManipulatorSpec

__all__ = ["SwitchingKind"]


class SwitchingKind(Kind):
    name = "switching"
    needs = frozenset({"graph"})
    switches_graph = True

    def graph_edges(self, m: ManipulatorSpec) -> list[tuple[str, str]]:
        return m.graph.directed_edges() if m.graph is not None else []

    def target_text(self, m: ManipulatorSpec) -> str:
        return f"a graph of {len(self.graph_edges(m))} edges"

    def describe(self, m: ManipulatorSpec) -> str:
        return f"switching to {self.target_text(m)}"

    def problems(self, at: str, m: ManipulatorSpec, ctx: CheckContext) -> list[str]:
        """The graph names known agents, sends nothing into a leader, reaches every follower; its window overlaps
        no other switching window."""
        if m.graph is None:
            return []
        out: list[str] = []
        g_edges = m.graph.directed_edges()
        unknown = sorted({x for e in g_edges for x in e if x not in ctx.names})
        if unknown:
            return [f"{at}.graph: edges name unknown agents {unknown}"]
        into = sorted({b for _a, b in g_edges if b in ctx.leaders})
        if into:
            out.append(f"{at}.graph: edges into leaders {into} (a leader receives from no one)")
        lonely = [f for f in ctx.followers if not any(b == f for _a, b in g_edges)]
        if lonely:
            out.append(f"{at}.graph: followers {lonely} have no in-neighbour; every follower's law needs one")
        w = m.window
        end = w[1] if len(w) == 2 else math.inf
        for j, s0, s1 in ctx.switch_windows:
            if w[0] < s1 and s0 < end:
                out.append(f"{at}.window: overlaps the window of switching manipulators[{j}]")
        ctx.switch_windows.append((ctx.index, w[0], end))
        return out

    def assumption1_warning(self, i: int, m: ManipulatorSpec, s: Any) -> str | None:
        from controllers.errors import GraphError
        from controllers.graph import ContainmentGraph

        try:
            ContainmentGraph(s.followers, s.leaders, self.graph_edges(m))
        except GraphError as exc:
            probs = list(getattr(exc, "problems", [str(exc)]))
            why = probs[0] + (f"; {len(probs) - 1} more problem(s)" if len(probs) > 1 else "")
            return (f"manipulators[{i}] (switching): the graph over {window_text(m)} does not satisfy "
                    f"Assumption 1 ({why}): containment is not guaranteed there")
        return None


register(SwitchingKind())
