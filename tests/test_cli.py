"""The command line as a user runs it: a real subprocess, real files."""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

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
def test_no_terminal_progress_lines_inprocess(tmp_path: Path) -> None:
    """Without a terminal: one line when stepping starts and one at the end (stderr; stdout stays clean)."""
    r = cosim("run", str(EXAMPLES / "paper_observer.toml"), "--mode", "inprocess", "--t-end", "0.5",
              "--out", str(tmp_path / "p.mcap"), "--json")
    assert r.returncode == 0, r.stderr
    lines = [l for l in r.stderr.splitlines() if l.startswith("cosim: stepping")]
    assert lines[0] == "cosim: stepping: 500 steps of 0.001 s (t_end = 0.5 s)"
    assert lines[-1].startswith("cosim: stepping: done, 500 steps in ")
    json.loads(r.stdout)
    r = cosim("run", str(EXAMPLES / "paper_observer.toml"), "--mode", "inprocess", "--t-end", "0.5",
              "--out", str(tmp_path / "q.mcap"), "--no-progress")
    assert r.returncode == 0 and "stepping" not in r.stderr


def _interrupted_summary_and_events(path: Path):
    log = read_log(path)
    assert log.complete
    kinds = [e["kind"] for e in log.events]
    assert "fault" not in kinds, log.events
    stops = [e for e in log.events if e["kind"] == "stop"]
    assert stops and stops[-1]["reason"] == "interrupted" and "interrupted" in stops[-1]["message"]
    return log


def test_interrupt_in_process_library(tmp_path: Path) -> None:
    """KeyboardInterrupt inside the loop: summary status = interrupted, a stop event that says so."""
    from cosim.inprocess import run_inprocess
    from cosim.scenario import load_scenario

    def on_step(k):
        if k == 321:
            raise KeyboardInterrupt

    s = load_scenario(EXAMPLES / "paper_observer.toml").with_overrides(t_end=1.0)
    with pytest.raises(KeyboardInterrupt) as ei:
        run_inprocess(s, out=tmp_path / "i.mcap", progress=False, on_step=on_step)
    assert ei.value.step == 321  # the step the loop was in
    log = _interrupted_summary_and_events(tmp_path / "i.mcap")
    assert log.summary["status"] == "interrupted" and log.summary["failed_step"] == "321"
    assert log.summary["last_complete_step"] == "320"


def test_ctrl_c_in_process_stops_at_the_shown_step(tmp_path: Path) -> None:
    """SIGINT to `cosim run --mode inprocess`: exit 130, the step it names is the one the progress shows
    last, and the log says interrupted (not a fault)."""
    out = tmp_path / "int.mcap"
    p = subprocess.Popen([sys.executable, "-m", "cosim", "run", str(EXAMPLES / "paper_observer.toml"),
                          "--mode", "inprocess", "--out", str(out)], cwd=ROOT, stdin=subprocess.DEVNULL,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(iter(p.stderr.readline, "")), daemon=True)
    reader.start()
    deadline = time.monotonic() + 120  # hang guard only
    while time.monotonic() < deadline and not any("stepping: 50000 steps" in l for l in lines):
        time.sleep(0.05)
    assert any("stepping: 50000 steps" in l for l in lines), lines
    time.sleep(0.5)
    p.send_signal(signal.SIGINT)
    p.wait(timeout=60)
    reader.join(timeout=10)
    err = "".join(lines)
    assert p.returncode == 130, err[-2000:]
    named = re.search(r"interrupted at step (\d+)", err)
    shown = re.search(r"stepping: interrupted after step (\d+)/50000", err)
    assert named and shown, err[-2000:]
    assert named.group(1) == shown.group(1)
    k = int(named.group(1))
    assert 0 < k < 50000
    log = _interrupted_summary_and_events(out)
    assert log.summary["status"] == "interrupted" and int(log.summary["failed_step"]) == k
    t, _ = log.signals("1", "x")
    assert t[-1] <= k * 1_000_000  # nothing recorded beyond the step shown


# options whose values carry a unit: a time in seconds or milliseconds (by name, so options added later
# are held to it too)
_UNIT_RULES = [(re.compile(r"-ms$"), "[ms]"),
               (re.compile(r"(^--t-end|(^|-)step|-timeout|^--transient)$"), "[s]")]


def _commands(cmd, path=()):
    yield path, cmd
    if hasattr(cmd, "commands"):
        for name, sub in sorted(getattr(cmd, "commands", {}).items()):
            yield from _commands(sub, path + (name,))


