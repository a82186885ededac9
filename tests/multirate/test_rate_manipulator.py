"""The ``rate`` manipulator (cosim/manipulators/rate.py; docs/MANIPULATORS.md): over its window an agent's
controller runs at another (period, phase), through the one act rule ``controller_acts``; its named errors;
a whole-run window equal to the static period bit for bit; the update instants switching at the window.
Distributed against in process: tests/runtime/test_multirate_manipulated.py."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from cosim.scenario import ScenarioError, parse_scenario

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = ROOT / "examples"
MULTIRATE = EXAMPLES / "multirate.toml"
SIGNALS = ("y", "u", "v", "x")


def _text(t_end: float = 0.4, base: Path = MULTIRATE, period3: int | None = None) -> str:
    text = base.read_text()
    text = re.sub(r"^t_end = .*$", f"t_end = {t_end!r}", text, count=1, flags=re.M)
    text = re.sub(r"^every = .*$", "every = 1", text, count=1, flags=re.M)
    if period3 is not None:
        text = re.sub(r"^period = 10 .*$", f"period = {period3}", text, count=1, flags=re.M)
    return text


def _rate(window: str = "", period: int = 20, phase: int | None = None, agents: str = '["3"]') -> str:
    extra = (f"\nwindow = {window}" if window else "") + (f"\nphase = {phase}" if phase is not None else "")
    return f'\n[[manipulators]]\nkind = "rate"\nagents = {agents}\nperiod = {period}{extra}\n'


def _run(text: str, out: Path):
    from cosim.inprocess import run_inprocess
    from cosim.log import read_log

    run_inprocess(parse_scenario(text, MULTIRATE), out=out, progress=False)
    return read_log(out)


def _update_steps(log, agent: str) -> list[int]:
    _, u = log.signals(agent, "u")
    return [int(k) for k in np.flatnonzero(np.any(np.diff(u, axis=0) != 0, axis=1)) + 1]


@pytest.mark.parametrize("table,problem", [
    (_rate("[0.105, 0.3]"), "manipulators[0].window: it starts at step 105 (t = 0.105 s), not a step of agent 3's "
                            "controller (period 10, phase 0)"),
    (_rate("[0.11, 0.3]"), "manipulators[0].window: it starts at step 110 (t = 0.11 s), not a step of its period 20 "
                           "with phase 0"),
    (_rate("[0.1, 0.31]"), "manipulators[0].window: from its start to its end (step 310, t = 0.31 s) is 210 steps, "
                           "not a whole number of its periods of 20 steps"),
    (_rate("[0.1, 0.116]", period=4), "manipulators[0].window: it ends at step 116 (t = 0.116 s), not a step of "
                                      "agent 3's controller (period 10, phase 0)"),
    (_rate("[0.1]", period=40, phase=20), "manipulators[0].window: from its start to the run's end (step 400) is "
                                          "300 steps, not a whole number of its periods of 40 steps"),
    (_rate("[0.1, 0.3]", phase=20), "manipulators[0].phase: 20 must be below the period (20)"),
    ('\n[[manipulators]]\nkind = "rate"\nagents = ["3"]\n',
     "manipulators[0].period: a 'rate' manipulator needs period"),
    ('\n[[manipulators]]\nkind = "rate"\nperiod = 5\n', "manipulators[0].agents: a rate manipulator names the agents"),
    (_rate("[0.1, 0.3]") + _rate("[0.2, 0.4]"), "manipulators[1].window: overlaps manipulators[0]'s rate window"),
    (_rate("[0.1, 0.3]", period=5) + '\n[[manipulators]]\nkind = "noise"\nsigma = 0.1\nphase = 1\n',
     "manipulators[1].phase: not a parameter of a 'noise' manipulator"),
])
def test_bad_rate_windows_are_named(table, problem):
    with pytest.raises(ScenarioError) as ei:
        parse_scenario(_text() + table, Path("r.toml"))
    assert any(p.startswith("r.toml: " + problem) for p in ei.value.problems), ei.value.problems


def test_rate_refused_for_the_discontinuous_law():
    text = (EXAMPLES / "paper_discontinuous.toml").read_text() + _rate("[1.0, 2.0]", period=2)
    with pytest.raises(ScenarioError) as ei:
        parse_scenario(text, Path("d.toml"))
    assert any("manipulators[0].period: the discontinuous law (sscdis) cannot run agent 3's controller at a period "
               "of 2 steps" in p for p in ei.value.problems), ei.value.problems


def test_a_whole_run_rate_window_is_the_static_period_bit_for_bit(tmp_path):
    """Follower 3 (period 10) under a rate manipulator of period 20, phase 0, over the whole run, gives the
    scenario with follower 3 at the static period 20 bit for bit (one act rule, one law advance)."""
    a = _run(_text() + _rate(period=20), tmp_path / "a.mcap")
    b = _run(_text(period3=20), tmp_path / "b.mcap")
    for agent in a.agents:
        for sig in SIGNALS:
            assert np.array_equal(a.signals(agent, sig)[1], b.signals(agent, sig)[1]), (agent, sig)
    assert _update_steps(a, "3")[:3] == [20, 40, 60]


def test_the_window_changes_when_u_updates(tmp_path):
    """Follower 3 at period 10, re-timed to period 20 phase 0 over [0.1, 0.3] s (steps 100..299), then to
    period 5 over [0.3, 0.4]: its u changes only at its steps of the rate active then."""
    text = _text() + _rate("[0.1, 0.3]", period=20) + _rate("[0.3]", period=5)
    log = _run(text, tmp_path / "w.mcap")
    ups = _update_steps(log, "3")
    allowed = set(range(10, 100, 10)) | set(range(100, 300, 20)) | set(range(300, 401, 5))
    assert set(ups) <= allowed, sorted(set(ups) - allowed)
    assert any(k % 20 == 10 for k in ups if k < 100)  # the static 10 ms steps before the window
    assert not any(k % 20 for k in ups if 100 <= k < 300)  # 20 ms inside
    assert any(k % 10 == 5 for k in ups if k >= 300)  # 5 ms in the second window
    plain = _run(_text(), tmp_path / "p.mcap")
    _, u_plain = plain.signals("3", "u")
    _, u = log.signals("3", "u")
    assert np.array_equal(u[:101], u_plain[:101]) and not np.array_equal(u[101:], u_plain[101:])
    events = [e["message"] for e in log.events if e["kind"] == "manipulator"]
    assert "manipulators[0] rate on controllers 3 (period = 20, phase = 0): active" in events
    # the analysis counts the re-timed update instants: k = 0, 10, .., 90; 100, 120, .., 280; 300, 305, .., 395
    from cosim.analysis.containment import analyze

    r3 = analyze(tmp_path / "w.mcap").rates["agents"]["3"]
    assert r3["updates"] == 10 + 10 + 20 and r3["u_changes_between_updates"] == 0
    assert r3["rate_windows"] == [[100, 300, 20, 0], [300, None, 5, 0]]
