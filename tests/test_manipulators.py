"""Manipulators in process (docs/MANIPULATORS.md): validation, and each kind's effect on a real run.

The same manipulated runs distributed: tests/runtime/test_manipulators_distributed.py.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent / "runtime"))

from runtime_helpers import EXAMPLES, with_manipulators  # noqa: E402

from cosim.analysis.containment import load_run  # noqa: E402
from cosim.analysis.metrics import containment_metrics  # noqa: E402
from cosim.inprocess import run_inprocess  # noqa: E402
from cosim.log import read_log  # noqa: E402
from cosim.manipulators import gaussian, uniform  # noqa: E402
from cosim.scenario import ScenarioError, load_scenario  # noqa: E402

SIGNALS = ("x", "y", "u", "v")


@pytest.fixture(scope="module")
def observer():
    return load_scenario(EXAMPLES / "paper_observer.toml")


def _run(s, path, t_end):
    s = s.with_overrides(t_end=t_end)
    run_inprocess(s, out=path, progress=False)
    return read_log(path)


def _diff(a, b, agent, sig="x"):
    ta, va = a.signals(agent, sig)
    tb, vb = b.signals(agent, sig)
    assert np.array_equal(ta, tb)
    return np.abs(va - vb).max(axis=1)


def _equal_logs(a, b, agents):
    for agent in agents:
        for sig in SIGNALS:
            ta, va = a.signals(agent, sig)
            tb, vb = b.signals(agent, sig)
            assert np.array_equal(ta, tb) and np.array_equal(va, vb), (agent, sig)


@pytest.fixture(scope="module")
def plain_log(observer, tmp_path_factory):
    return _run(observer, tmp_path_factory.mktemp("plain") / "plain.mcap", 3.0)


# ------------------------------------------------------------------------------------------- validation


@pytest.mark.parametrize("table,problem", [
    ('kind = "loss"\nsignal = "v"', "manipulators[0].p: a 'loss' manipulator needs p"),
    ('kind = "loss"\nsignal = "v"\np = 1.5', "manipulators[0].p: Input should be less than or equal to 1"),
    ('kind = "delay"\nedges = [[1, 7]]\nn = 3', "manipulators[0].edges: [['1', '7']] are not edges"),
    ('kind = "delay"\nn = 3', "manipulators[0].signal: give signal"),
    ('kind = "dropout"\nagents = ["9"]', "manipulators[0].agents: unknown agents ['9']"),
    ('kind = "noise"\nsigma = 0.1\nwindow = [5.0, 2.0]', "manipulators[0].window: needs 0 <= t_start < t_end"),
    ('kind = "noise"\nsigma = 0.1\nsignal = "u"', "manipulators[0].signal: a 'noise' manipulator acts on y"),
    ('kind = "saturation"\nlimit = 1.0\nn = 2', "manipulators[0].n: not a parameter of a 'saturation'"),
    ('kind = "switching"\ngraph = { edges = [[7, 1], [8, 4]] }',
     "manipulators[0].graph: followers ['2', '3', '5', '6'] have no in-neighbour"),
    ('kind = "fault"\naction = "explode"\nrole = "plant"\nagents = ["1"]\nstep = 3',
     "manipulators[0].action: Input should be"),
    ('kind = "teleport"', "manipulators[0].kind: Input should be"),
])
def test_bad_manipulators_are_named(observer, table, problem):
    with pytest.raises(ScenarioError) as ei:
        with_manipulators(observer, "[[manipulators]]\n" + table)
    assert any(problem in p and p.startswith(str(observer.path)) for p in ei.value.problems), ei.value.problems


def test_draws_are_keyed_and_uniform():
    a = [uniform(0, 1, "v:7>1", k) for k in range(4000)]
    assert a == [uniform(0, 1, "v:7>1", k) for k in range(4000)]  # a function of the key only
    assert a != [uniform(1, 1, "v:7>1", k) for k in range(4000)]
    assert 0.47 < float(np.mean(a)) < 0.53 and min(a) >= 0.0 and max(a) < 1.0
    g = np.array([gaussian(0, 2, "y:1", k) for k in range(4000)])
    assert abs(g.mean()) < 0.06 and 0.94 < g.std() < 1.06


# ------------------------------------------------------------------------------------------- effects


def test_delay_on_edge_7_to_1_changes_follower_1(observer, plain_log, tmp_path):
    s = with_manipulators(observer, '[[manipulators]]\nkind = "delay"\nedges = [[7, 1]]\nn = 20\nwindow = [1.0]')
    log = _run(s, tmp_path / "delay.mcap", 3.0)
    t = log.signals("1", "x")[0] * 1e-9
    d1 = _diff(log, plain_log, "1")
    assert d1[t < 1.0].max() == 0.0  # the window starts at 1 s
    assert d1[t > 1.2].max() > 1e-4
    # leaders never receive: their trajectories are untouched
    assert _diff(log, plain_log, "7").max() == 0.0 and _diff(log, plain_log, "8").max() == 0.0


def test_loss_p0_equals_the_unmanipulated_run_bit_for_bit(observer, plain_log, tmp_path):
    s = with_manipulators(observer, '[[manipulators]]\nkind = "loss"\nsignal = "v"\np = 0.0')
    _equal_logs(_run(s, tmp_path / "p0.mcap", 3.0), plain_log, observer.agent_names)


def test_loss_is_seeded(observer, plain_log, tmp_path):
    text = '[[manipulators]]\nkind = "loss"\nsignal = "v"\np = 0.5\n'
    a = _run(with_manipulators(observer, text), tmp_path / "a.mcap", 3.0)
    b = _run(with_manipulators(observer, text), tmp_path / "b.mcap", 3.0)
    _equal_logs(a, b, observer.agent_names)
    assert _diff(a, plain_log, "1").max() > 1e-6
    seeded = with_manipulators(observer, text)
    seeded.spec.run.seed = 7
    c = _run(seeded, tmp_path / "c.mcap", 3.0)
    assert _diff(a, c, "1").max() > 1e-9


def test_dropout_of_follower_3_shows_in_the_hull_distance_and_recovers(observer, tmp_path):
    base = _run(observer, tmp_path / "base.mcap", 40.0)
    s = with_manipulators(observer, '[[manipulators]]\nkind = "dropout"\nagents = ["3"]\nwindow = [10.0, 15.0]')
    log = _run(s, tmp_path / "drop.mcap", 40.0)
    r0, r1 = load_run(base), load_run(log)
    d0 = containment_metrics(r0.Xf, r0.Xl, r0.W)[0][:, 2]
    d1 = containment_metrics(r1.Xf, r1.Xl, r1.W)[0][:, 2]
    t = r1.t
    assert np.array_equal(d0[t < 10.0], d1[t < 10.0])
    peak = d1[(t >= 10.0) & (t <= 16.0)].max()
    assert peak > 1.0 and peak > 100 * d0[(t >= 10.0) & (t <= 16.0)].max()
    assert d1[t >= 35.0].max() < 0.05 * peak  # rejoined: back towards the hull
    # the plant held its last input over the window: the recorded command kept changing, the state drifted
    events = [e for e in log.events if e["kind"] == "manipulator"]
    assert [(e["phase"], e["t"]) for e in events] == [("start", 10.0), ("end", 15.0)]


def test_switching_uses_the_active_graph_and_flags_assumption_1(observer, plain_log, tmp_path):
    # over [1, 2] s the leaders' edges are gone: a ring of followers with no leader (Assumption 1 fails)
    s = with_manipulators(observer, '''[[manipulators]]
kind = "switching"
window = [1.0, 2.0]
graph = { undirected = [[1, 2], [2, 3], [3, 4], [4, 5], [5, 6], [6, 1]] }
''')
    s2 = s.with_overrides(t_end=3.0)
    res = run_inprocess(s2, out=tmp_path / "sw.mcap", progress=False)
    log = read_log(tmp_path / "sw.mcap")
    assert any("does not satisfy Assumption 1" in w for w in res.warnings)
    assert any(e["kind"] == "warning" and "Assumption 1" in e["message"] for e in log.events)
    t = log.signals("1", "x")[0] * 1e-9
    d = _diff(log, plain_log, "1")
    assert d[t <= 1.0].max() == 0.0 and d[t > 1.1].max() > 1e-5
    assert _diff(log, plain_log, "7").max() == 0.0


def test_saturation_and_quantization_shape_u(observer, plain_log, tmp_path):
    s = with_manipulators(observer, '''[[manipulators]]
kind = "saturation"
limit = 0.5
[[manipulators]]
kind = "quantization"
quantum = 0.125
agents = ["2"]
''')
    log = _run(s, tmp_path / "sat.mcap", 3.0)
    for a in observer.agent_names:
        u = log.signals(a, "u")[1]
        assert np.abs(u).max() <= 0.5
    u2 = log.signals("2", "u")[1]
    assert np.array_equal(u2 / 0.125, np.round(u2 / 0.125))
    assert np.abs(plain_log.signals("1", "u")[1]).max() > 0.5  # it did bind


def test_noise_on_y_is_seeded_and_reaches_the_controller(observer, plain_log, tmp_path):
    text = '[[manipulators]]\nkind = "noise"\nsigma = 0.01\nagents = ["1"]\n'
    a = _run(with_manipulators(observer, text), tmp_path / "a.mcap", 3.0)
    b = _run(with_manipulators(observer, text), tmp_path / "b.mcap", 3.0)
    _equal_logs(a, b, observer.agent_names)
    assert _diff(a, plain_log, "1", "u").max() > 1e-4  # the controller saw the noisy y
    assert _diff(a, plain_log, "7").max() == 0.0


def test_fault_raise_in_process(observer, tmp_path):
    s = with_manipulators(observer, '[[manipulators]]\nkind = "fault"\naction = "raise"\nrole = "controller"\n'
                                    'agents = ["4"]\nstep = 120')
    with pytest.raises(RuntimeError, match=r"injected fault \(manipulators\[0\]\) in controller 4 at step 120"):
        run_inprocess(s.with_overrides(t_end=1.0), out=tmp_path / "f.mcap", progress=False)
    log = read_log(tmp_path / "f.mcap")
    assert log.summary["status"] == "failed" and log.summary["failed_step"] == "120"
    hang = with_manipulators(observer, '[[manipulators]]\nkind = "fault"\naction = "hang"\nrole = "plant"\n'
                                       'agents = ["4"]\nstep = 1')
    named = r"paper_observer.toml: manipulators\[0\].action: 'hang' acts on a node process; run it distributed"
    with pytest.raises(ScenarioError, match=named):
        run_inprocess(hang.with_overrides(t_end=1.0), progress=False)
