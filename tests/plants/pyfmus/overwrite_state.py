"""Test FMU: takes its initial state from its own parameters x1_0, x2_0 when initialisation ends, silently
overwriting the start values given for x1, x2 (as some exporters do). Paper agent dynamics (Euler)."""
from pythonfmu import Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Real


class OverwriteState(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.x1 = 0.0
        self.x2 = 0.0
        self.x1_0 = 0.0
        self.x2_0 = 0.0
        self.u = 0.0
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
        x1, x2 = self.x1, self.x2
        self.x1, self.x2 = x1 + step_size * x2, x2 + step_size * (-x1 + x2 + self.u)
        return True
