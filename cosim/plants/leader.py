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
``gamma_j`` is then ``max ||u_j||`` over the window [0, ``plant.gamma_window``] (an ESTIMATE from one run,
not a proven bound; the same for every ``t_end``), and the part of ``x_j'`` outside the range of B (motion
the model cannot produce) is reported. An FMU whose outputs stay put across a step while its states move
(stale outputs) is refused.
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
    gamma: float  # max ||u_j|| over the window (an estimate)
    residual: float  # max ||(I - B pinv(B)) (x' - A x)|| over the horizon: motion outside the model's reach
    t_end: float  # the end of the gamma window [s]

    def note(self, name: str) -> str:
        return (f"leader {name}: plant is an autonomous FMU; gamma_{name} is an ESTIMATE from max ||u_{name}|| = "
                f"{self.gamma:.6g} of its effective input u = pinv(B)(x' - A x) over one run of the FMU on the "
                f"window [0, {self.t_end:g}] s (plant.gamma_window; not a proven bound); motion outside range(B): "
                f"{self.residual:.3g}")


def run_autonomous_leader(plant, A: np.ndarray, B: np.ndarray, h_ns: int, steps: int,
                          window_steps: int | None = None) -> LeaderRun:
    """Step ``plant`` (no inputs) and estimate its effective input on the macro-step grid t_k, k = 0..steps.

    The table covers the window k <= W = max(steps, window_steps) (default: the horizon) and the FMU is run
    W + 2 steps, so that every sample is an interior point of the central differences: u_j(t_k) does not
    depend on the horizon (a run's first seconds equal a longer run's), and gamma_j = max ||u_j(t_k)|| over
    the window is the same for every t_end up to ``window_steps``. Stale outputs -- outputs that do not
    change across a doStep while the mapped states do -- are a PlantError naming the agent, time and
    variables."""
    h = h_ns * 1e-9
    window = max(steps, steps if window_steps is None else int(window_steps))  # the table's last sample
    total = window + 2
    plant.reset()
    X = np.empty((total + 1, A.shape[0]))
    y_prev: np.ndarray | None = None
    x_prev: np.ndarray | None = None
    for k in range(total + 1):
        x = plant.get_state()
        y = plant.get_outputs()
        X[k] = x if x is not None else y
        if x is not None and x_prev is not None and np.any(x != x_prev) and y_prev is not None \
                and np.array_equal(y, y_prev):
            _stale(plant, (k - 1) * h, k * h)
        x_prev, y_prev = x, y
        if k < total:
            plant.step(k * h_ns, h_ns)
    dX = np.gradient(X, h, axis=0, edge_order=2)[:window + 1]
    R = dX - X[:window + 1] @ A.T
    Bp = np.linalg.pinv(B)
    U = R @ Bp.T
    out = R - U @ B.T
    times = np.arange(window + 1) * h
    gamma = float(np.sqrt((U * U).sum(axis=1)).max())
    return LeaderRun(TabulatedSignal(times, U), gamma, float(np.sqrt((out * out).sum(axis=1)).max()), window * h)


def _stale(plant, t0: float, t1: float) -> None:
    from cosim.plants.base import PlantError

    ynames = getattr(getattr(plant, "_y", None), "names", "the outputs")
    xnames = getattr(getattr(plant, "_x", None), "names", "the states")
    raise PlantError(f"agent {plant.name!r}: the FMU's outputs {ynames} did not change across the doStep "
                     f"[{t0:.9g}, {t1:.9g}] s while its states {xnames} did: stale outputs (the FMU updates its "
                     "outputs later than its states, so the leader's y and the gamma estimate would be wrong); map "
                     "the state variables as outputs, or use the FMU's Model Exchange interface")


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
