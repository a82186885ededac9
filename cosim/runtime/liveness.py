"""The failure detector's rules (``docs/PROTOCOL.md``, section Failure semantics), apart from the
scheduler that applies them.

A lockstep run is deterministic, so a slow machine must give the same log later, never a failure.
The rules therefore only call a node failed on evidence that does not depend on the machine's speed:

* **dead**: the operating system says the process ended (the launcher holds its children:
  ``waitpid``); a vanished liveliness token is only a hint to ask it at once;
* **stopped**: ``/proc/PID/stat`` state ``T``/``t`` (SIGSTOP, a debugger) for a process whose
  heartbeats stopped;
* **not responding**: no heartbeat for ``heartbeat_timeout`` *more than the other processes* (and
  more than the scheduler's own scheduling delay), with no progress meanwhile: if every process is
  late, the machine is busy and the scheduler waits;
* **hung**: a node computes one step for more than ``step_timeout`` while its process keeps sending
  heartbeats (so it gets the CPU, and the step still does not end);
* **stalled**: no node made progress for ``stall_timeout`` and none reports that it is computing.

A node that makes progress is never hung, and nothing here fires while every node is alive and
stepping, however slowly.
"""

from __future__ import annotations

import os
import signal
from dataclasses import dataclass

from cosim.errors import OptionsError

#: heartbeats of a local process missing this long: ask the OS whether it is stopped [s]
STOP_PROBE_S = 1.0
#: heartbeats that must arrive while a step runs past ``step_timeout`` before it is called hung
HUNG_HEARTBEATS = 3

DEFAULT_HEARTBEAT_TIMEOUT_S = 10.0
DEFAULT_LEASE_S = 10.0
DEFAULT_STALL_TIMEOUT_S = 30.0
DEFAULT_STEP_TIMEOUT_S = 2.0
#: start-up bound of a launched run: this much plus ``STARTUP_PER_PROCESS_S`` per process [s]
STARTUP_BASE_S = 120.0
STARTUP_PER_PROCESS_S = 2.0
#: start-up bound when the nodes are started by hand (``--external``) [s]
STARTUP_EXTERNAL_S = 600.0


@dataclass(frozen=True)
class Timeouts:
    """The detector's knobs (``[network]`` table, ``cosim run`` options); seconds."""

    heartbeat: float = DEFAULT_HEARTBEAT_TIMEOUT_S
    lease: float = DEFAULT_LEASE_S
    step: float = DEFAULT_STEP_TIMEOUT_S
    stall: float = DEFAULT_STALL_TIMEOUT_S
    startup: float = STARTUP_BASE_S

    def __post_init__(self) -> None:
        for name in ("heartbeat", "lease", "step", "stall", "startup"):
            val = getattr(self, name)
            if not (isinstance(val, (int, float)) and val > 0):
                raise OptionsError(f"{KNOBS[name][0]}: {val!r}: must be a number of seconds > 0")


#: knob -> (scenario key, command-line option), named in every error the knob governs
KNOBS = {
    "heartbeat": ("[network] heartbeat_timeout", "--heartbeat-timeout"),
    "lease": ("[network] lease", "--lease"),
    "step": ("[network] step_timeout", "--step-timeout"),
    "stall": ("[network] stall_timeout", "--stall-timeout"),
    "startup": ("[network] startup_timeout", "--startup-timeout"),
}


def knob_hint(name: str, value: float) -> str:
    """``"raise [network] heartbeat_timeout or --heartbeat-timeout (now 10 s) if ..."`` fragment."""
    key, opt = KNOBS[name]
    return f"{key} or {opt}, now {value:g} s"


@dataclass(frozen=True)
class ProcState:
    """What the operating system says about a local process."""

    kind: str  # "exited" | "stopped" | "running" | "unknown"
    detail: str = ""

    @property
    def final(self) -> bool:
        return self.kind in ("exited", "stopped")


UNKNOWN = ProcState("unknown")


def exit_detail(returncode: int) -> str:
    """``"exit status 1"`` or ``"killed by SIGKILL"``."""
    if returncode < 0:
        try:
            return f"killed by {signal.Signals(-returncode).name}"
        except ValueError:
            return f"killed by signal {-returncode}"
    return f"exit status {returncode}"


