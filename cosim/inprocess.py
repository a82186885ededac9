"""The in-process runner: the reference semantics of a cosim run, in one process.

Fixed-step Jacobi lockstep (docs/ARCHITECTURE.md): at macro step k every agent reads the values of step k
(own measurement y_i(t_k), neighbours' exchanged values v_j(t_k)), computes u_i(t_k), and then all plants
and controller states advance to k + 1 with u held (zero-order hold). The steps are the lockstep's one
loop (:func:`cosim.lockstep.run_steps`) over the plant and controller participants (with the scenario's
manipulators); the distributed nodes and replay call the same participants and rules, so the logs agree.
"""

from __future__ import annotations

import math
import time
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

from controllers.laws import AgentLaw
from cosim import runstop
from cosim.build import build_design, build_graph, build_laws, build_plants, check_macro_step, zoh_maps
from cosim.lockstep import LoopState, lane, run_steps
from cosim.lockstep.participants import (
    ControllerParticipant,
    DivergenceError,
    check_finite,
    make_controllers,
    make_plant_participant,
)
from cosim.lockstep.rules import SIGNALS, logged_internals
from cosim.log.writer import LogTap, RunLogWriter
from cosim.plants.base import Plant, PlantTerminated
from cosim.plants.registry import backend_of
from cosim.progress import StepProgress
from cosim.result import RunResult, final_summary
from cosim.runinfo import redacted_source, run_meta  # noqa: F401 - also imported from here
from cosim.scenario import Scenario

__all__ = ["DivergenceError", "SignalRecorder", "redacted_source", "run_inprocess", "run_meta"]


class SignalRecorder:
    """Registers the per-agent channels and writes one recorded step (an observer: only watches).

    Channels per agent: :data:`~cosim.lockstep.rules.SIGNALS` (``x`` for a plant with states), then the
    law's logged internal states (:func:`~cosim.lockstep.rules.logged_internals`), one scalar each.
    Values may be tuples or arrays of floats; each channel has a precompiled writer
    (:meth:`RunLogWriter.sample_writer`).
    """

    def __init__(self, log: RunLogWriter, names: list[str], plants: dict[str, Plant], laws: dict[str, AgentLaw],
                 p: int | None = None, kind: str = "static") -> None:
        self.log = log
        self.ch: dict[str, dict[str, Any]] = {}
        self._w: dict[str, tuple[Any, ...]] = {}
        for name in names:
            plant, law = plants[name], laws[name]
            # u is the law's command (p values), also for an autonomous leader FMU that takes no input
            size = {"y": plant.n_outputs, "u": p if p is not None else plant.n_inputs, "v": law.exchange_dim,
                    "x": plant.n_states}
            dims = {sig: size[sig] for sig in SIGNALS if sig != "x" or plant.n_states}  # x: a plant with states
            for extra in logged_internals(kind, law.role):
                dims[extra] = 1
            chans = {sig: log.channel(name, sig) for sig in dims}
            self.ch[name] = chans
            w = {sig: log.sample_writer(chans[sig], dim) for sig, dim in dims.items()}
            internal = tuple(w[extra] for extra in logged_internals(kind, law.role))
            self._w[name] = (w["y"], w["u"], w["v"], w.get("x"), internal)

    def record(self, t_ns: int, name: str, y: Any, u: Any, v: Any, x: Any, internals: Sequence[Any] = ()) -> None:
        """Write agent ``name``'s signals of one recorded step (``internals``: the logged internal states'
        values, in :func:`~cosim.lockstep.rules.logged_internals` order)."""
        wy, wu, wv, wx, wi = self._w[name]
        wy(t_ns, y)
        wu(t_ns, u)
        wv(t_ns, v)
        if x is not None and wx is not None:
            wx(t_ns, x)
        for write, val in zip(wi, internals, strict=True):
            write(t_ns, (val,))


