"""Adding a law kind: one record plus one AgentLaw class (``tests/support/toy_law.py``), nothing in cosim.

The toy kind is selected by a scenario (``[law] kind = "toy_leaky"``, ``module = "toy_law"``) and runs in
process and distributed (real Zenoh node processes, which import the module from the CONFIG's scenario);
its internal state ``z``, named only by the record's ``logged_internals``, is in both MCAP logs and equal.
"""

from __future__ import annotations

import math
import os
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
SUPPORT = ROOT / "tests" / "support"
EXAMPLES = ROOT / "examples"
T_END = 0.3


@pytest.fixture
def toy_path(monkeypatch):
    """The plug-in's folder on this process's path and on every node process's (PYTHONPATH)."""
    monkeypatch.syspath_prepend(str(SUPPORT))
    pp = os.environ.get("PYTHONPATH", "")
    monkeypatch.setenv("PYTHONPATH", str(SUPPORT) + (os.pathsep + pp if pp else ""))
    return SUPPORT


def _toy_text(kind: str = "toy_leaky", module: str | None = "toy_law") -> str:
    text = (EXAMPLES / "paper_static.toml").read_text()
    law = f'kind = "{kind}"\n' + (f'module = "{module}"\n' if module else "")
    text = text.replace('kind = "static"\n', law, 1).replace("t_end = 50.0", f"t_end = {T_END}", 1)
    text = text.replace("every = 10", "every = 1", 1)  # every step: z is recomputed from the logged x below
    assert law in text and f"t_end = {T_END}" in text and "every = 1\n" in text
    return text


def _toy_scenario():
    from cosim.scenario import parse_scenario

    return parse_scenario(_toy_text(), EXAMPLES / "toy.toml")


def test_registered_kind_is_read_by_every_consumer(toy_path):
    """The scenario's module registers the kind; design, advisor, make_laws and the generator read its record."""
    from controllers.advisor import advise_step
    from controllers.registry import LAW_KINDS, fixed_layer_gain
    from cosim.build import build_design, build_graph, build_laws
    from cosim.generate import generate_scenario
    from cosim.scenario import ADAPTIVE_LAWS, OBSERVER_LAWS

    s = _toy_scenario()
    rec = LAW_KINDS["toy_leaky"]
    assert rec.logged_internals == ("z",) and "toy_leaky" not in OBSERVER_LAWS and "toy_leaky" not in ADAPTIVE_LAWS
    from controllers.design import FIXED_GAIN_KINDS, STATE_FEEDBACK_KINDS
    from controllers.design import LAW_KINDS as DESIGN_KINDS

    # the design's tuples are live views of the registry: the plug-in kind is in them
    assert "toy_leaky" in DESIGN_KINDS and "toy_leaky" in FIXED_GAIN_KINDS and "toy_leaky" in STATE_FEEDBACK_KINDS
    assert tuple(DESIGN_KINDS)[:5] == ("discontinuous", "static", "adaptive", "observer", "observer_adaptive")
    graph = build_graph(s)
    design = build_design(s, graph)
    assert design.law_kind == "toy_leaky" and design.bounds["applies"] == "theorem2_D1"
    assert design.c1 is not None and design.c2 is not None
    laws = build_laws(s, design, graph)
    for f in s.followers:
        assert type(laws[f]).__name__ == "LeakyStaticLaw"
        assert {name: laws[f].internals()[name] for name in rec.logged_internals} == {"z": 0.0}
    adv = advise_step(design, graph, "toy_leaky")
    assert adv.details["layer_gain"][0] == fixed_layer_gain(design.c1, design.c2, design.kappa, None)
    assert 'kind = "toy_leaky"' in generate_scenario(3, 2, law="toy_leaky")


def test_module_key_is_in_the_dump_only_when_given(toy_path):
    """A node's CONFIG carries ``spec`` (the scenario's dump): without a plug-in it is what it was before."""
    from cosim.scenario import load_scenario

    plain = load_scenario(EXAMPLES / "paper_static.toml").spec.model_dump(mode="json")["law"]
    assert "module" not in plain and list(plain)[0] == "kind"
    assert _toy_scenario().spec.model_dump(mode="json")["law"]["module"] == "toy_law"


