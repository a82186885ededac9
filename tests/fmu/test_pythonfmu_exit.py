"""A process that hosted a pythonfmu FMU exits cleanly (issue 8: the interpreter-exit heap corruption).

pythonfmu's export library releases its global ``shared_ptr<PyState>`` twice at process exit (C++ static
destructor, then its ``__attribute__((destructor))``), writing into the freed control block; with a
Zenoh session in the same process the next exit-time allocation aborted ("corrupted double-linked list")
in a quarter to a half of the runs. ``cosim.fmu.instance`` releases that state while the process lives.
Two checks, each in fresh interpreters, each with nothing after the script but the ordinary exit:
- under valgrind (when installed) the use-after-free is seen deterministically, so its absence is too;
- without valgrind, repeated runs with a Zenoh session, the combination that aborted.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from cosim.fmu.build import build_vendor_fmu

ROOT = Path(__file__).resolve().parents[2]

SCRIPT = textwrap.dedent("""
    import sys
    from cosim.fmu.instance import FMUInstance
    fmu, mode = sys.argv[1], sys.argv[2]
    x = FMUInstance(fmu, "v1")
    x.initialize()
    if mode != "live":  # "live": left to interpreter exit, released by the atexit hook
        x.free()
    if mode == "zenoh":
        from cosim.runtime.transport import NetworkOptions, Transport, free_tcp_port
        t = Transport("exit-test", NetworkOptions(mode="peer", listen=(f"tcp/127.0.0.1:{free_tcp_port()}",)))
        t.close()
    print("script done", flush=True)
""")


@pytest.fixture(scope="module")
def vendor_fmu() -> Path:
    return build_vendor_fmu(ROOT / "fmus" / "vendor" / "vendor_plant.py")


def _run(args: list[str], fmu: Path, mode: str, tmp_path: Path, timeout: float) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONFAULTHANDLER="1")
    return subprocess.run([*args, sys.executable, str(_script(tmp_path)), str(fmu), mode], capture_output=True, text=True,
                          timeout=timeout, env=env, cwd=ROOT, stdin=subprocess.DEVNULL)


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("valgrind") is None, reason="valgrind is not installed")
@pytest.mark.parametrize("mode", ["free", "live"])
def test_no_use_after_free_at_exit_under_valgrind(vendor_fmu: Path, tmp_path: Path, mode: str) -> None:
    # PYTHONMALLOC=malloc: valgrind sees every allocation; the hang guard is far beyond a slow valgrind run
    r = subprocess.run(["valgrind", "--error-limit=no", "--num-callers=8", sys.executable,
                        str(_script(tmp_path)), str(vendor_fmu), mode], capture_output=True, text=True, timeout=1200,
                       env=dict(os.environ, PYTHONMALLOC="malloc"), cwd=ROOT, stdin=subprocess.DEVNULL)
    assert "script done" in r.stdout, r.stderr[-3000:]
    assert r.returncode == 0, r.stderr[-3000:]
    # valgrind's reports are blocks separated by an empty "==PID== " line
    blocks = re.split(r"\n==\d+== \n", r.stderr)
    bad = [b for b in blocks if re.search(r"Invalid (read|write|free)", b) and "_dl_fini" in b]
    assert not bad, "exit-time access to freed memory:\n" + "\n\n".join(bad)[:4000]


@pytest.mark.slow
def test_fmu_and_zenoh_process_exits_zero_every_time(vendor_fmu: Path, tmp_path: Path) -> None:
    for run in range(1, 17):  # the unfixed library aborted in 15-50 % of such runs (0.85**16 = 7 %)
        r = _run([], vendor_fmu, "zenoh", tmp_path, timeout=300)
        assert "script done" in r.stdout, r.stderr[-2000:]
        assert r.returncode == 0, f"exit status {r.returncode} in run {run}:\n{r.stderr[-2000:]}"


def _script(tmp_path: Path) -> Path:
    script = tmp_path / "exit_script.py"
    script.write_text(SCRIPT)
    return script