class _Recorded:
    """The in-process observer of :func:`run_steps`: at every recorded step, checks each agent's signals for
    divergence and (with a log) records them and the step's timing."""

    def __init__(self, names: list[str], parts: dict[str, Any], ctrls: dict[str, ControllerParticipant],
                 kind: str, recorder: SignalRecorder | None, log: RunLogWriter | None, wall0: float) -> None:
        self.agents = [(name, i, parts[name].state, ctrls[name], logged_internals(kind, ctrls[name].role))
                       for i, name in enumerate(names)]
        self.recorder, self.log, self.wall0 = recorder, log, wall0
        self.rec_wall, self.rec_k = 0.0, 0  # the previous timing record: compute = mean step time since then

    def recorded(self, k: int, t_ns: int, t: float, Y: list[Any], V: list[Any], U: list[Any]) -> None:
        recorder = self.recorder
        for (name, i, state, ctrl, logged), u in zip(self.agents, U, strict=True):
            x = state()
            if logged:
                internals = ctrl.internals()
                vals: Sequence[Any] = [internals[key] for key in logged]
                check_finite(name, k, t, Y[i], u, x, internals=zip(logged, vals, strict=True))
            else:
                vals = ()
                check_finite(name, k, t, Y[i], u, x)
            if recorder is not None:
                recorder.record(t_ns, name, Y[i], u, V[i], x, vals)
        log = self.log
        if log is not None:
            # compute: mean wall time per macro step since the previous record; lateness: NaN
            # (not measured: this runner has no deadlines)
            now = time.perf_counter() - self.wall0
            log.write_timing(t_ns, k, now, (now - self.rec_wall) / (k - self.rec_k) if k > self.rec_k else math.nan,
                             math.nan)
            self.rec_wall, self.rec_k = now, k


@dataclass
class _Run:
    """One in-process run's objects, built before stepping."""

    s: Scenario
    out: str | Path | None
    run_id: str
    design: Any
    laws: dict[str, AgentLaw]
    controllers: dict[str, ControllerParticipant]
    plants: dict[str, Plant]
    warnings: list[str]
    log: RunLogWriter | None = None
    state: LoopState | None = None
    bar: StepProgress | None = None
    wall0: float = 0.0
    parts: dict[str, Any] = field(default_factory=dict)

    @property
    def k(self) -> int:
        """The step in progress (0 before stepping)."""
        return self.state.k if self.state is not None else 0

    def result(self, steps: int, wall: float, final: Any, distance: dict[str, float],
               warnings: list[str]) -> RunResult:
        return RunResult(steps=steps, wall_s=wall, final=final, hull_distance_final=distance,
                         log_path=None if self.out is None else str(self.out), mode="inprocess", run_id=self.run_id,
                         warnings=warnings)


def _prepare(s: Scenario, out: str | Path | None, run_id: str, live: LogTap | None,
             log_finish: Sequence[Callable[[RunLogWriter], None]]) -> _Run:
    """Design, laws, controller participants, plants and the log writer (not yet opened)."""
    # offline design on small matrices: one BLAS thread (OpenBLAS's threads cost 100x on 4 x 4 products on a
    # busy machine; bench/bench_inprocess.py prints the BLAS in use). The stepping loop makes no BLAS calls.
    with threadpool_limits(limits=1, user_api="blas"):
        graph = build_graph(s)
        design = build_design(s, graph)
        level, advice = check_macro_step(s, design, graph)
        maps = zoh_maps(s, design)  # once, with scipy: the numbers the distributed nodes get in CONFIG
        laws = build_laws(s, design, graph, maps)
        controllers = make_controllers(s, design, graph, laws, maps=maps)
    if s.spec.manipulators:
        from cosim.manipulators import Manipulation

        Manipulation(s, {}).refuse_inprocess()
    warnings = [advice] if level != "ok" else []
    plants = build_plants(s, maps)
    for p in plants.values():  # e.g. plant.internal_step overriding an FMU's declaration
        warnings += list(getattr(p, "warnings", []))
    run = _Run(s, out, run_id, design, laws, controllers, plants, warnings)
    # FMU plants run native code in this process: flush the log at every recorded step so that a native
    # crash keeps every step recorded before it (a wall-clock period kept nothing of a short run), and let
    # faulthandler name the agent (FMUPlant.step's frame name)
    native = any(backend_of(a.plant).runs_native_code for a in s.spec.agents)
    if native:
        import faulthandler
        import sys

        if not faulthandler.is_enabled():
            faulthandler.enable(file=sys.stderr)
    if out is not None:
        run.log = RunLogWriter(out, run_meta=run_meta(s, "inprocess", run_id, s.log_every()),
                               scenario_text=redacted_source(s), design=design.to_dict(),
                               flush_every_s=0.0 if native else None, tap=live, on_finish=log_finish)
    return run


