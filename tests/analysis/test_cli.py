"""The analysis commands and their exit codes (0 ok/match, 1 differ, 2 error)."""

from __future__ import annotations

import json

import pytest
import typer
from typer.testing import CliRunner

from cosim.cli.analysis_cmd import register


@pytest.fixture(scope="module")
def app():
    a = typer.Typer()
    register(a)
    return a


def invoke(app, *args):
    return CliRunner().invoke(app, [str(x) for x in args])


def test_analyze_text_json_plots_html(app, syn, tmp_path):
    path, _ = syn
    r = invoke(app, "analyze", path)
    assert r.exit_code == 0, r.output
    assert "containment" in r.stdout and "theorem3_D2" in r.stdout
    r = invoke(app, "analyze", path, "--json", "--tol", "1e-4", "--transient", "1.5",
               "--plots", tmp_path / "plots", "--html", tmp_path / "r.html")
    assert r.exit_code == 0, r.output
    d = json.loads(r.stdout)
    assert d["run"]["tol"] == 1e-4 and d["run"]["transient_s"] == 1.5
    assert (tmp_path / "plots" / "states.png").stat().st_size > 1000
    assert (tmp_path / "r.html").read_text().count("data:image/png;base64,") == 5


def test_analyze_errors_and_truncation(app, syn, tmp_path):
    bad = tmp_path / "notes.txt"
    bad.write_text("not a log")
    r = invoke(app, "analyze", bad)
    assert r.exit_code == 2 and "notes.txt is not an MCAP file (bad magic)" in r.stderr
    r = invoke(app, "analyze", tmp_path / "missing.mcap")
    assert r.exit_code == 2 and "missing.mcap" in r.stderr
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(syn[0].read_bytes()[:100_000])
    r = invoke(app, "analyze", cut, "--json")
    assert r.exit_code == 0
    assert "truncated" in r.stderr
    assert json.loads(r.stdout)["run"]["complete"] is False


def test_compare_exit_codes(app, syn, syn_clean, tmp_path):
    a = syn[0]
    assert invoke(app, "compare", a, a).exit_code == 0
    r = invoke(app, "compare", a, syn_clean[0], "--json")
    assert r.exit_code == 1 and json.loads(r.stdout)["passed"] is False
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"\x00" * 100)
    r = invoke(app, "compare", a, bad)
    assert r.exit_code == 2 and "x.mcap is not an MCAP file" in r.stderr


def test_export(app, syn, tmp_path):
    r = invoke(app, "export", syn[0], "--csv", tmp_path / "csv")
    assert r.exit_code == 0 and (tmp_path / "csv" / "x.csv").exists()
    assert invoke(app, "export", syn[0]).exit_code == 2
    assert invoke(app, "export", syn[0], "--csv", tmp_path / "a", "--parquet", tmp_path / "b").exit_code == 2


def test_replay_cli_errors(app, syn):
    r = invoke(app, "replay", syn[0], "--agent", "42")
    assert r.exit_code == 2 and "42" in r.stderr
    r = invoke(app, "replay", syn[0], "--agent", "1", "--mode", "sideways")
    assert r.exit_code == 2


def test_analyze_a_log_cut_short_says_where_it_ends_and_reports_no_graph_problems(app, tmp_path):
    """A real in-process run's log cut inside its first data chunk (as a crash leaves it): no agent has a
    channel. analyze says the log holds no samples and does not check the scenario's graph against the
    (missing) agents; cut inside its second chunk, it names the step the log ends at."""
    from pathlib import Path

    from mcap.reader import make_reader

    from cosim.inprocess import run_inprocess
    from cosim.log import read_log
    from cosim.scenario import parse_scenario

    root = Path(__file__).resolve().parents[2]
    text = (root / "examples" / "paper_static.toml").read_text().replace("t_end = 50.0", "t_end = 1.0")
    full = tmp_path / "full.mcap"
    run_inprocess(parse_scenario(text, tmp_path / "s.toml"), out=full, progress=False)
    data = full.read_bytes()
    with open(full, "rb") as f:
        chunks = sorted(make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    assert len(chunks) >= 2
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:chunks[0].chunk_start_offset + chunks[0].chunk_length // 2])
    assert read_log(cut).agents == [] and not read_log(cut).complete
    r = invoke(app, "analyze", cut)
    assert r.exit_code == 0, r.output
    assert "the log holds no samples" in r.stdout
    assert "problem(s)" not in r.output and "unknown agent" not in r.output
    assert "the log holds no samples; agents ['1', '2', '3', '4', '5', '6', '7', '8'] have no samples" in r.stderr
    cut.write_bytes(data[:chunks[1].chunk_start_offset + chunks[1].chunk_length // 2])
    log = read_log(cut)
    k, t_end = int(log.timing["step"][-1]), int(log.timing["t_ns"][-1])
    assert 0 < k < 1000
    r = invoke(app, "analyze", cut, "--json")
    assert r.exit_code == 0, r.output
    d = json.loads(r.stdout)
    assert f"the log ends at step {k} (t = {t_end * 1e-9:.9g} s)" in d["run"]["banner"]
    assert d["run"]["t_last_s"] == pytest.approx(t_end * 1e-9)
