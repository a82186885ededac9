"""Test FMU: y' = u (Euler), an Integer output `count`; y becomes NaN once t >= t_nan; stops (do_step -> False) once t >= t_stop."""
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real


class NanAfter(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.u = 0.0
        self.y = 0.0
        self.t_nan = 1e9
        self.t_stop = 1e9
        self.count = 0
        self.register_variable(Real("u", causality=Fmi2Causality.input, start=0.0))
        self.register_variable(Real("y", causality=Fmi2Causality.output))
        self.register_variable(Real("t_nan", causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed, start=1e9))
        self.register_variable(Integer("count", causality=Fmi2Causality.output))
        self.register_variable(Real("t_stop", causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed, start=1e9))

    def do_step(self, t, h):
        if t + h > self.t_stop + 1e-12:
            return False
        self.y = self.y + h * self.u
        self.count += 1
        if t + h >= self.t_nan - 1e-12:
            self.y = float("nan")
        return True