def _open(run: _Run) -> None:
    """Open the log (warnings, manipulator windows) and reset the plants: ready to step."""
    s, log = run.s, run.log
    if log is not None:
        log.__enter__()
        for w in run.warnings:
            log.event(0, "warning", w)
        if s.spec.manipulators:
            from cosim.manipulators import log_windows

            log_windows(log, s)
    if s.spec.manipulators:
        from cosim.manipulators import assumption1_warnings, horizon_warnings

        run.warnings += assumption1_warnings(s) + horizon_warnings(s)
    for p in run.plants.values():
        p.reset()


def _step(run: _Run, progress: bool | None, on_step: Callable[[int], None] | None,
          stop: runstop.StopBetweenSteps) -> None:
    """Every macro step 0..N through :func:`run_steps`."""
    s = run.s
    names = s.agent_names
    index = {name: i for i, name in enumerate(names)}
    ctrls = run.controllers
    run.parts = {name: make_plant_participant(s, run.plants[name]) for name in names}
    lanes = [lane(index[name], run.parts[name], ctrls[name], [index[j] for j in ctrls[name].neighbors])
             for name in names]
    n = s.model_matrices()["A"].shape[0]
    # the loop passes Python floats (tuples): numpy calls on 2-vectors cost more than their arithmetic
    run.state = LoopState(len(names), n)
    log = run.log
    recorder = (SignalRecorder(log, names, run.plants, run.laws, p=s.model_matrices()["B"].shape[1],
                               kind=s.spec.law.kind) if log is not None else None)
    run.bar = bar = StepProgress(s.steps, s.h_ns * 1e-9, progress)
    observer = _Recorded(names, run.parts, ctrls, s.spec.law.kind, recorder, log, run.wall0)
    run_steps(lanes, run.state, steps=s.steps, h_ns=s.h_ns, every=s.log_every(), observer=observer, stop=stop,
              progress=bar.update, on_step=on_step)
    bar.update(s.steps)
    bar.close()


def _completed(run: _Run) -> RunResult:
    s, state = run.s, run.state
    assert state is not None
    wall = time.perf_counter() - run.wall0
    names = s.agent_names
    states = {name: (run.plants[name].get_state() if run.plants[name].n_states
                     else np.asarray(state.Y[i], dtype=float)) for i, name in enumerate(names)}
    gains = {name: float(c.internals()["d"]) for name, c in run.controllers.items()
             if "d" in logged_internals(s.spec.law.kind, c.role)}
    final, distance = final_summary(states, gains, s.followers, s.leaders)
    if run.log is not None:
        run.log.set_summary({"steps": str(s.steps), "wall_s": repr(wall), "status": "completed",
                             "hull_distance_final": repr(distance)})
    return run.result(s.steps, wall, final, distance, run.warnings)


