"""``delay``: the value sent ``n`` macro steps earlier arrives (on ``y``, ``u``, ``v`` or named edges)."""

from __future__ import annotations

from typing import Any

from cosim.manipulators.base import CheckContext, Op, WireKind, register
from cosim.manipulators.spec import ManipulatorSpec

__all__ = ["Delay", "DelayKind"]


class Delay(Op):
    """The value sent ``n`` steps earlier arrives (before step n: the value of step 0)."""

    def __init__(self, k0: int, k1: int | None, n: int) -> None:
        super().__init__(k0, k1)
        self.n = n
        self.hist: dict[int, Any] = {}

    def __call__(self, k: int, value: Any) -> Any:
        hist = self.hist
        hist[k] = value
        hist.pop(k - self.n - 1, None)  # only n + 1 values are ever needed
        if not self.active(k):
            return value
        return hist.get(max(0, k - self.n), value)


def needs_a_wire(at: str, m: ManipulatorSpec) -> list[str]:
    """A delay or a loss acts on a signal or on named edges: one of them must be given."""
    if m.edges is None and m.signal is None:
        return [f"{at}.signal: give signal = 'y' | 'u' | 'v' or edges = [[from, to], ...]"]
    return []


class DelayKind(WireKind):
    name = "delay"
    needs = frozenset({"n"})
    targets = frozenset({"agents", "edges", "signal"})

    def op(self, m: ManipulatorSpec, k0: int, k1: int | None, seed: int, idx: int, wire: str) -> Op:
        assert m.n is not None  # a needed parameter (checked on load)
        return Delay(k0, k1, m.n)

    def problems(self, at: str, m: ManipulatorSpec, ctx: CheckContext) -> list[str]:
        return needs_a_wire(at, m)

    def parameter_text(self, m: ManipulatorSpec) -> str:
        return f"n = {m.n}"


register(DelayKind())
