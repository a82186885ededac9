"""Leaders whose motion or input comes from an FMU, as plain array sources for the laws (no FMI here for
the controllers: the FMU is run by cosim and its samples are handed over).

**Signal FMUs** (``input = [{ kind = "fmu", path | source, output }]``): an FMU with no inputs is stepped
alone over the horizon on the macro-step grid and its output(s) sampled at every t_k; the leader's law
reads ``w_j(t_k)`` from the samples (linear interpolation between them, used only by the design's bound).

A leader of the paper moves as ``x_j' = A x_j + B u_j`` with ``u_j = K_j x_j + w_j(t)`` bounded by
``gamma_j`` (Assumption 2, used by Theorems 2 and 4 through ``c2 = max_j gamma_j``). An autonomous FMU
(no inputs, e.g. an oscillator) moves as ``x_j' = f(x_j)`` instead. Its effective input is the ``u_j`` that
reproduces that motion in the agents' model,

    u_j(t) = pinv(B) (x_j'(t) - A x_j(t)),

estimated here from a run of the leader FMU alone on the macro-step grid (central differences of its
state), and handed to the laws and the design as a ``TabulatedSignal`` with ``K_j = 0``: the design's
``gamma_j`` is then ``max ||u_j||`` of that run (an ESTIMATE from one run over the horizon, not a proven
bound), and the part of ``x_j'`` outside the range of B (motion the model cannot produce) is reported.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controllers.signals import LeaderSignal


class TabulatedSignal(LeaderSignal):
    """``w(t)`` from samples ``values[k]`` at ``times[k]`` (linear interpolation, held beyond the ends): a
    plain array source the laws and the design take like any ``LeaderSignal``."""

    def __init__(self, times: np.ndarray, values: np.ndarray, base: LeaderSignal | None = None) -> None:
        values = np.asarray(values, dtype=float)
        values = values.reshape(len(values), -1)
        super().__init__((), p=values.shape[1])
        self._t = np.asarray(times, dtype=float)
        self._v = values
        self._v0 = np.ascontiguousarray(values[:, 0])
        self._h = float(self._t[1] - self._t[0]) if len(self._t) > 1 else 1.0
        self._base = base if base is not None and base.terms else None  # analytic terms added on top

    def scalar(self, t: float) -> float:
        k = t / self._h
        i = int(round(k))
        # on the grid (every t_k of the run) the sample itself; between samples linear interpolation
        w = self._v0[i] if abs(k - i) < 1e-9 and 0 <= i < len(self._v0) else float(np.interp(t, self._t, self._v0))
        return float(w) + (self._base.scalar(t) if self._base is not None else 0.0)

    def __call__(self, t: float) -> np.ndarray:
        if self.p == 1:
            return np.array((self.scalar(t),))
        w = np.array([np.interp(t, self._t, self._v[:, i]) for i in range(self.p)])
        return w + self._base(t) if self._base is not None else w

    def sup_norm_bound(self) -> float:
        table = float(np.sqrt((self._v * self._v).sum(axis=1)).max()) if len(self._v) else 0.0
        return table + (self._base.sup_norm_bound() if self._base is not None else 0.0)

    def samples(self) -> tuple[np.ndarray, np.ndarray]:
        """The samples with the analytic terms added: the design estimates gamma_j from them."""
        W = self._v.copy()
        if self._base is not None:
            W += np.array([self._base.values(float(t)) for t in self._t])
        return self._t, W

    def max_omega(self) -> float:
        # sampled: the design's grid is set by the closed-loop modes and the analytic terms
        return self._base.max_omega() if self._base is not None else 0.0

    def to_spec(self) -> list[dict]:
        return [{"kind": "tabulated", "samples": int(len(self._t)), "max_norm": self.sup_norm_bound()}]


@dataclass
class LeaderRun:
    """The estimated effective input of an autonomous leader FMU (module docstring)."""

    signal: TabulatedSignal
    gamma: float  # max ||u_j|| of the run (an estimate)
    residual: float  # max ||(I - B pinv(B)) (x' - A x)||: motion outside the model's reach
    t_end: float

    def note(self, name: str) -> str:
        return (f"leader {name}: plant is an autonomous FMU; gamma_{name} is an ESTIMATE from max ||u_{name}|| = "
                f"{self.gamma:.6g} of its effective input u = pinv(B)(x' - A x) over one run of the FMU on "
                f"[0, {self.t_end:g}] s (not a proven bound); motion outside range(B): {self.residual:.3g}")


def run_autonomous_leader(plant, A: np.ndarray, B: np.ndarray, h_ns: int, steps: int) -> LeaderRun:
    """Step ``plant`` (no inputs) ``steps`` macro steps of ``h_ns`` and estimate its effective input."""
    h = h_ns * 1e-9
    plant.reset()
    X = np.empty((steps + 1, A.shape[0]))
    for k in range(steps + 1):
        x = plant.get_state()
        X[k] = x if x is not None else plant.get_outputs()
        if k < steps:
            plant.step(k * h_ns, h_ns)
    dX = np.gradient(X, h, axis=0, edge_order=2) if steps >= 2 else np.zeros_like(X)
    R = dX - X @ A.T
    Bp = np.linalg.pinv(B)
    U = R @ Bp.T
    out = R - U @ B.T
    times = np.arange(steps + 1) * h
    gamma = float(np.sqrt((U * U).sum(axis=1)).max())
    return LeaderRun(TabulatedSignal(times, U), gamma, float(np.sqrt((out * out).sum(axis=1)).max()), steps * h)


def sample_signal_fmu(agent: str, path, outputs: list[str], h_ns: int, steps: int, scale: np.ndarray,
                      work_dir=None) -> np.ndarray:
    """Outputs ``outputs`` of the signal FMU at ``path`` (no inputs) at t_k = k h, k = 0..steps, times
    ``scale``: a (steps + 1, len) array."""
    from cosim.plants.fmu import FMUPlant

    plant = FMUPlant(f"{agent} (signal FMU)", path, [], outputs, None, allow_no_inputs=True, work_dir=work_dir)
    try:
        W = np.empty((steps + 1, plant.n_outputs))
        for k in range(steps + 1):
            W[k] = plant.get_outputs()
            if k < steps:
                plant.step(k * h_ns, h_ns)
    finally:
        plant.close()
    return W * scale
