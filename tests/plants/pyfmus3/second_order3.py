"""Test FMU "SecondOrderPlant3" (pythonfmu3, FMI 3 Co-Simulation): the SecondOrderPlant of
tests/plants/pyfmus/second_order.py exported by another tool. States x1, x2 (outputs) taken from its
parameters x1_0, x2_0 when initialisation ends; x' = A x + B (u + BIAS), stepped exactly (zero-order
hold). Tests export variants by rewriting the BIAS line."""
import numpy as np
from pythonfmu3 import Fmi3Causality, Fmi3Slave, Fmi3Variability, Float64
from scipy.linalg import expm

A = np.array([[0.0, 1.0], [-1.0, 1.0]])
BIAS = 0.0
B = np.array([[0.0], [1.0]])


class SecondOrderPlant3(Fmi3Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.time = 0.0
        self.x1 = 0.0
        self.x2 = 0.0
        self.x1_0 = 0.0
        self.x2_0 = 0.0
        self.u = 0.0
        self._h = None
        self.register_variable(Float64("time", causality=Fmi3Causality.independent,
                                       variability=Fmi3Variability.continuous))
        self.register_variable(Float64("u", causality=Fmi3Causality.input, variability=Fmi3Variability.continuous,
                                       start=0.0))
        for nm in ("x1", "x2"):
            self.register_variable(Float64(nm, causality=Fmi3Causality.output,
                                           variability=Fmi3Variability.continuous))
        for nm in ("x1_0", "x2_0"):
            self.register_variable(Float64(nm, causality=Fmi3Causality.parameter, variability=Fmi3Variability.fixed,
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
