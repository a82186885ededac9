"""Studies against a separately started Dask cluster, and a study driver killed mid-way and restarted.

Every process here is started by the test, on 127.0.0.1, in its own process group, and that group is
ended at the end of the test whatever happened.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from cosim.study import read_table, run_study

from .conftest import STUDIES

DASK = str(Path(sys.executable).with_name("dask"))
# what may differ between two executions of the same run: where and when it ran
WHERE_WHEN = ["wall_s", "cpu_s", "started_utc", "finished_utc", "host", "pid", "worker", "log_path"]


def _start(cmd: list[str], log: Path) -> subprocess.Popen:
    return subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=log.open("wb"), stderr=subprocess.STDOUT,
                            start_new_session=True)


def _end(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        for sig in (signal.SIGTERM, signal.SIGKILL):
            try:
                os.killpg(p.pid, sig)
            except ProcessLookupError:
                break
            try:
                p.wait(timeout=20)
                break
            except subprocess.TimeoutExpired:
                continue


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
        return True
    except ProcessLookupError:
        return False


def _wait_for(cond, what: str, timeout: float = 300.0) -> None:
    """Hang guard only: a busy machine is slow, a hang is a failure."""
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)


@pytest.mark.slow
def test_external_scheduler_gives_the_same_table(tmp_path: Path, client) -> None:
    kw = dict(limit=3, overrides={"run.t_end": 0.5}, progress=False)
    local = run_study(STUDIES / "monte_carlo.toml", tmp_path / "local", client=client, **kw)
    sched_file = tmp_path / "scheduler.json"
    procs = [_start([DASK, "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                     "--scheduler-file", str(sched_file)], tmp_path / "scheduler.log")]
    try:
        _wait_for(sched_file.is_file, "the dask scheduler's address file")
        import json

        address = json.loads(sched_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        procs.append(_start([DASK, "worker", address, "--host", "127.0.0.1", "--nworkers", "1", "--nthreads", "1",
                             "--no-dashboard"], tmp_path / "worker.log"))
        remote = run_study(STUDIES / "monte_carlo.toml", tmp_path / "remote", scheduler=address, **kw)
    finally:
        _end(procs)
    assert remote["worker"].str.startswith("tcp://127.0.0.1:").all()
    assert set(remote["worker"]).isdisjoint(set(local["worker"]))
    pd.testing.assert_frame_equal(remote.drop(columns=WHERE_WHEN), local.drop(columns=WHERE_WHEN),
                                  check_exact=False, rtol=1e-9)


@pytest.mark.slow
def test_killed_driver_resumes_without_rerunning(tmp_path: Path) -> None:
    out = tmp_path / "mc"
    cmd = [sys.executable, "-m", "cosim", "study", "run", str(STUDIES / "monte_carlo.toml"), "--out", str(out),
           "--workers", "2", "--limit", "10", "--set", "run.t_end=3.0", "--no-progress"]
    first = _start(cmd, tmp_path / "first.log")
    try:
        parts = out / "parts"
        _wait_for(lambda: parts.is_dir() and len(list(parts.glob("*.parquet"))) >= 2 or first.poll() is not None,
                  "the first finished runs")
        assert first.poll() is None, (tmp_path / "first.log").read_text()
        first.send_signal(signal.SIGKILL)  # the driver only: its LocalCluster workers notice and exit
        first.wait(timeout=60)
        killed_at = time.time()
        _wait_for(lambda: not _group_alive(first.pid), "the killed driver's workers to exit", timeout=120)
    finally:
        _end([first])
    before = read_table(out)
    assert 2 <= len(before) < 10
    second = subprocess.run(cmd, stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=900,
                            start_new_session=True)
    assert second.returncode == 0, second.stderr
    after = read_table(out)
    assert len(after) == 10 and after["run_id"].is_unique and (after["status"] == "ok").all()
    # the runs finished before the kill kept their rows (same start, same process); only the others ran again
    kept = after.set_index("run_id").loc[before["run_id"]]
    assert list(kept["started_utc"]) == list(before["started_utc"]) and list(kept["pid"]) == list(before["pid"])
    rerun = after[~after["run_id"].isin(before["run_id"])]
    assert len(rerun) == 10 - len(before) and (rerun["started_utc"] > killed_at).all()
    assert (out / "results.parquet").is_file() and not list((out / "parts").glob("*.parquet"))
