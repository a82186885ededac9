"""Test FMU: a harmonic oscillator (x1' = x2, x2' = -x1; states x1, x2 as locals, RK4 sub-steps) whose
outputs y1, y2 are set at initialisation only and never updated by do_step: stale outputs, as some FMI 2
Co-Simulation exports have. Used as an autonomous leader (no inputs)."""
from pythonfmu import Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Real


class StaleOscillator(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.x1 = 0.0
        self.x2 = 0.0
        self.y1 = 0.0
        self.y2 = 0.0
        for nm in ("x1", "x2"):
            self.register_variable(Real(nm, causality=Fmi2Causality.local, variability=Fmi2Variability.continuous,
                                        initial=Fmi2Initial.exact, start=0.0))
        for nm in ("y1", "y2"):
            self.register_variable(Real(nm, causality=Fmi2Causality.output, variability=Fmi2Variability.continuous))

    def exit_initialization_mode(self):
        self.y1, self.y2 = self.x1, self.x2

    def do_step(self, current_time, step_size):
        n = 10
        dt = step_size / n
        x1, x2 = self.x1, self.x2
        for _ in range(n):
            k1 = (x2, -x1)
            k2 = (x2 + 0.5 * dt * k1[1], -(x1 + 0.5 * dt * k1[0]))
            k3 = (x2 + 0.5 * dt * k2[1], -(x1 + 0.5 * dt * k2[0]))
            k4 = (x2 + dt * k3[1], -(x1 + dt * k3[0]))
            x1 += dt / 6.0 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
            x2 += dt / 6.0 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        self.x1, self.x2 = x1, x2
        return True
