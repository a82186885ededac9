"""``saturation`` (|u_c| <= limit) and ``quantization`` (u_c = quantum * round(u_c / quantum)): the command u
shaped as the controller emits it (the actuator's limits: the logged u and the u the controller's observer
uses are the shaped ones)."""

from __future__ import annotations

from typing import Any

from cosim.manipulators.base import Op, WireKind, register
from cosim.manipulators.spec import ManipulatorSpec

__all__ = ["QuantizationKind", "Quantize", "Saturate", "SaturationKind"]


class Saturate(Op):
    def __init__(self, k0: int, k1: int | None, limit: float) -> None:
        super().__init__(k0, k1)
        self.limit = limit

    def __call__(self, k: int, value: Any) -> Any:
        if not self.active(k):
            return value
        lim = self.limit
        return tuple([lim if x > lim else (-lim if x < -lim else x) for x in value])


class Quantize(Op):
    def __init__(self, k0: int, k1: int | None, quantum: float) -> None:
        super().__init__(k0, k1)
        self.q = quantum

    def __call__(self, k: int, value: Any) -> Any:
        if not self.active(k):
            return value
        q = self.q
        return tuple([q * round(x / q) for x in value])


class SaturationKind(WireKind):
    name = "saturation"
    needs = frozenset({"limit"})
    targets = frozenset({"agents", "signal"})
    signal = "u"
    shapes_command = True

    def op(self, m: ManipulatorSpec, k0: int, k1: int | None, seed: int, idx: int, wire: str) -> Op:
        assert m.limit is not None  # a needed parameter (checked on load)
        return Saturate(k0, k1, m.limit)

    def parameter_text(self, m: ManipulatorSpec) -> str:
        return f"limit = {m.limit}"


class QuantizationKind(WireKind):
    name = "quantization"
    needs = frozenset({"quantum"})
    targets = frozenset({"agents", "signal"})
    signal = "u"
    shapes_command = True

    def op(self, m: ManipulatorSpec, k0: int, k1: int | None, seed: int, idx: int, wire: str) -> Op:
        assert m.quantum is not None  # a needed parameter (checked on load)
        return Quantize(k0, k1, m.quantum)

    def parameter_text(self, m: ManipulatorSpec) -> str:
        return f"quantum = {m.quantum}"


register(SaturationKind())
register(QuantizationKind())
