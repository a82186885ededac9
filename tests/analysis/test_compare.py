"""compare_logs: finds an injected difference, none where there is none."""

from __future__ import annotations

import numpy as np
import pytest

from cosim.analysis.compare import compare_logs, format_text
from cosim.analysis.synthetic import synthetic_run, write_synthetic_log


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    run = synthetic_run(steps=600)
    d = tmp_path_factory.mktemp("cmp")
    a = d / "a.mcap"
    b = d / "b.mcap"
    write_synthetic_log(a, run)
    write_synthetic_log(b, run, chunk_size=5000)  # same data, different chunking
    return run, d, a, b


def test_identical_runs_match(base):
    run, d, a, b = base
    r = compare_logs(a, b)
    assert r.passed and not r.missing_in_a and not r.missing_in_b
    assert len(r.signals) == 8 * 4 + 6 and r.max_abs() == 0.0
    assert "MATCH" in format_text(r)


def test_injected_difference_is_found(base):
    run, d, a, _ = base
    c = d / "c.mcap"

    def bump(agent, signal, k, v):
        if agent == "3" and signal == "x" and k == 250:
            v = v.copy()
            v[1] += 1e-6
        return v

    write_synthetic_log(c, run, perturb=bump)
    r = compare_logs(a, c, atol=1e-9, rtol=1e-9)
    assert not r.passed
    (bad,) = r.failures
    assert (bad.agent, bad.signal, bad.worst_component) == ("3", "x", 1)
    assert bad.worst_t == pytest.approx(0.25)
    assert bad.max_abs == pytest.approx(1e-6, rel=1e-6)
    assert "DIFFER" in format_text(r)
    # within a looser tolerance it matches
    assert compare_logs(a, c, atol=2e-6).passed
    assert compare_logs(a, c, atol=0, rtol=1e-5).passed


def test_missing_signal_and_time_stamps(base, tmp_path):
    run, d, a, _ = base
    from cosim.log import read_log, RunLogWriter

    la = read_log(a)
    e = tmp_path / "e.mcap"
    with RunLogWriter(e, run_meta={}) as w:  # agent 1's x only, on half the steps, plus an extra signal
        t, x = la.signals("1", "x")
        for k in range(0, t.size, 2):
            w.write_sample(w.channel("1", "x"), int(t[k]), x[k])
        w.write_sample(w.channel("9", "z"), 0, 1.0)
    r = compare_logs(a, e)
    assert not r.passed
    assert "/agent/9/z" in r.missing_in_a and "/agent/1/y" in r.missing_in_b
    (row,) = r.signals
    assert not row.ok and "only in A" in row.note and row.max_abs == 0.0
    r2 = compare_logs(a, e, signals=["x"], common_times=True)
    assert [s.ok for s in r2.signals] == [True] and r2.missing_in_b  # the other agents' x are missing


def test_nan_handling(tmp_path):
    from cosim.log import RunLogWriter

    def write(p, vals):
        with RunLogWriter(p, run_meta={}) as w:
            for k, v in enumerate(vals):
                w.write_sample(w.channel("1", "y"), k, np.array([v]))

    write(tmp_path / "a.mcap", [1.0, np.nan, 3.0])
    write(tmp_path / "b.mcap", [1.0, np.nan, 3.0])
    write(tmp_path / "c.mcap", [1.0, 2.0, 3.0])
    assert compare_logs(tmp_path / "a.mcap", tmp_path / "b.mcap").passed
    assert not compare_logs(tmp_path / "a.mcap", tmp_path / "c.mcap").passed
