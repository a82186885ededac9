"""Test FMU: a linear plant with other dynamics than the paper's agent (x1' = x2, x2' = -4 x1 - 2 x2 + u),
declared in a scenario as if it were the paper's A = [[0, 1], [-1, 1]] (the nominal check must refuse it).
Exact zero-order-hold step (matrix exponential precomputed per step size)."""
import numpy as np
from pythonfmu import Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Real
from scipy.linalg import expm

A = np.array([[0.0, 1.0], [-4.0, -2.0]])
B = np.array([[0.0], [1.0]])


class OtherPlant(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.x1 = 0.0
        self.x2 = 0.0
        self.u = 0.0
        self._h = None
        self.register_variable(Real("u", causality=Fmi2Causality.input, variability=Fmi2Variability.continuous,
                                    start=0.0))
        for nm in ("x1", "x2"):
            self.register_variable(Real(nm, causality=Fmi2Causality.output, variability=Fmi2Variability.continuous,
                                        initial=Fmi2Initial.exact, start=0.0))

    def do_step(self, current_time, step_size):
        if step_size != self._h:
            M = np.zeros((3, 3))
            M[:2, :2], M[:2, 2:] = A * step_size, B * step_size
            E = expm(M)
            self._phi, self._gam, self._h = E[:2, :2], E[:2, 2], step_size
        x = self._phi @ np.array([self.x1, self.x2]) + self._gam * self.u
        self.x1, self.x2 = float(x[0]), float(x[1])
        return True
