"""``noise``: seeded Gaussian noise of standard deviation ``sigma`` added to the measurement y."""

from __future__ import annotations

from typing import Any

from cosim.manipulators.base import Op, WireKind, register
from cosim.manipulators.draws import gaussian
from cosim.manipulators.spec import ManipulatorSpec

__all__ = ["Noise", "NoiseKind"]


class Noise(Op):
    def __init__(self, k0: int, k1: int | None, sigma: float, seed: int, index: int, wire: str) -> None:
        super().__init__(k0, k1)
        self.sigma, self.seed, self.index, self.wire = sigma, seed, index, wire

    def __call__(self, k: int, value: Any) -> Any:
        if not self.active(k):
            return value
        s, seed, idx, w = self.sigma, self.seed, self.index, self.wire
        return tuple([x + s * gaussian(seed, idx, w, k, c) for c, x in enumerate(value)])


class NoiseKind(WireKind):
    name = "noise"
    needs = frozenset({"sigma"})
    targets = frozenset({"agents", "signal"})
    signal = "y"

    def op(self, m: ManipulatorSpec, k0: int, k1: int | None, seed: int, idx: int, wire: str) -> Op:
        assert m.sigma is not None  # a needed parameter (checked on load)
        return Noise(k0, k1, m.sigma, seed, idx, wire)

    def parameter_text(self, m: ManipulatorSpec) -> str:
        return f"sigma = {m.sigma}"


register(NoiseKind())
