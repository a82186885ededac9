"""Issue 24's manipulator frictions: an injected ``raise`` fault in process ends ``cosim run`` with one line,
and a manipulator that cannot act before t_end is warned about instead of silently doing nothing."""

from __future__ import annotations

from pathlib import Path

from typer.testing import CliRunner

from cosim.cli import app
from cosim.errors import CosimError
from cosim.manipulators import InjectedFault, horizon_warnings
from cosim.scenario import load_scenario, parse_scenario

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "paper_observer.toml"


def _with(tables: str, tmp_path: Path) -> Path:
    p = tmp_path / "m.toml"
    p.write_text(EXAMPLE.read_text().rstrip() + "\n\n" + tables.strip() + "\n")
    return p


def test_fault_raise_in_process_is_one_line(tmp_path):
    scen = _with('[[manipulators]]\nkind = "fault"\naction = "raise"\nrole = "controller"\nagents = ["4"]\n'
                 'step = 120', tmp_path)
    out = tmp_path / "f.mcap"
    r = CliRunner().invoke(app, ["run", str(scen), "--mode", "inprocess", "--t-end", "0.5", "--out", str(out),
                                 "--no-progress"])
    assert r.exit_code == 1 and isinstance(r.exception, SystemExit), r.output
    errors = [line for line in r.output.splitlines() if line.startswith("cosim: error:")]
    assert errors == [f"cosim: error: injected fault (manipulators[0]) in controller 4 at step 120 (the log "
                      f"written so far is in {out})"], r.output
    assert "Traceback" not in r.output
    assert issubclass(InjectedFault, CosimError) and issubclass(InjectedFault, RuntimeError)


def test_a_window_beyond_t_end_is_warned_about(tmp_path):
    scen = _with('[[manipulators]]\nkind = "delay"\nsignal = "v"\nn = 3\nwindow = [30.0, 40.0]\n\n'
                 '[[manipulators]]\nkind = "delay"\nsignal = "v"\nn = 3\nwindow = [0.2, 0.4]\n\n'
                 '[[manipulators]]\nkind = "fault"\naction = "raise"\nrole = "plant"\nagents = ["2"]\nstep = 5000',
                 tmp_path)
    s = load_scenario(scen)
    assert horizon_warnings(s) == []  # t_end = 50 s: every one acts
    short = s.with_overrides(t_end=1.0)
    w = horizon_warnings(short)
    assert len(w) == 2
    assert w[0].startswith("manipulators[0] (delay): its window [30, 40] s starts at or after the run's t_end = 1 s")
    assert w[1].startswith("manipulators[2] (fault on plant 2 (action = raise, step = 5000)): step 5000 is at or "
                           "after the run's last step (999")
    r = CliRunner().invoke(app, ["run", str(scen), "--mode", "inprocess", "--t-end", "1", "--no-progress",
                                 "--out", str(tmp_path / "w.mcap")])
    assert r.exit_code == 0, r.output
    assert f"cosim: warning: {w[0]}" in r.output and f"cosim: warning: {w[1]}" in r.output


def test_no_warning_without_manipulators():
    assert horizon_warnings(parse_scenario(EXAMPLE.read_text(), EXAMPLE)) == []