def test_every_option_has_help_with_its_unit() -> None:
    """Walk every command (including `cosim node plant|controller|worker|scheduler`): each visible option
    and argument has help text, a time option names its unit, and the rendered help still shows it
    (no markup eats "[s]"); usage writes SCENARIO, flags show no value type."""
    import typer
    from typer.testing import CliRunner

    from cosim.cli import app

    root = typer.main.get_command(app)
    runner = CliRunner()
    seen_units = 0
    leaves = [(p, c) for p, c in _commands(root) if p and not hasattr(c, "commands")]
    assert {("node", r) for r in ("plant", "controller", "worker", "scheduler")} <= {p for p, _ in leaves}
    for path, cmd in leaves:
        r = runner.invoke(app, [*path, "--help"], env={"COLUMNS": "250"}, terminal_width=250)
        assert r.exit_code == 0, (path, r.output)
        out = r.output
        for param in cmd.params:
            if getattr(param, "hidden", False) or param.name == "help":
                continue
            name = max(param.opts, key=len)
            assert (param.help or "").strip(), f"cosim {' '.join(path)} {name}: no help text"
            for rule, unit in _UNIT_RULES:
                if param.param_type_name == "option" and rule.search(name):
                    assert unit in param.help, f"cosim {' '.join(path)} {name}: help lacks its unit {unit}"
                    line = next(l for l in out.splitlines() if l.strip().startswith(name) or f", {name}" in l)
                    assert unit in line, f"cosim {' '.join(path)} {name}: rendered help lost {unit}: {line!r}"
                    seen_units += 1
            if param.param_type_name == "option" and param.is_flag:
                line = next(l for l in out.splitlines() if name in l)
                assert "<bool>" not in line, line
        assert "{" not in out.splitlines()[0], out.splitlines()[0]  # usage: SCENARIO, not {scenario}
    assert seen_units >= 10  # run, node scheduler, fmu linearize, scenario generate, analyze ... have some
    run_usage = runner.invoke(app, ["run", "--help"]).output.splitlines()[0]
    assert run_usage.endswith("run [OPTIONS] SCENARIO"), run_usage


def test_horizon_between_two_steps_is_refused_before_running(tmp_path: Path) -> None:
    out = tmp_path / "never.mcap"
    r = cosim("run", str(EXAMPLES / "paper_observer.toml"), "--mode", "inprocess", "--t-end", "0.0015",
              "--out", str(out))
    assert r.returncode == 2
    assert re.search(r"paper_observer.toml: run.t_end: 0.0015 s is not a whole number of macro steps of 0.001 s",
                     r.stderr), r.stderr
    assert not out.exists()


@pytest.mark.parametrize("flag,value,message", [("--pacing", "bogus", "pacing 'bogus': use 'asap' or 'realtime'"),
                                                ("--step-timeout", "-1", "step_timeout: -1.0: must be a number of "
                                                                         "seconds > 0")])
def test_bad_run_option_is_a_named_error_not_a_traceback(tmp_path: Path, flag: str, value: str, message: str) -> None:
    """Bad options are CosimErrors (OptionsError), which the CLI reports in one line (exit 1)."""
    r = cosim("run", str(EXAMPLES / "paper_observer.toml"), "--t-end", "0.01", "--out", str(tmp_path / "x.mcap"),
              "--no-progress", flag, value)
    assert r.returncode == 1, r.stderr
    assert message in r.stderr and "Traceback" not in r.stderr


def test_a_stop_signal_waits_for_the_step_boundary():
    """runstop.StopBetweenSteps: Ctrl-C (and SIGTERM after handle_sigterm) only raise where the runner checks,
    between steps -- never inside a log write; a second signal raises at once; the handlers come back."""
    import os
    import signal as sg

    from cosim.runstop import StopBetweenSteps, Terminated, handle_sigterm

    before_int, before_term = sg.getsignal(sg.SIGINT), sg.getsignal(sg.SIGTERM)
    handle_sigterm()
    try:
        with StopBetweenSteps() as stop:
            os.kill(os.getpid(), sg.SIGINT)
            time.sleep(0.05)  # the handler has run: nothing raised yet
            assert stop.pending == sg.SIGINT
            with pytest.raises(KeyboardInterrupt):
                stop.check()
            with pytest.raises(KeyboardInterrupt):  # the second one does not wait
                os.kill(os.getpid(), sg.SIGINT)
                time.sleep(1.0)
        with StopBetweenSteps() as stop:
            os.kill(os.getpid(), sg.SIGTERM)
            time.sleep(0.05)
            with pytest.raises(Terminated):
                stop.check()
        assert sg.getsignal(sg.SIGINT) is sg.default_int_handler
    finally:
        sg.signal(sg.SIGINT, before_int)
        sg.signal(sg.SIGTERM, before_term)