def test_unknown_kind_and_missing_module_are_named_errors(toy_path):
    from cosim.scenario import ScenarioError, parse_scenario

    with pytest.raises(ScenarioError) as ei:
        parse_scenario(_toy_text(kind="no_such_law", module=None), Path("bad.toml"))
    msg = str(ei.value)
    assert "bad.toml: law.kind:" in msg and "'no_such_law' is not registered" in msg and "'static'" in msg
    with pytest.raises(ScenarioError) as ei:
        parse_scenario(_toy_text(kind="toy_other", module="no_such_module_x"), Path("bad.toml"))
    assert "bad.toml: law.module:" in str(ei.value) and "no_such_module_x" in str(ei.value)


def _z_from_states(s, log, f):
    from toy_law import LEAK

    from cosim.build import build_design, build_graph

    graph = build_graph(s)
    K = build_design(s, graph).K
    x = {a: log.signals(a, "x")[1] for a in s.agent_names}
    e = sum(w * (x[f] - x[j]) for j, w in graph.in_neighbors(f))
    nw = np.linalg.norm(e @ K.T, axis=1)
    h = s.spec.run.step
    a, b = math.exp(-LEAK * h), -math.expm1(-LEAK * h) / LEAK
    z = np.zeros(len(nw))
    for k in range(len(nw) - 1):
        z[k + 1] = a * z[k] + b * nw[k]
    return z


def _z(log, agents):
    return {a: log.signals(a, "z") for a in agents}


def test_toy_law_in_process_logs_its_internal_state(tmp_path, toy_path):
    """In process: ``z`` of every follower is a channel of the MCAP log, and it is the law's state
    (``z_0 = 0``, ``z_{k+1} = exp(-lam h) z_k + (1 - exp(-lam h)) / lam ||K e_k||`` recomputed from the logged
    states; state feedback: y = x); a leader runs LeaderLaw and has none."""
    from cosim.inprocess import run_inprocess
    from cosim.log import read_log

    s = _toy_scenario()
    run_inprocess(s, out=tmp_path / "inproc.mcap", progress=False)
    log = read_log(tmp_path / "inproc.mcap")
    assert log.complete
    for f, (t, z) in _z(log, s.followers).items():
        assert z.shape == (s.steps + 1, 1) and np.array_equal(t, log.signals(f, "x")[0]), f
        assert z[0, 0] == 0.0 and z[-1, 0] > 0.0, f  # it integrates ||w|| (the followers start off the hull)
        assert np.allclose(z[:, 0], _z_from_states(s, log, f), rtol=1e-12, atol=1e-12), f
    for leader in s.leaders:
        assert not log.has(leader, "z")


@pytest.mark.distributed
def test_toy_law_runs_distributed_with_its_state_logged_as_in_process(tmp_path, toy_path):
    """Distributed (one process per plant and controller, real Zenoh): the node processes import the plug-in
    named by the CONFIG's scenario, and the log's ``z`` equals the in-process one bit for bit."""
    from cosim.inprocess import run_inprocess
    from cosim.log import read_log
    from cosim.runtime import run_distributed

    s = _toy_scenario()
    run_inprocess(s, out=tmp_path / "inproc.mcap", progress=False)
    res = run_distributed(s, out=tmp_path / "dist.mcap", progress=False)
    a, b = read_log(tmp_path / "inproc.mcap"), read_log(tmp_path / "dist.mcap")
    assert a.complete and b.complete and b.meta["mode"] == "distributed"
    za, zb = _z(a, s.followers), _z(b, s.followers)
    for f in s.followers:
        (ta, va), (tb, vb) = za[f], zb[f]
        assert np.array_equal(ta, tb) and np.array_equal(va, vb), f  # the same numbers in both modes
        assert va[-1, 0] > 0.0, f
    for leader in s.leaders:
        assert not b.has(leader, "z")
    for sig in ("x", "u"):
        for ag in s.agent_names:
            assert np.array_equal(a.signals(ag, sig)[1], b.signals(ag, sig)[1]), (ag, sig)
    sys.path.insert(0, str(ROOT / "tests" / "runtime"))
    from runtime_helpers import assert_no_leftovers

    assert_no_leftovers(res.run_id)
