"""How fast a dead or stopped node is named, and ``cosim run`` has exited (docs/PROTOCOL.md, section 6).

Each trial starts ``cosim run examples/paper_observer.toml --t-end 50`` (17 processes), waits until
stepping has begun, sends SIGKILL (or SIGSTOP) to controller 3 and measures, from the signal, the time
to the ``cosim: error:`` line and to the command's exit. Two conditions: as the machine is ("quiet"),
and beside 4 CPU hogs and 2 other runs of the example that are restarted as they end ("busy"). Every
error must name controller 3 with the right cause (``died`` / ``stopped``) and every run beside must
exit 0: the last line counts the live processes that were called dead or failed (must be 0).

    python bench/bench_failures.py [--trials 10] [--stop-trials 3] [--conditions quiet,busy]
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "examples" / "paper_observer.toml"
TRIAL_TIMEOUT_S = 600.0  # hang guard of one trial


def _children(pid: int) -> list[int]:
    out = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat") as f:
                    if int(f.read().rsplit(")", 1)[1].split()[1]) == pid:
                        out.append(int(d))
            except (OSError, ValueError, IndexError):
                pass
    return out


def _cmdline(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            return f.read().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


def _find_node(run_pid: int, words: str, timeout_s: float = 60.0) -> int | None:
    """The pid of the node whose command line has ``words``: a child of ``cosim run`` or of its fork server."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        level = _children(run_pid)
        for pid in level + [c for p in level for c in _children(p)]:
            if words in _cmdline(pid):
                return pid
        time.sleep(0.05)
    return None


def _run(out: Path, t_end: str = "50") -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.Popen([sys.executable, "-m", "cosim", "run", str(SCENARIO), "--t-end", t_end, "--out", str(out)],
                            cwd=out.parent, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def trial(tmp: Path, sig: signal.Signals, n: int) -> dict:
    """One run, one signal to controller 3: seconds from the signal to the error line and to the exit."""
    p = _run(tmp / f"t{n}.mcap")
    lines: list[tuple[float, str]] = []
    started = threading.Event()

    def read() -> None:
        for line in p.stderr:
            lines.append((time.monotonic(), line.rstrip()))
            if line.startswith("cosim: stepping:"):
                started.set()
        started.set()

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    res: dict = {"ok": False, "load": os.getloadavg()[0]}
    try:
        if not started.wait(TRIAL_TIMEOUT_S) or p.poll() is not None:
            res["error"] = "never stepped: " + " | ".join(t for _, t in lines[-3:])
            return res
        pid = _find_node(p.pid, "node controller --agent 3 ")
        time.sleep(1.0)  # stepping has begun
        if pid is None or p.poll() is not None:
            res["error"] = "controller 3 not found or the run ended first"
            return res
        t_sig = time.monotonic()
        os.kill(pid, sig)
        p.wait(TRIAL_TIMEOUT_S)
        t_exit = time.monotonic()
        reader.join(30)
        err = [(t, text) for t, text in lines if text.startswith("cosim: error:")]
        res.update(exit_s=t_exit - t_sig, error_s=(err[0][0] - t_sig) if err else float("nan"),
                   message=err[0][1][:300] if err else "(no error line)")
        word = "died" if sig == signal.SIGKILL else "stopped"
        res["ok"] = bool(err) and "controller 3" in err[0][1] and word in err[0][1] and p.returncode != 0
        return res
    finally:
        if p.poll() is None:
            p.kill()
            p.wait(60)
        with contextlib.suppress(ProcessLookupError, UnboundLocalError, TypeError):
            os.kill(pid, signal.SIGKILL)  # a stopped controller whose run did not end it


@contextlib.contextmanager
def busy(tmp: Path):
    """4 CPU hogs and 2 runs of the example (restarted as they end); yields the list of failed side runs."""
    hogs = [subprocess.Popen([sys.executable, "-c", "while 1: pass"]) for _ in range(4)]
    failed: list[str] = []
    stop = threading.Event()

    def side(i: int) -> None:
        k = 0
        while not stop.is_set():
            p = _run(tmp / f"side{i}-{k}.mcap", t_end="10")
            while p.poll() is None and not stop.is_set():
                time.sleep(0.2)
            if stop.is_set() and p.poll() is None:
                p.terminate()
                p.wait(60)
                break
            if p.returncode != 0:
                failed.append(f"side run {i}.{k}: exit {p.returncode}: {p.stderr.read()[-300:]}")
            p.stderr.close()
            k += 1

    threads = [threading.Thread(target=side, args=(i,), daemon=True) for i in range(2)]
    for t in threads:
        t.start()
    try:
        time.sleep(5.0)  # the side runs start up
        yield failed
    finally:
        stop.set()
        for t in threads:
            t.join(120)
        for h in hogs:
            h.kill()
            h.wait(10)


def _report(name: str, rows: list[dict]) -> None:
    good = [r for r in rows if r["ok"]]
    loads = [r["load"] for r in rows]
    if not good:
        print(f"{name}: no good trial of {len(rows)}")
        return
    err = [r["error_s"] for r in good]
    ext = [r["exit_s"] for r in good]
    print(f"{name}: {len(good)}/{len(rows)} named right; to the error median {statistics.median(err):.2f} s, "
          f"max {max(err):.2f} s; to the exit median {statistics.median(ext):.2f} s, max {max(ext):.2f} s; "
          f"load {min(loads):.1f}-{max(loads):.1f}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--trials", type=int, default=10, help="SIGKILL trials per condition")
    ap.add_argument("--stop-trials", type=int, default=3, help="SIGSTOP trials per condition")
    ap.add_argument("--conditions", default="quiet,busy")
    a = ap.parse_args()
    wrong: list[str] = []
    with tempfile.TemporaryDirectory(prefix="bench-failures-") as d:
        tmp = Path(d)
        for cond in a.conditions.split(","):
            ctx = busy(tmp) if cond == "busy" else contextlib.nullcontext([])
            with ctx as side_failed:
                for sig, count in ((signal.SIGKILL, a.trials), (signal.SIGSTOP, a.stop_trials)):
                    rows = []
                    for n in range(count):
                        r = trial(tmp, sig, len(rows) + 1000 * (sig == signal.SIGSTOP))
                        rows.append(r)
                        print(f"  {cond} {sig.name} {n + 1}: " + (
                            f"error {r['error_s']:.2f} s, exit {r['exit_s']:.2f} s, load {r['load']:.1f}: "
                            f"{r['message'][:160]}" if "exit_s" in r else r.get("error", "?")), flush=True)
                        if not r["ok"]:
                            wrong.append(f"{cond} {sig.name}: {r.get('message', r.get('error'))}")
                    _report(f"{cond} {sig.name}", rows)
                wrong += side_failed
    print(f"live processes called dead or runs failed: {len(wrong)}")
    for w in wrong:
        print(f"  {w}")
    return 1 if wrong else 0


if __name__ == "__main__":
    sys.exit(main())
