"""Test FMU: the paper's agent (Euler) whose model raises in doStep from t = fail_at on (parameter, default
1 s), as a Python export with a bug does: the FMU returns an error status."""
from pythonfmu import Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Real


class Raising(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.x1 = 0.0
        self.x2 = 0.0
        self.u = 0.0
        self.fail_at = 1.0
        self.register_variable(Real("u", causality=Fmi2Causality.input, variability=Fmi2Variability.continuous,
                                    start=0.0))
        self.register_variable(Real("fail_at", causality=Fmi2Causality.parameter,
                                    variability=Fmi2Variability.fixed, start=1.0))
        for nm in ("x1", "x2"):
            self.register_variable(Real(nm, causality=Fmi2Causality.output, variability=Fmi2Variability.continuous,
                                        initial=Fmi2Initial.exact, start=0.0))

    def do_step(self, current_time, step_size):
        if current_time >= self.fail_at - 1e-12:
            raise RuntimeError(f"model bug at t = {current_time:g}")
        x1, x2 = self.x1, self.x2
        self.x1, self.x2 = x1 + step_size * x2, x2 + step_size * (-x1 + x2 + self.u)
        return True