def _terminated(run: _Run, exc: PlantTerminated) -> RunResult:
    """An FMU asked to end the run: not a failure; the log stays complete."""
    s, k = run.s, run.k
    if run.bar is not None:
        run.bar.update(k)
        run.bar.close("terminated")
    wall = time.perf_counter() - run.wall0
    message = f"run ended at step {k} (t = {exc.t:.9g} s): {exc}"
    Y = run.state.Y if run.state is not None else [None] * len(s.agent_names)
    states = {name: Y[i] for i, name in enumerate(s.agent_names)}
    final, distance = final_summary(states, {}, s.followers, s.leaders)
    if run.log is not None:
        run.log.event(k * s.h_ns, "terminated", message, agent=exc.agent)
        run.log.set_summary({"steps": str(k), "wall_s": repr(wall), "status": "terminated", "agent": exc.agent,
                             "t_terminated": repr(exc.t), "hull_distance_final": repr(distance)})
    return run.result(k, wall, final, distance, run.warnings + [message])


def _failed(run: _Run, exc: BaseException) -> BaseException:
    """Log why the run stopped (Ctrl-C / SIGTERM, or a failure); the exception to raise."""
    # steps 0 .. k-1 are done (step k was in progress): what the progress display shows
    k, log, out = run.k, run.log, run.out
    interrupted = isinstance(exc, KeyboardInterrupt)
    if run.bar is not None:
        run.bar.update(k)
        run.bar.close("interrupted" if interrupted else "failed")
    if interrupted:
        exc.step = k  # type: ignore[attr-defined]  # for the CLI's message
    exc = runstop.as_write_error(exc, out)  # issue 9: a full disk is named, not a traceback
    if log is not None and not isinstance(exc, runstop.LogWriteError):
        t_fail = k * run.s.h_ns
        try:
            if interrupted:  # Ctrl-C and SIGTERM: the same event and summary as a distributed run's
                why = runstop.interrupt_reason(exc)
                log.event(t_fail, "stop", f"run stopped at step {k}: {why}", reason="interrupted", step=k,
                          last_complete_step=k - 1)
                log.set_summary({"status": "interrupted", "failed_step": str(k), "error": why,
                                 "last_complete_step": str(k - 1)})
            else:
                log.event(t_fail, "fault", f"run stopped at step {k}: {type(exc).__name__}: {exc}", step=k,
                          last_complete_step=k - 1)
                log.set_summary({"status": "failed", "failed_step": str(k), "error": str(exc) or type(exc).__name__,
                                 "last_complete_step": str(k - 1)})
        except OSError as write_exc:
            exc = runstop.as_write_error(write_exc, out)
    return exc


def run_inprocess(s: Scenario, *, out: str | Path | None = None, progress: bool | None = None,
                  run_id: str | None = None,
                  on_step: Callable[[int], None] | None = None, live: LogTap | None = None,
                  log_finish: Sequence[Callable[[RunLogWriter], None]] = ()) -> RunResult:
    """Run scenario ``s`` to its horizon in this process; write the MCAP log to ``out`` if given.

    ``live`` (a :class:`~cosim.log.writer.LogTap`, e.g. :class:`cosim.live.LiveView`) and
    ``log_finish`` (callbacks run as the log is finished) are handed to the log writer; both need ``out``."""
    run = _prepare(s, out, run_id or f"{s.name}-{uuid.uuid4().hex[:8]}", live, log_finish)
    finished = False
    run.wall0 = time.perf_counter()
    # a diverging loop is reported by check_finite with the agent and step; numpy's overflow warnings
    # on the way there would only be noise
    errstate = np.errstate(over="ignore", invalid="ignore")
    errstate.__enter__()
    stop = runstop.StopBetweenSteps().__enter__()  # Ctrl-C / SIGTERM end the run between steps
    try:
        _open(run)
        _step(run, progress, on_step, stop)
        result = _completed(run)
        finished = True
        return result
    except PlantTerminated as exc:
        return _terminated(run, exc)
    except BaseException as exc:
        raised = _failed(run, exc)
        if isinstance(raised, runstop.LogWriteError):
            raise raised from None
        raise
    finally:
        stop.__exit__(None, None, None)
        errstate.__exit__(None, None, None)
        for p in run.plants.values():
            p.close()
        write_error = runstop.close_log(run.log)  # issue 9: after the plants, whatever happens
        if write_error is not None and finished:
            raise write_error
