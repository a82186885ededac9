"""Item 3 of issue 15: every output path is checked before any work starts. A read-only directory,
a file in the way or a directory where a file goes ends the command with one line,
``cosim: error: cannot write WHAT: reason``, and exit status 2 -- no traceback, nothing written."""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from live_helpers import cli

from cosim.paths import OutputPathError, check_output_dir, check_output_file

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = str(ROOT / "examples" / "paper_observer.toml")


def cosim_process(*args: str) -> subprocess.CompletedProcess:
    """The command as a user runs it: a real process."""
    return subprocess.run([sys.executable, "-m", "cosim", *args], capture_output=True, text=True, timeout=600,
                          cwd=ROOT, stdin=subprocess.DEVNULL)


cosim = cli  # the same command line in this process (saves a Python start-up per case)


def writable(d: Path) -> bool:
    try:
        with tempfile.NamedTemporaryFile(dir=d):
            return True
    except OSError:
        return False


@pytest.fixture
def read_only_dir(tmp_path: Path):
    """A directory this process cannot write into: chmod 555, or for root (whom permission bits do
    not stop) the kernel's /sys, which refuses new files to everyone."""
    d = tmp_path / "ro"
    d.mkdir()
    d.chmod(0o555)
    try:
        if not writable(d):
            yield d
        elif Path("/sys").is_dir() and not writable(Path("/sys")):
            yield Path("/sys")
        else:
            pytest.skip("no read-only directory available to this user")
    finally:
        d.chmod(0o755)


@pytest.fixture
def a_file(tmp_path: Path) -> Path:
    f = tmp_path / "plain.txt"
    f.write_text("not a directory\n")
    return f


@pytest.fixture
def small_log(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("log") / "run.mcap"
    r = cosim("run", SCENARIO, "--mode", "inprocess", "--t-end", "0.2", "--out", str(out))
    assert r.returncode == 0, r.stderr
    return out


def assert_path_error(r: subprocess.CompletedProcess, what: str) -> None:
    assert r.returncode == 2, (r.returncode, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith(f"cosim: error: cannot write {what}: "), lines[0]
    assert "Traceback" not in r.stderr


@pytest.mark.parametrize("mode", ["distributed", "inprocess"])
@pytest.mark.parametrize("case", ["parent is a file", "read-only directory", "a directory in the way"])
def test_run_out(case: str, mode: str, a_file: Path, read_only_dir: Path, tmp_path: Path) -> None:
    out = {"parent is a file": a_file / "run.mcap", "read-only directory": read_only_dir / "run.mcap",
           "a directory in the way": tmp_path}[case]
    # --step 0.5 would be refused by the step check after the design: the path error comes first,
    # so the check precedes the design, the FMU builds and every node process
    run = cosim_process if (mode, case) == ("distributed", "parent is a file") else cosim
    r = run("run", SCENARIO, "--mode", mode, "--out", str(out), "--step", "0.5")
    assert_path_error(r, "LOG")
    assert str(out) in r.stderr or str(out.parent) in r.stderr or str(a_file) in r.stderr


@pytest.mark.parametrize("option,what", [("--plots", "PLOTS"), ("--html", "HTML")])
@pytest.mark.parametrize("case", ["parent is a file", "read-only directory"])
def test_analyze_outputs(option: str, what: str, case: str, small_log: Path, a_file: Path,
                         read_only_dir: Path) -> None:
    base = a_file if case == "parent is a file" else read_only_dir
    target = base / ("figs" if option == "--plots" else "report.html")
    assert_path_error(cosim("analyze", str(small_log), option, str(target)), what)


def test_plots_on_a_file(small_log: Path, a_file: Path) -> None:
    assert_path_error(cosim("analyze", str(small_log), "--plots", str(a_file)), "PLOTS")


@pytest.mark.parametrize("option,what", [("--csv", "CSV"), ("--parquet", "PARQUET")])
@pytest.mark.parametrize("case", ["a file in the way", "parent is a file", "read-only directory"])
def test_export_folders(option: str, what: str, case: str, small_log: Path, a_file: Path,
                        read_only_dir: Path) -> None:
    target = {"a file in the way": a_file, "parent is a file": a_file / "out",
              "read-only directory": read_only_dir / "out"}[case]
    assert_path_error(cosim("export", str(small_log), option, str(target)), what)


@pytest.mark.parametrize("case", ["parent is a file", "read-only directory"])
def test_layout_out(case: str, small_log: Path, a_file: Path, read_only_dir: Path) -> None:
    base = a_file if case == "parent is a file" else read_only_dir
    assert_path_error(cosim("layout", str(small_log), "-o", str(base / "layout.json")), "LAYOUT")


@pytest.mark.parametrize("case", ["parent is a file", "read-only directory"])
def test_node_scheduler_out_and_generated_scenario(case: str, a_file: Path, read_only_dir: Path) -> None:
    base = a_file if case == "parent is a file" else read_only_dir
    assert_path_error(cosim("node", "scheduler", SCENARIO, "--out", str(base / "run.mcap")), "LOG")
    assert_path_error(cosim("scenario", "generate", "--followers", "3", "--leaders", "2",
                            "-o", str(base / "gen.toml")), "SCENARIO")


def test_missing_parents_are_created_for_the_log(tmp_path: Path) -> None:
    out = tmp_path / "a" / "b" / "run.mcap"
    assert check_output_file(out, "LOG") == out
    assert out.parent.is_dir() and not out.exists()


def test_check_functions(tmp_path: Path, a_file: Path, read_only_dir: Path) -> None:
    """The library functions other commands (a study folder) call: messages name the cause."""
    with pytest.raises(OutputPathError, match=r"^cannot write STUDY: .*plain.txt is a file, not a directory"):
        check_output_dir(a_file / "study", "STUDY")
    with pytest.raises(OutputPathError, match=r"^cannot write STUDY: .*(not writable|read-only)"):
        check_output_dir(read_only_dir / "study", "STUDY")
    with pytest.raises(OutputPathError, match=r"does not exist"):
        check_output_dir(tmp_path / "nope", "STUDY", create=False)
    with pytest.raises(OutputPathError, match=r"is a directory"):
        check_output_file(tmp_path, "LOG")
    assert check_output_dir(tmp_path / "new" / "study", "STUDY").is_dir()
    assert os.listdir(tmp_path / "new" / "study") == []  # the probe leaves nothing behind
