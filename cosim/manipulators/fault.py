"""``fault``: a node fails at a macro step -- it raises, hangs or kills its process (the failure-detection
tests' fault injection). In process only ``raise`` applies (the others would stop the test process itself)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from cosim.errors import CosimError
from cosim.manipulators.base import CheckContext, Kind, Wiring, register
from cosim.manipulators.spec import ManipulatorSpec

__all__ = ["Fault", "FaultKind", "InjectedFault"]


class InjectedFault(CosimError, RuntimeError):
    """A ``fault`` manipulator with ``action = "raise"`` fired: the run stops there, as meant (the CLI says so in
    one line, exit 1)."""


@dataclass
class Fault:
    """A ``fault`` manipulator for one node: at step ``step`` the node raises, hangs or kills its process."""

    index: int
    action: str
    step: int
    node: str

    def fire(self) -> None:
        if self.action == "kill":
            import os
            import signal

            os.kill(os.getpid(), signal.SIGKILL)
        if self.action == "hang":  # a busy loop: the process stays alive and heartbeats (bounded)
            import time

            t_end = time.monotonic() + 600.0
            while time.monotonic() < t_end:
                pass
        raise InjectedFault(f"injected fault (manipulators[{self.index}]) in {self.node} at step {self.step}")


class FaultKind(Kind):
    name = "fault"
    needs = frozenset({"action", "role", "step"})
    targets = frozenset({"agents"})
    logs_window = False  # it names itself when it fires (the run's fault event)

    def problems(self, at: str, m: ManipulatorSpec, ctx: CheckContext) -> list[str]:
        if m.agents is None or len(m.agents) != 1:
            return [f"{at}.agents: a fault names exactly one agent"]
        return []

    def target_text(self, m: ManipulatorSpec) -> str:
        return f"{m.role} {(m.agents or ['?'])[0]}"

    def parameter_text(self, m: ManipulatorSpec) -> str:
        return f"action = {m.action}, step = {m.step}"

    def event_window_ns(self, m: ManipulatorSpec, h_ns: int) -> tuple[int, int | None]:
        t = (m.step or 0) * h_ns
        return t, t

    def horizon_warning(self, i: int, m: ManipulatorSpec, s: Any) -> str | None:
        if m.step is not None and m.step >= s.steps:
            return (f"manipulators[{i}] ({self.describe(m)}): step {m.step} is at or after the run's last step "
                    f"({s.steps - 1}, t_end = {s.spec.run.t_end:g} s): it never fires")
        return None

    def inprocess_problem(self, m: ManipulatorSpec) -> str | None:
        if m.action != "raise":
            return f"{m.action!r} acts on a node process; run it distributed (in process only 'raise' applies)"
        return None

    def place(self, w: Wiring, m: ManipulatorSpec, idx: int, k0: int, k1: int | None, seed: int) -> None:
        if m.agents and m.agents[0] == w.agent:
            role = "plant" if m.role == "plant" else "controller"
            w.faults[role] = Fault(idx, str(m.action), int(m.step or 0), f"{m.role} {w.agent}")


register(FaultKind())
