"""Test FMU "NegatedPlant" (pythonfmu): the SecondOrderPlant of second_order.py with its states in the
negated basis z = -x, as an exporter may choose: states z1, z2 (outputs) taken from its parameters z1_0,
z2_0 when initialisation ends, outputs y = -z (= the nominal x). z' = A z + (-B) u, stepped exactly (zero-
order hold, matrix exponential per step size): the same plant as x' = A x + B u, y = x."""
import numpy as np
from pythonfmu import Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Real
from scipy.linalg import expm

A = np.array([[0.0, 1.0], [-1.0, 1.0]])  # T A T^-1 with T = -I
B = -np.array([[0.0], [1.0]])  # T B


class NegatedPlant(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.z1 = self.z2 = self.z1_0 = self.z2_0 = 0.0
        self.y1 = self.y2 = 0.0
        self.u = 0.0
        self._h = None
        self.register_variable(Real("u", causality=Fmi2Causality.input, variability=Fmi2Variability.continuous,
                                    start=0.0))
        for nm in ("z1", "z2"):
            self.register_variable(Real(nm, causality=Fmi2Causality.output, variability=Fmi2Variability.continuous,
                                        initial=Fmi2Initial.exact, start=0.0))
        for nm in ("y1", "y2"):
            self.register_variable(Real(nm, causality=Fmi2Causality.output, variability=Fmi2Variability.continuous,
                                        initial=Fmi2Initial.exact, start=0.0))
        for nm in ("z1_0", "z2_0"):
            self.register_variable(Real(nm, causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed,
                                        start=0.0))

    def exit_initialization_mode(self):
        self.z1, self.z2 = self.z1_0, self.z2_0
        self.y1, self.y2 = -self.z1, -self.z2

    def do_step(self, current_time, step_size):
        if step_size != self._h:
            M = np.zeros((3, 3))
            M[:2, :2], M[:2, 2:] = A * step_size, B * step_size
            E = expm(M)
            self._phi, self._gam, self._h = E[:2, :2], E[:2, 2], step_size
        z = self._phi @ np.array([self.z1, self.z2]) + self._gam * self.u
        self.z1, self.z2 = float(z[0]), float(z[1])
        self.y1, self.y2 = -self.z1, -self.z2
        return True
