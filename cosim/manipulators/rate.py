"""``rate``: over a window, an agent's controller runs at another period (and phase), in macro steps -- a slow
or a fast spell of a networked controller (multi-rate agents, docs/SCENARIO.md and docs/MANIPULATORS.md).

The act rule stays :func:`cosim.lockstep.rules.controller_acts`: this kind only supplies the ``(period, phase)``
active at step k (:meth:`cosim.multirate.HeldController.rate`); outside its window the agent's own
``[[agents]] period`` / ``phase`` apply. It puts nothing on a wire. The checks that need the run's step, horizon
and the agent's own period (the window on both step grids, the law supporting the period) are
:func:`cosim.multirate.rate_problems`'s, next to the same checks of a static period."""

from __future__ import annotations

from cosim.manipulators.base import CheckContext, Kind, register
from cosim.manipulators.spec import ManipulatorSpec

__all__ = ["RateKind"]


class RateKind(Kind):
    name = "rate"
    needs = frozenset({"period"})
    optional = frozenset({"phase"})  # default 0
    targets = frozenset({"agents"})

    def problems(self, at: str, m: ManipulatorSpec, ctx: CheckContext) -> list[str]:
        if not m.agents:
            return [f"{at}.agents: a rate manipulator names the agents whose controllers it re-times"]
        return []

    def target_text(self, m: ManipulatorSpec) -> str:
        return f"controllers {', '.join(m.agents or ['?'])}"

    def parameter_text(self, m: ManipulatorSpec) -> str:
        return f"period = {m.period}, phase = {m.phase or 0}"


register(RateKind())