def proc_state(pid: int, returncode: int | None) -> ProcState:
    """The state of a child ``pid`` (``returncode``: its ``Popen.poll()``, i.e. ``waitpid``)."""
    if returncode is not None:
        return ProcState("exited", exit_detail(returncode))
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            stat = f.read().decode(errors="replace")
    except OSError:
        return ProcState("exited", "gone") if not _pid_exists(pid) else UNKNOWN
    # the command name (field 2) is in parentheses and may hold spaces: the state follows the last ')'
    state = stat.rsplit(")", 1)[-1].split()[0] if ")" in stat else "?"
    if state in ("T", "t"):
        return ProcState("stopped", f"process state {state}")
    if state in ("Z", "X"):
        return ProcState("exited", f"process state {state}")
    return ProcState("running", f"process state {state}")


@dataclass(frozen=True)
class Activity:
    """What ``/proc/PID/task/*/stat`` says about a live process's threads: its CPU time (utime +
    stime, clock ticks), how many threads are runnable (state ``R``) and every thread's state."""

    cpu_ticks: int
    runnable: int
    states: str  # one letter per thread, e.g. "SSRS"

    def describe(self, base: Activity | None = None) -> str:
        """``"threads SSRS, 1 runnable, CPU +0.42 s"`` (the CPU time since ``base``)."""
        text = f"threads {self.states or '?'}, {self.runnable} runnable"
        if base is not None:
            text += f", CPU +{(self.cpu_ticks - base.cpu_ticks) / _CLK_TCK:.2f} s"
        return text


_CLK_TCK = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


def task_activity(pid: int) -> Activity | None:
    """The threads of process ``pid`` as the OS sees them (``None``: it cannot be read, e.g. it is gone
    or on another host). A thread waiting for the GIL sleeps, but the thread holding it is runnable or
    gains CPU time: a process that is only slow always shows one of the two."""
    base = f"/proc/{pid}/task"
    try:
        tids = os.listdir(base)
    except OSError:
        return None
    cpu, runnable, states = 0, 0, []
    for tid in tids:
        try:
            with open(f"{base}/{tid}/stat", "rb") as f:
                fields = f.read().decode(errors="replace").rsplit(")", 1)[-1].split()
        except OSError:  # the thread ended meanwhile
            continue
        if len(fields) < 13:
            continue
        st = fields[0]
        states.append(st)
        runnable += st == "R"
        cpu += int(fields[11]) + int(fields[12])  # utime, stime (fields 14 and 15 of stat)
    return Activity(cpu, runnable, "".join(states))


def progressing(now: Activity | None, base: Activity | None) -> bool:
    """The OS shows the process making progress: a runnable thread now, or CPU time gained since ``base``."""
    if now is None:
        return False
    return now.runnable > 0 or (base is not None and now.cpu_ticks > base.cpu_ticks)


def is_run_process(pid: int, run_id: str) -> bool:
    """Process ``pid`` on this host is a node of run ``run_id`` (its command line names the run)."""
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            words = f.read().split(b"\0")
    except OSError:
        return False
    return run_id.encode() in words and b"node" in words


def local_processes(ready: dict, run_id: str) -> dict[str, int]:
    """The processes of hand-started nodes that run on this host: ``{process name: pid}`` from their
    READY messages (``pid``, ``process``), kept only where ``/proc`` shows that pid running a node of this
    run (a pid of another host names another program here, or none)."""
    out: dict[str, int] = {}
    for info in ready.values():
        pid, proc = info.get("pid"), info.get("process")
        if isinstance(pid, int) and isinstance(proc, str) and pid > 0 and is_run_process(pid, run_id):
            out[proc] = pid
    return out


def _pid_exists(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def median(values: list[float]) -> float:
    if not values:
        return 0.0
    v = sorted(values)
    n = len(v)
    return v[n // 2] if n % 2 else 0.5 * (v[n // 2 - 1] + v[n // 2])


def silence_excess(silence: float, others: list[float], own_delay: float) -> float:
    """How much longer a process has been silent than the rest of the run: its silence minus the
    other processes' median silence and minus the scheduler's own recent scheduling delay (a
    heartbeat the scheduler had no CPU to receive is not missing)."""
    return silence - max(median(others), own_delay, 0.0)


__all__ = [
    "Activity", "DEFAULT_HEARTBEAT_TIMEOUT_S", "DEFAULT_LEASE_S", "DEFAULT_STALL_TIMEOUT_S",
    "DEFAULT_STEP_TIMEOUT_S", "HUNG_HEARTBEATS", "KNOBS", "ProcState", "STARTUP_BASE_S", "STARTUP_EXTERNAL_S",
    "STARTUP_PER_PROCESS_S", "STOP_PROBE_S", "Timeouts", "UNKNOWN", "exit_detail", "is_run_process", "knob_hint",
    "local_processes", "median", "proc_state", "progressing", "silence_excess", "task_activity",
]
