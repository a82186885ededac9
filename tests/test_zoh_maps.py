"""Every runner steps with the scheduler's ZOH maps (cosim.build.zoh_maps, scipy.linalg.expm, computed once):
the paper's static run equals, bit for bit, the same run with maps computed here by scipy.linalg.expm, and
the distributed run (whose nodes get the maps in CONFIG) equals the in-process run bit for bit."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import scipy.linalg as sla

ROOT = Path(__file__).resolve().parents[1]


def _scenario(name: str, t_end: float):
    from cosim.scenario import load_scenario

    return load_scenario(ROOT / "examples" / name).with_overrides(t_end=t_end)


def _scipy_maps(s, design) -> dict:
    """What the maps must be: scipy.linalg.expm of the block matrices, written out here."""
    h = s.h_ns * 1e-9
    A, B = design.A, design.B
    n, p = B.shape
    out = {}
    for name in s.agent_names:
        M = np.zeros((n + p, n + p))
        M[:n, :n], M[:n, n:] = A, B
        plant = sla.expm(M * h)[:n, :]
        obs = None
        if design.L is not None and s.spec.law.kind.startswith("observer"):
            C, L = design.C, design.L
            q = C.shape[0]
            Z = np.zeros((n + p + q, n + p + q))
            Z[:n, :n], Z[:n, n:n + p], Z[:n, n + p:] = A + L @ C, B, -L
            obs = sla.expm(Z * h)[:n, :]
        out[name] = {"plant": plant, "observer": obs}
    return out


def _signals(path) -> dict:
    from cosim.log.reader import read_log

    log = read_log(path)
    return {(a, sig): log.signals(a, sig) for a in log.agents for sig in log.agent_signals(a)}


def _bitwise_equal(a: dict, b: dict) -> list:
    """The (agent, signal) channels whose times or values differ in any bit."""
    assert a.keys() == b.keys()
    return [k for k in a if not (np.array_equal(a[k][0], b[k][0]) and np.array_equal(a[k][1], b[k][1]))]


@pytest.mark.parametrize("example", ["paper_static.toml", "paper_observer.toml"])
def test_runner_maps_are_scipys(example):
    from cosim.build import build_design, build_laws, build_plant, zoh_maps

    s = _scenario(example, 0.01)
    design = build_design(s)
    maps, ref = zoh_maps(s, design), _scipy_maps(s, design)
    laws = build_laws(s, design, maps=maps)
    for a in s.agent_names:
        assert np.array_equal(maps[a]["plant"], ref[a]["plant"]), a
        assert np.array_equal(build_plant(s, a).step_map(s.h_ns), ref[a]["plant"]), a  # without maps: scipy too
        if ref[a]["observer"] is not None and s.agent(a).role == "follower":
            assert np.array_equal(maps[a]["observer"], ref[a]["observer"]), a
            assert np.array_equal(laws[a].observer_map(s.h_ns * 1e-9), ref[a]["observer"]), a


def test_static_paper_run_equals_the_run_with_scipy_expm_maps_bit_for_bit(tmp_path, monkeypatch):
    import cosim.inprocess as ip
    from cosim.inprocess import run_inprocess

    s = _scenario("paper_static.toml", 0.5)
    run_inprocess(s, out=tmp_path / "run.mcap", progress=False)
    monkeypatch.setattr(ip, "zoh_maps", _scipy_maps)
    run_inprocess(s, out=tmp_path / "scipy.mcap", progress=False)
    assert _bitwise_equal(_signals(tmp_path / "run.mcap"), _signals(tmp_path / "scipy.mcap")) == []

    # the test can fail: maps one ulp off give another log
    def off_by_an_ulp(s, design):
        maps = _scipy_maps(s, design)
        for m in maps.values():
            m["plant"] = np.nextafter(m["plant"], np.inf)
        return maps

    monkeypatch.setattr(ip, "zoh_maps", off_by_an_ulp)
    run_inprocess(s, out=tmp_path / "ulp.mcap", progress=False)
    assert _bitwise_equal(_signals(tmp_path / "run.mcap"), _signals(tmp_path / "ulp.mcap"))


@pytest.mark.distributed
def test_distributed_static_run_equals_inprocess_bit_for_bit(tmp_path):
    from cosim.inprocess import run_inprocess
    from cosim.runtime import DistributedOptions, run_distributed

    s = _scenario("paper_static.toml", 0.05)
    run_inprocess(s, out=tmp_path / "inproc.mcap", progress=False)
    run_distributed(s, DistributedOptions(out=tmp_path / "dist.mcap", progress=False))
    assert _bitwise_equal(_signals(tmp_path / "inproc.mcap"), _signals(tmp_path / "dist.mcap")) == []
