"""Test FMU "SecondOrderPlant" (pythonfmu), shaped like third-party exports: states x1, x2 (outputs,
initial = exact, so their start values look settable) that the FMU overwrites from its own parameters
x1_0, x2_0 when initialisation ends. The paper's agent x' = A x + B (u + BIAS), stepped exactly (zero-order
hold, matrix exponential per step size). Tests export variants by rewriting the A and BIAS lines."""
import numpy as np
from pythonfmu import Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Real
from scipy.linalg import expm

A = np.array([[0.0, 1.0], [-1.0, 1.0]])
BIAS = 0.0
B = np.array([[0.0], [1.0]])


class SecondOrderPlant(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.x1 = 0.0
        self.x2 = 0.0
        self.x1_0 = 0.0
        self.x2_0 = 0.0
        self.u = 0.0
        self._h = None
        self.register_variable(Real("u", causality=Fmi2Causality.input, variability=Fmi2Variability.continuous,
                                    start=0.0))
        for nm in ("x1", "x2"):
            self.register_variable(Real(nm, causality=Fmi2Causality.output, variability=Fmi2Variability.continuous,
                                        initial=Fmi2Initial.exact, start=0.0))
        for nm in ("x1_0", "x2_0"):
            self.register_variable(Real(nm, causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed,
                                        start=0.0))

    def exit_initialization_mode(self):
        self.x1, self.x2 = self.x1_0, self.x2_0

    def do_step(self, current_time, step_size):
        if step_size != self._h:
            M = np.zeros((3, 3))
            M[:2, :2], M[:2, 2:] = A * step_size, B * step_size
            E = expm(M)
            self._phi, self._gam, self._h = E[:2, :2], E[:2, 2], step_size
        x = self._phi @ np.array([self.x1, self.x2]) + self._gam * (self.u + BIAS)
        self.x1, self.x2 = float(x[0]), float(x[1])
        return True
