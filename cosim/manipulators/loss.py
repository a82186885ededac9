"""``loss`` (a message is lost with probability p; the receiver holds the last value it received) and
``dropout`` (controller i sends nothing: its plant holds its last input, its out-neighbours its last v_i)."""

from __future__ import annotations

from typing import Any

from cosim.manipulators.base import CheckContext, Op, WireKind, Wiring, register
from cosim.manipulators.delay import needs_a_wire
from cosim.manipulators.draws import uniform
from cosim.manipulators.spec import ManipulatorSpec

__all__ = ["DropoutKind", "Hold", "LossKind"]


class Hold(Op):
    """Loss (with probability p) or drop-out (always, p = 1): the receiver holds the last value it got."""

    def __init__(self, k0: int, k1: int | None, p: float, seed: int, index: int, wire: str) -> None:
        super().__init__(k0, k1)
        self.p, self.seed, self.index, self.wire = p, seed, index, wire
        self.last: Any = None

    def __call__(self, k: int, value: Any) -> Any:
        if self.last is not None and self.active(k) and (
                self.p >= 1.0 or uniform(self.seed, self.index, self.wire, k) < self.p):
            return self.last
        self.last = value
        return value


class LossKind(WireKind):
    name = "loss"
    needs = frozenset({"p"})
    targets = frozenset({"agents", "edges", "signal"})

    def op(self, m: ManipulatorSpec, k0: int, k1: int | None, seed: int, idx: int, wire: str) -> Op:
        assert m.p is not None  # a needed parameter (checked on load)
        return Hold(k0, k1, m.p, seed, idx, wire)

    def problems(self, at: str, m: ManipulatorSpec, ctx: CheckContext) -> list[str]:
        return needs_a_wire(at, m)

    def parameter_text(self, m: ManipulatorSpec) -> str:
        return f"p = {m.p}"


class DropoutKind(WireKind):
    name = "dropout"
    targets = frozenset({"agents"})

    def op(self, m: ManipulatorSpec, k0: int, k1: int | None, seed: int, idx: int, wire: str) -> Op:
        return Hold(k0, k1, 1.0, seed, idx, wire)

    def target_text(self, m: ManipulatorSpec) -> str:
        return f"controllers {', '.join(m.agents or ['(all)'])}"

    def place(self, w: Wiring, m: ManipulatorSpec, idx: int, k0: int, k1: int | None, seed: int) -> None:
        """Controller j stops sending: u_j to its plant, v_j to everyone."""
        i, agents = w.agent, m.agents
        if agents is None or i in agents:
            w.u_in.append(self.op(m, k0, k1, seed, idx, f"u:{i}"))
        for j, ops in w.v.items():
            if agents is None or j in agents:
                ops.append(self.op(m, k0, k1, seed, idx, f"v:{j}>{i}"))


register(LossKind())
register(DropoutKind())
