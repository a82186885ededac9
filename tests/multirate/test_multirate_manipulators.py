"""Manipulators with multi-rate agents (docs/MANIPULATORS.md, Multi-rate agents): the wires act at every base
step on the values as sent (held values included), the law of a held controller reads its manipulated inputs
only at its own steps, a fault fires at its base step whether or not the controller acts then; an agent's
logged u changes only at its own steps. Distributed against in process: tests/runtime/test_multirate_manipulated.py."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from controllers.laws import AgentLaw
from cosim.lockstep.participants import ControllerParticipant
from cosim.manipulators import AgentManipulation
from cosim.manipulators.delay import Delay
from cosim.manipulators.loss import Hold
from cosim.multirate import HeldController
from cosim.scenario import parse_scenario

ROOT = Path(__file__).resolve().parents[2]
MULTIRATE = ROOT / "examples" / "multirate.toml"


class _Recorder(AgentLaw):
    """A stand-in law that records what it is handed: state feedback (v = y), u = the sum of the inputs."""

    __slots__ = ("calls",)

    def __init__(self, neighbors: tuple[str, ...] = ("7",)) -> None:
        self.agent, self.role, self.neighbors = "3", "follower", neighbors
        self.weights, self.exchange_dim, self.n, self.p = np.ones(len(neighbors)), 1, 1, 1
        self.calls: list[tuple[str, float, object]] = []

    def command_values(self, t, y, neighbor_values):
        self.calls.append(("command", t, (tuple(y), tuple(tuple(v) for v in neighbor_values))))
        return (float(y[0] + sum(v[0] for v in neighbor_values)),)

    def advance_values(self, h, y, u):
        self.calls.append(("advance", h, tuple(y)))


def _drive(ctrl, steps: int, h_ns: int = 1_000_000):
    """Every base step k: y = (k,), the neighbour sends (100 + k,); returns the commands and exchanged values."""
    U, V = [], []
    for k in range(steps):
        y = (float(k),)
        V.append(ctrl.exchanged(y))
        U.append(ctrl.command(k * h_ns * 1e-9, y, [(100.0 + k,)]))
        ctrl.advance(h_ns * 1e-9, y, U[-1])
    return U, V


def test_a_held_controller_reads_its_delayed_inputs_in_base_steps():
    """A delay of 2 on y and of 3 on v: at its own steps (period 4, phase 1) the law reads y(k - 2) and the
    neighbour's v(k - 3), base steps, exactly as a single-rate controller would at those steps."""
    law = _Recorder()
    manip = AgentManipulation(y=Delay(0, None, 2), v={"7": Delay(0, None, 3)})
    ctrl = HeldController(ControllerParticipant([law], 1e-3, manip), 4, 1, 1_000_000, 1)
    U, V = _drive(ctrl, 12)
    commands = [c for c in law.calls if c[0] == "command"]
    assert [round(c[1] * 1e3) for c in commands] == [1, 5, 9]  # its own steps only
    for (_, t, (y, nv)) in commands:
        k = round(t * 1e3)
        assert y == (float(max(0, k - 2)),) and nv == ((100.0 + max(0, k - 3),),)
    assert [c[1] for c in law.calls if c[0] == "advance"] == [4e-3] * 3  # over its own period
    assert U == [(0.0,)] + [(0.0 + 100.0,)] * 4 + [(3.0 + 102.0,)] * 4 + [(7.0 + 106.0,)] * 3  # zero, then held
    # v = y as the controller sees it, sent at its steps (the initial value before its first one), held between
    assert V == [(0.0,)] + [(0.0,)] * 3 + [(0.0,)] + [(3.0,)] * 4 + [(7.0,)] * 3


def test_a_loss_sees_every_base_step_of_a_held_controller():
    """A loss of p = 1 on v over steps 2..6 holds the last value that arrived before the window (step 1), even
    though the controller (period 4) did not act at step 1: its wire did."""
    law = _Recorder()
    manip = AgentManipulation(v={"7": Hold(2, 7, 1.0, 0, 0, "v:7>3")})
    ctrl = HeldController(ControllerParticipant([law], 1e-3, manip), 4, 0, 1_000_000, 1)
    _drive(ctrl, 9)
    seen = {round(c[1] * 1e3): c[2][1][0][0] for c in law.calls if c[0] == "command"}
    assert seen == {0: 100.0, 4: 101.0, 8: 108.0}


def _text(**periods: int) -> str:
    text = MULTIRATE.read_text()
    text = re.sub(r"^t_end = .*$", "t_end = 0.4", text, count=1, flags=re.M)
    text = re.sub(r"^every = .*$", "every = 1", text, count=1, flags=re.M)
    for name, line in periods.items():
        text = text.replace(f'name = "{name[1:]}"', f'name = "{name[1:]}"\n{line}', 1)
    return text


MANIPULATORS = """
[[manipulators]]
kind = "noise"
agents = ["3"]
sigma = 0.05
[[manipulators]]
kind = "delay"
signal = "v"
n = 3
[[manipulators]]
kind = "dropout"
agents = ["3"]
window = [0.1, 0.2]
[[manipulators]]
kind = "saturation"
agents = ["7"]
limit = 0.3
"""


def test_manipulated_multirate_run_holds_u_between_the_agents_steps(tmp_path):
    """examples/multirate.toml with phase 3 for follower 3 and four manipulators: it runs, the manipulators act
    (the log differs from the unmanipulated run), and every agent's logged u changes only at its own steps."""
    from cosim.inprocess import run_inprocess
    from cosim.log import read_log

    text = _text(a3="phase = 3")
    s = parse_scenario(text + MANIPULATORS, MULTIRATE)
    run_inprocess(s, out=tmp_path / "m.mcap", progress=False)
    run_inprocess(parse_scenario(text, MULTIRATE), out=tmp_path / "p.mcap", progress=False)
    m, p = read_log(tmp_path / "m.mcap"), read_log(tmp_path / "p.mcap")
    assert m.summary["status"] == "completed"
    for a in s.agent_names:
        q, ph = s.period_of(a), s.phase_of(a)
        _, u = m.signals(a, "u")
        changes = np.flatnonzero(np.any(np.diff(u, axis=0) != 0, axis=1)) + 1
        assert all((k - ph) % q == 0 for k in changes), (a, changes[:10])
        # every agent but leader 8 (it receives nothing and nothing shapes its u) is reached by a manipulator
        assert np.array_equal(u, p.signals(a, "u")[1]) == (a == "8"), a
    _, u7 = m.signals("7", "u")
    assert np.abs(u7).max() <= 0.3  # saturated as emitted, held saturated


def test_a_fault_fires_at_a_base_step_the_controller_skips(tmp_path):
    """Follower 3 acts at k = 3, 13, ...: a fault at step 5 still fires at step 5 (a node fails at a base step)."""
    from cosim.inprocess import run_inprocess

    text = _text(a3="phase = 3") + ('[[manipulators]]\nkind = "fault"\naction = "raise"\nrole = "controller"\n'
                                    'agents = ["3"]\nstep = 5\n')
    with pytest.raises(RuntimeError, match=r"injected fault \(manipulators\[0\]\) in controller 3 at step 5"):
        run_inprocess(parse_scenario(text, MULTIRATE), out=tmp_path / "f.mcap", progress=False)
