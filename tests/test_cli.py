"""The command line as a user runs it: a real subprocess, real files."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from cosim.log import read_log

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"


def cosim(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cosim", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT, stdin=subprocess.DEVNULL)


def test_run_inprocess_json_summary(tmp_path: Path) -> None:
    out = tmp_path / "obs.mcap"
    r = cosim("run", str(EXAMPLES / "paper_observer.toml"), "--mode", "inprocess", "--t-end", "2",
              "--out", str(out), "--json")
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    assert summary["steps"] == 2000
    assert summary["wall_s"] > 0
    assert set(summary["final"]) == {str(i) for i in range(1, 9)}
    assert len(summary["final"]["3"]["x"]) == 2
    assert set(summary["hull_distance_final"]) == {str(i) for i in range(1, 7)}
    log = read_log(out)
    assert log.complete
    assert "scenario" not in r.stderr.lower() or "warning" in r.stderr.lower()
    assert 'kind = "observer"' in log.scenario_text
    assert "K" in log.design and "L" in log.design


def test_design_json() -> None:
    r = cosim("design", str(EXAMPLES / "paper_adaptive.toml"), "--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    for key in ("P", "K", "Gamma", "alpha", "lambda_min_L1", "hull_weights", "bounds"):
        assert key in d, key
    W = d["hull_weights"]
    assert len(W) == 6 and all(abs(sum(row) - 1) < 1e-9 for row in W)
    r = cosim("design", str(EXAMPLES / "paper_observer.toml"), "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["L"] == [[-6.0], [-11.0]]


def test_broken_scenario_exit_code_and_message(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text((EXAMPLES / "paper_static.toml").read_text().replace("kappa = 0.1", "kappa = -1"))
    r = cosim("run", str(bad), "--mode", "inprocess")
    assert r.returncode == 2
    assert f"{bad}: law.kappa" in r.stderr and "greater than 0" in r.stderr
    assert "Traceback" not in r.stderr


def test_too_large_step_is_refused(tmp_path: Path) -> None:
    r = cosim("run", str(EXAMPLES / "paper_adaptive.toml"), "--mode", "inprocess", "--step", "1e-2",
              "--t-end", "1", "--out", str(tmp_path / "x.mcap"))
    assert r.returncode == 2
    assert "run.step" in r.stderr and "Traceback" not in r.stderr


def test_design_does_not_depend_on_the_horizon() -> None:
    """gamma_j bounds the leaders' inputs over all time: c2, gamma_j and the step verdict are the same for a
    2 s and a 50 s run (observer example: its leaders' observer transient peaks after 3 s; adaptive example
    at h = 1e-4, whose verdict used to change with the horizon)."""
    for example in ("paper_observer.toml", "paper_adaptive.toml"):
        out = {}
        for t_end in ("2", "50"):
            r = cosim("design", str(EXAMPLES / example), "--json", "--t-end", t_end)
            assert r.returncode == 0, r.stderr
            out[t_end] = json.loads(r.stdout)
        a, b = out["2"], out["50"]
        assert a["gammas"] == b["gammas"] and a["gammas_state"] == b["gammas_state"]
        assert a["c2"] == b["c2"]
        assert a["step_check"]["level"] == b["step_check"]["level"]
        assert a["step_check"]["message"] == b["step_check"]["message"]
    assert a["gammas_state"]["7"] > 4.70  # the leader 7 transient peak (4.7054), not the horizon's sample
