"""The in-process runner: the reference semantics of a cosim run, in one process.

Fixed-step Jacobi lockstep (docs/ARCHITECTURE.md): at macro step k every agent reads the values of step k
(own measurement y_i(t_k), neighbours' exchanged values v_j(t_k)), computes u_i(t_k), and then all plants
and controller states advance to k + 1 with u held (zero-order hold). Each agent's step is the step
driver's (:mod:`cosim.stepping`: plant and controller participants, with the scenario's manipulators);
the distributed nodes and replay call the same participants, so the logs agree.
"""

from __future__ import annotations

import math
import time
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from controllers.laws import AgentLaw
from cosim import runstop
from cosim.build import build_design, build_graph, build_laws, build_plants, check_macro_step, zoh_maps
from cosim.log.writer import LogTap, RunLogWriter
from cosim.plants.base import Plant, PlantTerminated
from cosim.plants.registry import backend_of
from cosim.progress import StepProgress
from cosim.result import RunResult, final_summary
from cosim.runinfo import redacted_source, run_meta  # noqa: F401 - also imported from here
from cosim.scenario import ADAPTIVE_LAWS, Scenario
from cosim.stepping import DivergenceError, check_finite, make_controllers, make_plant_participant
from cosim.stepping import gather as gather_values

__all__ = ["DivergenceError", "SignalRecorder", "redacted_source", "run_inprocess", "run_meta"]


@dataclass
class _Agent:
    name: str
    plant: Plant
    law: AgentLaw  # the participant's laws: ctrl.law is the active one
    index: int
    neighbors: np.ndarray  # indices into the exchanged-value table
    ctrl: object = None  # cosim.stepping.ControllerParticipant
    part: object = None  # cosim.stepping.PlantParticipant


class SignalRecorder:
    """Registers the per-agent channels and writes one recorded step (an observer: only watches).

    Values may be tuples or arrays of floats; each channel has a precompiled writer
    (:meth:`RunLogWriter.sample_writer`).
    """

    def __init__(self, log: RunLogWriter, names: list[str], plants: dict[str, Plant], laws: dict[str, AgentLaw],
                 p: int | None = None):
        self.log = log
        self.ch = {}
        self._w = {}
        for name in names:
            plant, law = plants[name], laws[name]
            # u is the law's command (p values), also for an autonomous leader FMU that takes no input
            dims = {"y": plant.n_outputs, "u": p if p is not None else plant.n_inputs, "v": law.exchange_dim}
            if plant.n_states:
                dims["x"] = plant.n_states
            if "d" in law.internals():
                dims["d"] = 1
            chans = {sig: log.channel(name, sig) for sig in dims}
            self.ch[name] = chans
            w = {sig: log.sample_writer(chans[sig], dim) for sig, dim in dims.items()}
            self._w[name] = (w["y"], w["u"], w["v"], w.get("x"), w.get("d"))

    def record(self, t_ns: int, name: str, y, u, v, x, d) -> None:
        wy, wu, wv, wx, wd = self._w[name]
        wy(t_ns, y)
        wu(t_ns, u)
        wv(t_ns, v)
        if x is not None and wx is not None:
            wx(t_ns, x)
        if d is not None and wd is not None:
            wd(t_ns, (d,))


