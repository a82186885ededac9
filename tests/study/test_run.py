"""Studies on a real Dask LocalCluster (worker processes on loopback): the example studies on reduced
grids and short horizons, failing runs as rows, reproducible scenarios, resumption, the report."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from cosim.analysis import analyze
from cosim.inprocess import run_inprocess
from cosim.scenario import parse_scenario
from cosim.study import read_table, run_study, scenario_text
from cosim.study.report import build_report, format_text, render_html, step_map

from .conftest import ROOT, STUDIES, write_study


def test_kappa_sweep_reduced(tmp_path: Path, client) -> None:
    short = {"run.t_end": 0.3, "study.transient": 0.2}
    t = run_study(STUDIES / "kappa_sweep.toml", tmp_path / "k", client=client, limit=4, overrides=short,
                  progress=False)
    assert len(t) == 4 and set(t["law.kind"]) == {"static", "adaptive"}
    assert (t["status"] == "ok").all(), t["error"].tolist()
    assert set(t.loc[t["law"] == "static", "bound_name"]) == {"theorem2_D1"}
    assert set(t.loc[t["law"] == "adaptive", "bound_name"]) == {"theorem3_D2.rigorous"}
    assert t["xi_final"].notna().all() and t["xi_ultimate"].notna().all()
    assert (t["wall_s"] > 0).all() and (t["cpu_s"] > 0).all()
    assert (t["xi_ultimate"] >= t["xi_final"]).all()  # the post-transient max includes the last sample
    # the adaptive gains are recorded (their max includes d_i(0) = 1); the static law has none
    ad = t.loc[t["law"] == "adaptive", "d_max"]
    assert ad.notna().all() and (ad >= 1.0).all() and t.loc[t["law"] == "static", "d_max"].isna().all()
    # Theorem 2's residual set grows with kappa (sqrt(kappa) in D1)
    st = t[t["law"] == "static"].sort_values("kappa")
    assert st["kappa"].is_monotonic_increasing and st["bound_xi_norm"].is_monotonic_increasing
    # resumable: a second call runs nothing and returns the same table
    again = run_study(STUDIES / "kappa_sweep.toml", tmp_path / "k", client=client, limit=4, overrides=short,
                      progress=False)
    pd.testing.assert_frame_equal(again, t)


def test_step_map_reduced_and_report(tmp_path: Path, client) -> None:
    out = tmp_path / "s"
    t = run_study(STUDIES / "step_map.toml", out, client=client, progress=False,
                  overrides={"run.t_end": 1.0}, limit=6)
    assert len(t) == 6 and t["law.kappa"].nunique() >= 2 and t["run.step"].nunique() >= 2
    assert t["h_faithful_s"].notna().all()
    # the advisor's faithful step grows with kappa (the in-layer gain is c1 + c2 / kappa)
    adv = t.groupby("law.kappa")["h_faithful_s"].first()
    assert adv.is_monotonic_increasing
    sm = step_map(t, ["law.kappa", "run.step"])
    assert sm is not None and {b["kappa"] for b in sm.boundaries} == set(t["law.kappa"])
    r = build_report(out)
    text = format_text(r)
    assert "step map: divergence boundary vs the macro-step advisor" in text and "h_faithful" in text
    page = render_html(r)
    assert page.count("<img") >= 1 and "divergence map" in page and "Per-factor summary" in page


def test_monte_carlo_reduced_reproducible_scenarios(tmp_path: Path, client) -> None:
    out = tmp_path / "m"
    t = run_study(STUDIES / "monte_carlo.toml", out, client=client, limit=3, overrides={"run.t_end": 0.5},
                  progress=False)
    assert (t["status"] == "ok").all() and t["x0_seed"].nunique() == 3
    assert set(t["worker"]) <= set(client.scheduler_info()["workers"]) and t["worker"].str.startswith("tcp://127.0.0.1:").all()
    row = t.iloc[1]
    s = parse_scenario(scenario_text(out, row["run_id"]), ROOT / "examples" / "paper_observer.toml")
    assert s.spec.run.t_end == 0.5
    res = run_inprocess(s, out=tmp_path / "again.mcap", progress=False)
    a = analyze(tmp_path / "again.mcap", tol=0.05, transient=20.0)
    assert a.containment["xi_norm_final"] == pytest.approx(row["xi_final"], rel=1e-12)
    assert res.steps == row["steps"]
    # the CLI prints the same text; an unknown id is an error naming it
    from typer.testing import CliRunner

    from cosim.cli import app

    cli = CliRunner().invoke(app, ["study", "scenario", str(out), row["run_id"]])
    assert cli.exit_code == 0 and cli.stdout == scenario_text(out, row["run_id"])
    bad = CliRunner().invoke(app, ["study", "scenario", str(out), "r99999-nope"])
    assert bad.exit_code == 2 and "no run 'r99999-nope'" in bad.output


def test_graphs_reduced(tmp_path: Path, client) -> None:
    t = run_study(STUDIES / "graphs.toml", tmp_path / "g", client=client, limit=2, overrides={"run.t_end": 0.3},
                  progress=False)
    assert len(t) == 2 and (t["status"] == "ok").all() and t["graph_seed"].nunique() == 2
    for text in t["scenario_toml"]:
        s = parse_scenario(text)
        assert len(s.followers) == 16 and len(s.leaders) == 3


def test_failing_and_diverging_runs_are_rows(tmp_path: Path, client) -> None:
    # the adaptive law at h = 1e-2 runs away (PAPER_NOTES), the advisor refuses h = 0.05 for the static law
    p = write_study(tmp_path, """
