"""Issue 5 end to end: ``cosim run`` logs of the paper examples, analysed from the log alone."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"


def cosim(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cosim", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT, stdin=subprocess.DEVNULL)


@pytest.fixture(scope="module")
def observer_run(tmp_path_factory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("obs") / "observer.mcap"
    r = cosim("run", str(EXAMPLES / "paper_observer.toml"), "--mode", "inprocess", "--t-end", "25",
              "--out", str(out), "--json")
    assert r.returncode == 0, r.stderr
    return out, json.loads(r.stdout)


def _check_report(out: Path, summary: dict, tol: float) -> None:
    r = cosim("analyze", str(out), "--json", "--transient", "18", "--tol", f"{tol:g}")
    assert r.returncode == 0, r.stderr
    a = json.loads(r.stdout)
    assert a["run"]["complete"]
    for name, f in a["followers"].items():
        assert f["hull_distance_post_max"] <= tol, (name, f)
        assert f["entered_tol_at_s"] is not None and f["entered_tol_at_s"] <= 18.0
        assert abs(f["hull_distance_final"] - summary["hull_distance_final"][name]) < 1e-9
    applied = [b for b in a["bounds"] if b["applies"]]
    assert applied and all(b["holds"] for b in applied)


def test_report_shows_followers_inside_hull_and_agrees_with_run(observer_run) -> None:
    """The example as shipped: leaders feed back their state (law.leader_feedback = "state", the default
    since issue 12). Its post-transient hull distance is 0.0700 at most (measured; c2 is half the
    estimate-feedback c2, see tests/test_containment.py), so its band is 0.08."""
    out, summary = observer_run
    _check_report(out, summary, 0.08)


def test_report_of_estimate_feedback_leaders(tmp_path: Path) -> None:
    """Leaders feeding back their observer estimate (the behaviour before issue 12): the 0.06 band."""
    scenario = tmp_path / "observer_estimate.toml"
    scenario.write_text((EXAMPLES / "paper_observer.toml").read_text().replace(
        'kind = "observer"\n', 'kind = "observer"\nleader_feedback = "estimate"\n', 1))
    out = tmp_path / "estimate.mcap"
    r = cosim("run", str(scenario), "--mode", "inprocess", "--t-end", "25", "--out", str(out), "--json")
    assert r.returncode == 0, r.stderr
    _check_report(out, json.loads(r.stdout), 0.06)


def test_paper_figures_and_html(tmp_path: Path) -> None:
    out = tmp_path / "adaptive.mcap"
    r = cosim("run", str(EXAMPLES / "paper_adaptive.toml"), "--mode", "inprocess", "--t-end", "4",
              "--out", str(out))
    assert r.returncode == 0, r.stderr
    plots = tmp_path / "plots"
    r = cosim("analyze", str(out), "--plots", str(plots), "--html", str(tmp_path / "report.html"))
    assert r.returncode == 0, r.stderr
    for name in ("states.png", "gains.png", "phase.png", "containment.png"):
        assert (plots / name).stat().st_size > 10_000, name  # a real figure, not an empty canvas
    html = (tmp_path / "report.html").read_text()
    assert "data:image/png;base64," in html and "adaptive" in html


def test_compare_same_and_injected_difference(observer_run, tmp_path: Path) -> None:
    out, _ = observer_run
    again = tmp_path / "again.mcap"
    r = cosim("run", str(EXAMPLES / "paper_observer.toml"), "--mode", "inprocess", "--t-end", "25",
              "--out", str(again))
    assert r.returncode == 0, r.stderr
    assert cosim("compare", str(out), str(again)).returncode == 0
    changed = tmp_path / "changed.toml"
    changed.write_text((EXAMPLES / "paper_observer.toml").read_text().replace("kappa = 0.1", "kappa = 0.12"))
    other = tmp_path / "other.mcap"
    assert cosim("run", str(changed), "--mode", "inprocess", "--t-end", "25", "--out", str(other)).returncode == 0
    r = cosim("compare", str(out), str(other), "--json")
    assert r.returncode == 1, r.stdout + r.stderr


def test_library_load_gives_dataframes_indexed_by_time(observer_run) -> None:
    from cosim.analysis import load

    out, summary = observer_run
    frames = load(out)
    x = frames["x"]
    assert x.index.name == "t" and x.index[0] == 0.0 and abs(x.index[-1] - 25.0) < 1e-9
    assert abs(x["3.x[1]"].iloc[-1] - summary["final"]["3"]["x"][0]) < 1e-12
    assert set(frames) >= {"y", "u", "v", "x", "timing"}
