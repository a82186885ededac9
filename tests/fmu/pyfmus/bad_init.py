"""Test FMU: the model class raises in __init__ when instantiated (but not at build time)."""
import os

from pythonfmu import Fmi2Causality, Fmi2Slave, Real


class BadInit(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.u = 0.0
        self.y = 0.0
        self.register_variable(Real("u", causality=Fmi2Causality.input, start=0.0))
        self.register_variable(Real("y", causality=Fmi2Causality.output))
        if kwargs.get("instance_name") != "dummyInstance":  # the builder instantiates once with this name
            raise RuntimeError("license server not reachable")

    def do_step(self, t, h):
        return True
