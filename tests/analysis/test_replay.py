"""Replay of a controller on a real (short) in-process run's log."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("cosim.inprocess")

from cosim.analysis.replay import ReplayError, format_text, replay  # noqa: E402
from cosim.log import RunLogWriter, read_log  # noqa: E402

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "paper_adaptive.toml"


def _scenario_text(kind: str, every: int, t_end: float) -> str:
    text = EXAMPLE.read_text()
    text = text.replace("every = 10", f"every = {every}").replace("t_end = 50.0", f"t_end = {t_end}")
    text = text.replace('kind = "adaptive"', f'kind = "{kind}"')
    text = text.replace("d0 = 1.0", 'd0 = 1.0\nstep_check = "off"')
    if kind.startswith("observer"):
        text = text.replace("C = [[1.0, 0.0], [0.0, 1.0]]", "C = [[1.0, 0.0]]")
    return text


def _run(tmp_path: Path, kind: str, every: int, t_end: float = 0.2) -> Path:
    from cosim.inprocess import run_inprocess
    from cosim.scenario import parse_scenario

    s = parse_scenario(_scenario_text(kind, every, t_end))
    out = tmp_path / f"{kind}-{every}.mcap"
    run_inprocess(s, out=out, progress=False)
    return out


@pytest.fixture(scope="module")
def adaptive_log(tmp_path_factory):
    return _run(tmp_path_factory.mktemp("replay"), "adaptive", 1)


@pytest.mark.parametrize("agent", ["1", "4", "8"])
def test_free_replay_is_exact(adaptive_log, agent):
    r = replay(adaptive_log, agent)
    assert r.mode == "free" and r.exact and r.steps == 2001
    assert r.passed, format_text(r)
    assert set(r.max_abs) == ({"u", "v", "d"} if agent != "8" else {"u", "v"})
    assert max(r.max_abs.values()) < 1e-12


def _tamper(src: Path, dst: Path, agent: str, signal: str, k_bad: int, delta: float) -> None:
    log = read_log(src)
    with RunLogWriter(dst, run_meta=log.meta, scenario_text=log.scenario_text, design=log.design) as w:
        for a in log.agents:
            for s in log.agent_signals(a):
                t, v = log.signals(a, s)
                c = w.channel(a, s)
                for k in range(t.size):
                    val = v[k] + (delta if (a, s, k) == (agent, signal, k_bad) else 0.0)
                    w.write_sample(c, int(t[k]), val)


def test_tampered_command_is_found(adaptive_log, tmp_path):
    bad = tmp_path / "bad.mcap"
    _tamper(adaptive_log, bad, "2", "u", 1234, 1e-3)
    r = replay(bad, "2")
    assert not r.passed
    assert r.max_abs["u"] == pytest.approx(1e-3, rel=1e-6)
    assert r.first_exceed_t["u"] == pytest.approx(0.1234)
    assert r.max_abs["d"] == 0.0  # the law's own u drives its d: only the recorded u differs


def test_tampered_neighbour_input_changes_the_output(adaptive_log, tmp_path):
    bad = tmp_path / "bad_v.mcap"
    _tamper(adaptive_log, bad, "7", "v", 500, 0.05)  # 7 -> 1: follower 1 sees it
    r = replay(bad, "1")
    assert not r.passed and r.first_exceed_t["u"] == pytest.approx(0.05)


def test_decimated_log_uses_per_step_check(tmp_path):
    log = _run(tmp_path, "observer_adaptive", 7, t_end=0.1)
    r = replay(log, "3")
    assert r.mode == "per-step" and not r.exact
    assert any("did not record every macro step" in n for n in r.notes)
    assert set(r.max_abs) == {"u"}  # v and d are set from the log
    assert r.passed, format_text(r)


def test_replay_errors(adaptive_log, tmp_path):
    with pytest.raises(ReplayError, match="no agent '42'"):
        replay(adaptive_log, "42")
    bare = tmp_path / "bare.mcap"
    with RunLogWriter(bare, run_meta={}) as w:
        w.write_sample(w.channel("1", "y"), 0, np.zeros(2))
    with pytest.raises(ReplayError, match="no scenario.toml"):
        replay(bare, "1")


MANIPULATED = """
[[manipulators]]
kind = "delay"
edges = [[7, 1]]
n = 7
[[manipulators]]
kind = "noise"
agents = ["1"]
sigma = 0.01
[[manipulators]]
kind = "loss"
signal = "v"
p = 0.3
[[manipulators]]
kind = "saturation"
limit = 0.8
[[manipulators]]
kind = "switching"
window = [0.05, 0.12]
graph = { undirected = [[1, 2], [2, 3], [3, 4], [4, 5], [5, 6]], edges = [[7, 1], [8, 6], [7, 3]] }
"""


@pytest.mark.parametrize("kind", ["adaptive", "observer_adaptive"])
def test_free_replay_of_a_manipulated_run_is_exact(tmp_path, kind):
    """Replay runs the lockstep's controller participant with the scenario's manipulators: a manipulated run's
    controller is reproduced bit for bit (and the manipulators did change it)."""
    from cosim.inprocess import run_inprocess
    from cosim.scenario import parse_scenario

    s = parse_scenario(_scenario_text(kind, 1, 0.2) + MANIPULATED)
    out = tmp_path / "manip.mcap"
    run_inprocess(s, out=out, progress=False)
    plain = _run(tmp_path, kind, 1)
    for agent in ("1", "3", "6"):
        r = replay(out, agent)
        assert r.mode == "free" and r.exact and r.passed and max(r.max_abs.values()) == 0.0, format_text(r)
    assert not np.array_equal(read_log(out).signals("1", "u")[1], read_log(plain).signals("1", "u")[1])