[overrides]
"run.t_end" = 20.0
[grid]
"law.kind" = ["adaptive", "static"]
"run.step" = [0.01, 0.05]
""", base="paper_adaptive.toml")
    p.write_text(p.read_text().replace("[overrides]", '[overrides]\n"law.step_check" = "refuse"'))
    t = run_study(p, tmp_path / "f", client=client, progress=False)
    assert len(t) == 4
    assert (t["status"] == "failed").all()  # the advisor refuses all four steps...
    assert t["error"].str.contains("StepSizeError").all()
    # a failed run is not run again, unless asked
    assert run_study(p, tmp_path / "f", client=client, progress=False)["started_utc"].tolist() == t["started_utc"].tolist()
    retried = run_study(p, tmp_path / "f", client=client, progress=False, retry_failed=True)
    assert len(retried) == 4 and (retried["started_utc"].to_numpy() > t["started_utc"].to_numpy()).all()
    p.write_text(p.read_text().replace('"law.step_check" = "refuse"', '"law.step_check" = "off"'))
    t = run_study(p, tmp_path / "f2", client=client, progress=False)
    ad = t[t["law"] == "adaptive"]
    assert ad["diverged"].all() and (ad["status"] == "diverged").all(), ad[["status", "error"]]
    assert (ad["diverged_at_s"] > 0).all() and (ad["diverged_at_s"] < 20.0).all()
    assert not ad["contained"].any()


def test_distributed_mode_runs_on_a_worker(tmp_path: Path, client) -> None:
    """study.mode = "distributed": a Dask task launches the run's Zenoh node processes on loopback."""
    p = write_study(tmp_path, """mode = "distributed"
[overrides]
"run.t_end" = 0.2
"network.group_size" = 4
""", base="paper_observer.toml")
    t = run_study(p, tmp_path / "d", client=client, progress=False)
    assert len(t) == 1 and t["status"].iloc[0] == "ok", t["error"].iloc[0]
    local = run_study(_inprocess_twin(p), tmp_path / "i", client=client,
                      progress=False)
    assert t["xi_final"].iloc[0] == pytest.approx(local["xi_final"].iloc[0], rel=1e-12)


def _inprocess_twin(p: Path) -> Path:
    q = p.with_name("inprocess.toml")
    q.write_text(p.read_text().replace('mode = "distributed"', 'mode = "inprocess"'))
    return q


def test_progress_lines_without_a_terminal(tmp_path: Path) -> None:
    import io

    from cosim.study.runner import Progress

    buf = io.StringIO()
    bar = Progress(40, "study x", None, stream=buf)
    for _ in range(40):
        bar.update()
    bar.close()
    lines = buf.getvalue().splitlines()
    assert len(lines) == 20 and lines[-1] == "study x: 40/40 runs (100 %)" and "\r" not in buf.getvalue()


def test_local_cluster_listens_on_loopback_only(client) -> None:
    """Scheduler, nannies (this process) and workers (their own processes) listen on 127.0.0.1 only."""
    import os

    import psutil

    pids = set(client.run(os.getpid).values())
    assert len(pids) == 2 and os.getpid() not in pids
    info = client.scheduler_info()
    assert info["address"].startswith("tcp://127.0.0.1:")
    assert all(w.startswith("tcp://127.0.0.1:") for w in info["workers"])
    for pid in [*pids, os.getpid()]:
        listening = [c.laddr for c in psutil.Process(pid).net_connections(kind="inet") if c.status == psutil.CONN_LISTEN]
        assert listening and all(a.ip == "127.0.0.1" for a in listening), (pid, listening)