def run_inprocess(s: Scenario, *, out: str | Path | None = None, progress: bool | None = None,
                  run_id: str | None = None,
                  on_step: Callable[[int], None] | None = None, live: LogTap | None = None,
                  log_finish: Sequence[Callable[[RunLogWriter], None]] = ()) -> RunResult:
    """Run scenario ``s`` to its horizon in this process; write the MCAP log to ``out`` if given.

    ``live`` (a :class:`~cosim.log.writer.LogTap`, e.g. :class:`cosim.live.LiveView`) and
    ``log_finish`` (callbacks run as the log is finished) are handed to the log writer; both need ``out``."""
    run_id = run_id or f"{s.name}-{uuid.uuid4().hex[:8]}"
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
        from cosim.manipulators import Manipulation, assumption1_warnings, horizon_warnings

        Manipulation(s, {}).refuse_inprocess()
    warnings = [advice] if level != "ok" else []
    names = s.agent_names
    every = s.log_every()
    steps, h_ns = s.steps, s.h_ns
    h = h_ns * 1e-9
    plants = build_plants(s, maps)
    for p in plants.values():  # e.g. plant.internal_step overriding an FMU's declaration
        warnings += list(getattr(p, "warnings", []))
    # FMU plants run native code in this process: flush the log at every recorded step so that a native
    # crash keeps every step recorded before it (a wall-clock period kept nothing of a short run), and let
    # faulthandler name the agent (FMUPlant.step's frame name)
    native = any(backend_of(a.plant).runs_native_code for a in s.spec.agents)
    if native:
        import faulthandler
        import sys

        if not faulthandler.is_enabled():
            faulthandler.enable(file=sys.stderr)
    log = RunLogWriter(out, run_meta=run_meta(s, "inprocess", run_id, every), scenario_text=redacted_source(s),
                       design=design.to_dict(), flush_every_s=0.0 if native else None, tap=live,
                       on_finish=log_finish) if out is not None else None
    wall0 = time.perf_counter()
    k = 0
    finished = False
    bar = None
    # a diverging loop is reported by _check_finite with the agent and step; numpy's overflow warnings
    # on the way there would only be noise
    errstate = np.errstate(over="ignore", invalid="ignore")
    errstate.__enter__()
    stop = runstop.StopBetweenSteps().__enter__()  # Ctrl-C / SIGTERM end the run between steps
    try:
        if log is not None:
            log.__enter__()
            for w in warnings:
                log.event(0, "warning", w)
            if s.spec.manipulators:
                from cosim.manipulators import log_windows

                log_windows(log, s)
        if s.spec.manipulators:
            warnings += assumption1_warnings(s) + horizon_warnings(s)
        for p in plants.values():
            p.reset()
        index = {name: i for i, name in enumerate(names)}
        agents = [_Agent(name, plants[name], laws[name], index[name],
                         np.array([index[j] for j in controllers[name].neighbors], dtype=int), controllers[name],
                         make_plant_participant(s, plants[name])) for name in names]
        n = s.model_matrices()["A"].shape[0]
        # the loop passes Python floats (tuples): numpy calls on 2-vectors cost more than their arithmetic
        V: list = [(0.0,) * n] * len(names)  # exchanged values v_j(t_k), the only thing neighbours see
        Y: list = [None] * len(names)
        recorder = SignalRecorder(log, names, plants, laws, p=s.model_matrices()["B"].shape[1]) if log is not None else None
        bar = StepProgress(steps, h, progress)
        rec_wall, rec_k = 0.0, 0  # the previous timing record: compute = mean step time since then
        adaptive = s.spec.law.kind in ADAPTIVE_LAWS
        # the participants' methods hoisted out of the loop (without manipulators: the laws' and plants'
        # own bound methods): this loop is the in-process speed
        hot = [(a.index, gather_values(a.neighbors.tolist()), a.part.outputs, a.ctrl.exchanged, a.ctrl.command,
                a.part.set_inputs, a.part.step, a.ctrl.advance) for a in agents]
        state_of = [a.part.state for a in agents]
        for k in range(steps + 1):
            if stop.pending is not None:
                stop.check()
            t_ns = k * h_ns
            t = t_ns * 1e-9
            for i, _, output_values, exchanged, _, _, _, _ in hot:
                y = output_values()
                Y[i] = y
                V[i] = exchanged(y)
            sample = k % every == 0 or k == steps  # recorded (with a log) and checked for divergence
            record = sample and recorder is not None
            if sample:
                U = [command(t, Y[i], gather(V)) for i, gather, _, _, command, _, _, _ in hot]
                for a, u in zip(agents, U):
                    x = state_of[a.index]()
                    d = a.ctrl.internals().get("d") if adaptive else None
                    check_finite(a.name, k, t, Y[a.index], u, x, d)
                    if record:
                        recorder.record(t_ns, a.name, Y[a.index], u, V[a.index], x, d)
                if record:
                    # compute: mean wall time per macro step since the previous record; lateness: NaN
                    # (not measured: this runner has no deadlines)
                    now = time.perf_counter() - wall0
                    log.write_timing(t_ns, k, now, (now - rec_wall) / (k - rec_k) if k > rec_k else math.nan,
                                     math.nan)
                    rec_wall, rec_k = now, k
                if k == steps:
                    break
                for (i, _, _, _, _, set_inputs, step, advance), u in zip(hot, U):
                    set_inputs(u)
                    step(t_ns, h_ns)
                    advance(h, Y[i], u)
            else:
                for i, gather, _, _, command, set_inputs, step, advance in hot:
                    y = Y[i]
                    u = command(t, y, gather(V))
                    set_inputs(u)
                    step(t_ns, h_ns)
                    advance(h, y, u)
            if k % 1000 == 999:  # step k done: the plants are at t_{k+1}
                bar.update(k + 1)
            if on_step is not None:
                on_step(k)
        bar.update(steps)
        bar.close()
        wall = time.perf_counter() - wall0
        states = {a.name: (a.plant.get_state() if a.plant.n_states else np.asarray(Y[a.index], dtype=float))
                  for a in agents}
        gains = {a.name: float(a.ctrl.internals()["d"]) for a in agents if "d" in a.ctrl.internals()}
        final, distance = final_summary(states, gains, s.followers, s.leaders)
        result = RunResult(steps=steps, wall_s=wall, final=final, hull_distance_final=distance,
                           log_path=None if out is None else str(out), mode="inprocess", run_id=run_id,
                           warnings=warnings)
        if log is not None:
            log.set_summary({"steps": str(steps), "wall_s": repr(wall), "status": "completed",
                             "hull_distance_final": repr(distance)})
        finished = True
        return result
    except PlantTerminated as exc:  # an FMU asked to end the run: not a failure; the log stays complete
        if bar is not None:
            bar.update(k)
            bar.close("terminated")
        wall = time.perf_counter() - wall0
        message = f"run ended at step {k} (t = {exc.t:.9g} s): {exc}"
        states = {a.name: Y[a.index] for a in agents}
        final, distance = final_summary(states, {}, s.followers, s.leaders)
        if log is not None:
            log.event(k * h_ns, "terminated", message, agent=exc.agent)
            log.set_summary({"steps": str(k), "wall_s": repr(wall), "status": "terminated", "agent": exc.agent,
                             "t_terminated": repr(exc.t), "hull_distance_final": repr(distance)})
        return RunResult(steps=k, wall_s=wall, final=final, hull_distance_final=distance,
                         log_path=None if out is None else str(out), mode="inprocess", run_id=run_id,
                         warnings=warnings + [message])
    except BaseException as exc:
        # steps 0 .. k-1 are done (step k was in progress): what the progress display shows
        interrupted = isinstance(exc, KeyboardInterrupt)
        if bar is not None:
            bar.update(k)
            bar.close("interrupted" if interrupted else "failed")
        if interrupted:
            exc.step = k  # type: ignore[attr-defined]  # for the CLI's message
        exc = runstop.as_write_error(exc, out)  # issue 9: a full disk is named, not a traceback
        if log is not None and not isinstance(exc, runstop.LogWriteError):
            t_fail = k * h_ns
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
        if isinstance(exc, runstop.LogWriteError):
            raise exc from None
        raise
    finally:
        stop.__exit__(None, None, None)
        errstate.__exit__(None, None, None)
        for p in plants.values():
            p.close()
        write_error = runstop.close_log(log)  # issue 9: after the plants, whatever happens
        if write_error is not None and finished:
            raise write_error
