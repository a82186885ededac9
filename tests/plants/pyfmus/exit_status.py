"""Test FMU: the paper's agent (Euler) whose node process (`cosim node ...`) ends with exit status 7 when
it exits, as a native library that crashes in its exit-time teardown would: the run's data is complete
by then. Any other process that loads it (the scheduler checks the plant's model) exits normally."""
import atexit
import os
import sys

from pythonfmu import Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Real


class ExitStatus(Fmi2Slave):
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
        if sys.argv[1:2] == ["node"]:
            atexit.register(os._exit, 7)

    def do_step(self, current_time, step_size):
        x1, x2 = self.x1, self.x2
        self.x1, self.x2 = x1 + step_size * x2, x2 + step_size * (-x1 + x2 + self.u)
        return True
