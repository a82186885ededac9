"""Counter-based random draws: a hash of (scenario seed, manipulator index, wire, step, component), so a draw does
not depend on the order in which processes compute (the same in process and distributed)."""

from __future__ import annotations

import hashlib
import math

__all__ = ["gaussian", "uniform"]


def uniform(seed: int, index: int, wire: str, k: int, c: int = 0) -> float:
    """A uniform draw in [0, 1) keyed by (seed, manipulator index, wire, step, component): the same in
    every process and every order of computation (a counter-based generator: BLAKE2b of the key)."""
    d = hashlib.blake2b(f"{seed}:{index}:{wire}:{k}:{c}".encode(), digest_size=8).digest()
    return (int.from_bytes(d, "little") >> 11) * (1.0 / 9007199254740992.0)


def gaussian(seed: int, index: int, wire: str, k: int, c: int = 0) -> float:
    """A standard normal draw (Box-Muller on two keyed uniforms)."""
    u1 = uniform(seed, index, wire, k, 2 * c)
    u2 = uniform(seed, index, wire, k, 2 * c + 1)
    return math.sqrt(-2.0 * math.log1p(-u1)) * math.cos(2.0 * math.pi * u2)
