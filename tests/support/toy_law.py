"""A plug-in law for the registry test: one :class:`LawKind` record plus one AgentLaw class, nothing in cosim.

``toy_leaky``: the static law (eq. (ssc), Theorem 2) whose followers also run a leaky integrator of the
containment error, ``z' = -lam z + ||w||`` with ``w = K e_i`` held over the macro step, advanced exactly
(``z_{k+1} = exp(-lam h) z_k + (1 - exp(-lam h)) / lam ||w_k||``). ``z`` changes nothing in ``u``; it is
an internal state the recorders must log because the record names it in ``logged_internals``.

A scenario selects it with ``[law] kind = "toy_leaky"`` and ``module = "toy_law"`` (this folder on the
path of every process of the run).
"""

from __future__ import annotations

import math
from operator import mul

import numpy as np

from controllers.errors import DesignError
from controllers.laws import AgentLaw, FollowerSetup, StaticLaw
from controllers.registry import LawKind, fixed_layer_gain, register

LEAK = 2.0  # 1/s


class LeakyStaticLaw(StaticLaw):
    """eq. (ssc) plus the logged internal state ``z`` (module docstring)."""

    __slots__ = ("z", "_nw", "_hz", "_az", "_bz")

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.z = 0.0
        self._nw = 0.0
        self._hz, self._az, self._bz = -1.0, 1.0, 0.0

    @classmethod
    def for_follower(cls, f: FollowerSetup) -> AgentLaw:
        return cls(f.agent, f.neighbors, f.weights, f.design.K, f.c1, f.c2, f.kappa)

    def command_values(self, t: float, y, neighbor_values) -> tuple[float, ...]:
        w = self._wf(y, neighbor_values)
        self._nw = abs(w) if self._p1 else math.sqrt(sum(map(mul, w, w)))
        return self._u(y, neighbor_values)

    def advance_values(self, h: float, y, u) -> None:
        if h != self._hz:
            self._az = math.exp(-LEAK * h)
            self._bz = -math.expm1(-LEAK * h) / LEAK
            self._hz = h
        self.z = self._az * self.z + self._bz * self._nw

    def internals(self) -> dict[str, np.ndarray | float]:
        return {"z": self.z}

    def get_state(self) -> np.ndarray:
        return np.array([self.z])

    def set_state(self, s: np.ndarray) -> None:
        s = np.asarray(s, float).ravel()
        if s.size != 1:
            raise DesignError(f"LeakyStaticLaw {self.agent}: state is [z] (size 1), got size {s.size}")
        self.z = float(s[0])

    def reset(self) -> None:
        self.z = 0.0
        self._nw = 0.0


TOY = register(LawKind(
    "toy_leaky", observer=False, adaptive=False, fixed_gains=True, logged_internals=("z",), default_step=1e-3,
    theorem="theorem2_D1", law=LeakyStaticLaw, bound="D1", in_layer_gain=fixed_layer_gain,
    label="toy leaky-integrator static law",
))
