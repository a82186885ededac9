"""Test FMU: the paper's agent (Euler) that asks to end the simulation at t = 2 s (do_step returns False,
which pythonfmu reports as fmi2Discard with fmi2Terminated = true)."""
from pythonfmu import Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Real


class Terminating(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.x1 = 0.0
        self.x2 = 0.0
        self.u = 0.0
        self.register_variable(Real("u", causality=Fmi2Causality.input, variability=Fmi2Variability.continuous,
                                    start=0.0))
        for nm in ("x1", "x2"):
            self.register_variable(Real(nm, causality=Fmi2Causality.output, variability=Fmi2Variability.continuous,
                                        initial=Fmi2Initial.exact, start=0.0))

    def do_step(self, current_time, step_size):
        if current_time + step_size > 2.0 + 1e-9:
            self.log("reached the end of the recorded road profile at t = 2 s")
            return False
        x1, x2 = self.x1, self.x2
        self.x1, self.x2 = x1 + step_size * x2, x2 + step_size * (-x1 + x2 + self.u)
        return True
