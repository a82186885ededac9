"""Test FMU that keeps its state in a MODULE GLOBAL (like exporters that keep state per loaded library)."""
from pythonfmu import Fmi2Causality, Fmi2Slave, Real

STATE = {"x": 0.0}


class GlobalState(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.u = 0.0
        STATE["x"] = 0.0
        self.register_variable(Real("u", causality=Fmi2Causality.input, start=0.0))
        self.register_variable(Real("y", causality=Fmi2Causality.output, getter=lambda: STATE["x"]))

    def do_step(self, t, h):
        STATE["x"] += h * self.u
        return True
