"""Test FMU: a signal source with no inputs, w(t) = amplitude cos(omega t) (the paper's leader 8 input)."""
import math

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real


class CosSignal(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.w = 0.0
        self.amplitude = 2.0
        self.omega = 1.0
        self.register_variable(Real("w", causality=Fmi2Causality.output, variability=Fmi2Variability.continuous))
        for nm, v in (("amplitude", 2.0), ("omega", 1.0)):
            self.register_variable(Real(nm, causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed,
                                        start=v))

    def exit_initialization_mode(self):
        self.w = self.amplitude

    def do_step(self, current_time, step_size):
        self.w = self.amplitude * math.cos(self.omega * (current_time + step_size))
        return True
