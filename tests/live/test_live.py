"""``cosim run --live``: a real Foxglove WebSocket client subscribes to a running ``cosim run``
process, decodes what it receives with the advertised schemas, and disconnects mid-run; the run ends
normally and its log equals the log of the same run without ``--live``."""

from __future__ import annotations

import math
import queue
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = ROOT / "examples"
HANG_GUARD_S = 600  # only a real hang reaches this

pytest.importorskip("websockets")


def cosim(*args: str, timeout: float = HANG_GUARD_S) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cosim", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT, stdin=subprocess.DEVNULL)


def start_live_run(*args: str) -> tuple[subprocess.Popen, str, queue.Queue]:
    """Start ``cosim run ... --live 127.0.0.1:0``; returns the process, the ws URL and its stderr lines."""
    proc = subprocess.Popen([sys.executable, "-m", "cosim", "run", *args, "--live", "127.0.0.1:0"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT,
                            stdin=subprocess.DEVNULL)
    lines: queue.Queue = queue.Queue()
    threading.Thread(target=lambda: [lines.put(l) for l in proc.stderr], daemon=True).start()
    deadline = time.monotonic() + HANG_GUARD_S
    seen = []
    while time.monotonic() < deadline:
        try:
            line = lines.get(timeout=1.0)
        except queue.Empty:
            if proc.poll() is not None:
                break
            continue
        seen.append(line)
        m = re.search(r"live view on (ws://[\d.]+:\d+)", line)
        if m:
            return proc, m.group(1), lines
    proc.kill()
    raise AssertionError(f"no live view address printed; stderr: {''.join(seen)}")


def messages(path: Path) -> dict[str, list[tuple[int, bytes]]]:
    """Every message of a log by topic, except /run/timing (its wall-clock times differ per run)."""
    out: dict[str, list[tuple[int, bytes]]] = {}
    with open(path, "rb") as f:
        for _s, ch, m in make_reader(f).iter_messages(log_time_order=False):
            if ch.topic != "/run/timing":
                out.setdefault(ch.topic, []).append((m.log_time, bytes(m.data)))
    return out


def watch_and_disconnect(url: str, proc: subprocess.Popen, t_end: float, followers: set[str]) -> dict:
    """Subscribe, decode until the states and metrics of a follower have arrived, then disconnect."""
    from cosim.live.client import FoxgloveClient

    got: dict[str, list] = {}
    with FoxgloveClient(url) as client:
        deadline = time.monotonic() + HANG_GUARD_S
        need = {"/agent/1/x", "/agent/7/x", "/metrics/1/hull_distance", "/metrics/1/xi_norm", "/run/timing"}
        while time.monotonic() < deadline and not need <= set(got):
            r = client.receive(timeout=1.0)
            if r is None:
                assert proc.poll() is None, "the run ended before the viewer received the states and metrics"
                continue
            got.setdefault(r.topic, []).append(r)
        topics = {ch["topic"] for ch in client.channels.values()}
        schemas = {ch["topic"]: ch["schemaName"] for ch in client.channels.values()}
        still_running = proc.poll() is None
    assert need <= set(got), f"received {sorted(got)}"
    # decoded with the advertised schema (protobuf runtime), values as the log writes them
    x = got["/agent/1/x"][-1]
    assert schemas["/agent/1/x"] == "cosim.Sample" and schemas["/run/log"] == "foxglove.Log"
    assert len(x.message.value) == 2 and all(math.isfinite(v) for v in x.message.value)
    assert 0.0 <= x.message.t <= t_end and x.log_time == round(x.message.t * 1e9)
    hd = got["/metrics/1/hull_distance"][-1].message.value
    assert len(hd) == 1 and hd[0] >= 0.0
    assert got["/run/timing"][-1].message.step >= 0
    # same topics as the log, plus the metrics
    assert {f"/agent/{a}/{s}" for a in followers for s in ("y", "u", "v", "x")} <= topics
    return {"topics": topics, "still_running": still_running, "count": sum(len(v) for v in got.values())}


def run_and_compare(tmp_path: Path, mode: str, t_end: float) -> None:
    scen = str(EXAMPLES / "paper_observer.toml")
    live_log, ref_log = tmp_path / "live.mcap", tmp_path / "ref.mcap"
    proc, url, _lines = start_live_run(scen, "--mode", mode, "--t-end", str(t_end), "--out", str(live_log))
    try:
        seen = watch_and_disconnect(url, proc, t_end, {str(i) for i in range(1, 7)})
        rc = proc.wait(timeout=HANG_GUARD_S)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert rc == 0, proc.stderr.read() if proc.stderr else ""
    assert seen["still_running"], "the viewer was meant to disconnect mid-run (the run finished first)"
    ref = cosim("run", scen, "--mode", mode, "--t-end", str(t_end), "--out", str(ref_log))
    assert ref.returncode == 0, ref.stderr
    a, b = messages(live_log), messages(ref_log)
    assert sorted(a) == sorted(b)
    for topic in a:
        assert a[topic] == b[topic], f"{topic} differs between the run with --live and without"
    assert "/metrics/1/hull_distance" in a
    # the viewer was offered the log's own channels (metrics included), nothing else
    from cosim.log import read_log

    assert seen["topics"] <= set(read_log(live_log).topics)


def test_live_view_inprocess(tmp_path: Path) -> None:
    run_and_compare(tmp_path, "inprocess", t_end=10.0)


@pytest.mark.slow
@pytest.mark.distributed
def test_live_view_distributed(tmp_path: Path) -> None:
    run_and_compare(tmp_path, "distributed", t_end=8.0)


def test_live_address_in_use_is_a_clear_error(tmp_path: Path) -> None:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        r = cosim("run", str(EXAMPLES / "paper_observer.toml"), "--mode", "inprocess", "--t-end", "0.1",
                  "--out", str(tmp_path / "x.mcap"), "--live", f"127.0.0.1:{port}")
    assert r.returncode == 2
    assert r.stderr.startswith(f"cosim: error: cannot serve the live view on 127.0.0.1:{port}")
    assert "Traceback" not in r.stderr
    assert not (tmp_path / "x.mcap").exists()
