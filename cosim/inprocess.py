"""The in-process runner: the reference semantics of a cosim run, in one process.

Fixed-step Jacobi lockstep (docs/ARCHITECTURE.md): at macro step k every agent reads the values of step k
(own measurement y_i(t_k), neighbours' exchanged values v_j(t_k)), computes u_i(t_k), and then all plants
and controller states advance to k + 1 with u held (zero-order hold). The distributed runtime performs the
same operations in the same order, so the two logs agree to round-off.
"""

from __future__ import annotations

import math
import time
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from controllers.laws import AgentLaw
from cosim.build import build_design, build_graph, build_laws, build_plants, check_macro_step
from cosim.log.writer import RunLogWriter
from cosim.plants.base import Plant
from cosim.progress import StepProgress
from cosim.result import RunResult, final_summary
from cosim.scenario import ADAPTIVE_LAWS, Scenario


class DivergenceError(RuntimeError):
    """A signal became non-finite: names the agent, the signal and the step."""


def run_meta(s: Scenario, mode: str, run_id: str, every: int) -> dict[str, str]:
    """The ``cosim.run`` metadata record: enough to know what was run and how it was recorded."""
    from importlib.metadata import PackageNotFoundError, version

    def ver(pkg: str) -> str:
        try:
            return version(pkg)
        except PackageNotFoundError:
            return "unknown"

    return {
        "run_id": run_id,
        "name": s.name,
        "mode": mode,
        "law": s.spec.law.kind,
        "h_ns": str(s.h_ns),
        "steps": str(s.steps),
        "t_end": repr(s.spec.run.t_end),
        "seed": str(s.spec.run.seed),
        "log_every": str(every),
        "decimation": f"every {every} macro step(s) ({every * s.h_ns * 1e-9:g} s) and the last step",
        "followers": ",".join(s.followers),
        "leaders": ",".join(s.leaders),
        "cosim_version": ver("cosim"),
        "fmpy_version": ver("fmpy"),
        "numpy_version": ver("numpy"),
    }


@dataclass
class _Agent:
    name: str
    plant: Plant
    law: AgentLaw
    index: int
    neighbors: np.ndarray  # indices into the exchanged-value table


class SignalRecorder:
    """Registers the per-agent channels and writes one recorded step (an observer: only watches)."""

    def __init__(self, log: RunLogWriter, names: list[str], plants: dict[str, Plant], laws: dict[str, AgentLaw]):
        self.log = log
        self.ch = {}
        for name in names:
            chans = {sig: log.channel(name, sig) for sig in ("y", "u", "v")}
            if plants[name].n_states:
                chans["x"] = log.channel(name, "x")
            if "d" in laws[name].internals():
                chans["d"] = log.channel(name, "d")
            self.ch[name] = chans

    def record(self, t_ns: int, name: str, y, u, v, x, d) -> None:
        c = self.ch[name]
        w = self.log.write_sample
        w(c["y"], t_ns, y)
        w(c["u"], t_ns, u)
        w(c["v"], t_ns, v)
        if x is not None and "x" in c:
            w(c["x"], t_ns, x)
        if d is not None and "d" in c:
            w(c["d"], t_ns, d)


def run_inprocess(s: Scenario, *, out: str | Path | None = None, progress: bool | None = None,
                  run_id: str | None = None,
                  on_step: Callable[[int], None] | None = None) -> RunResult:
    """Run scenario ``s`` to its horizon in this process; write the MCAP log to ``out`` if given."""
    run_id = run_id or f"{s.name}-{uuid.uuid4().hex[:8]}"
    graph = build_graph(s)
    design = build_design(s, graph)
    level, advice = check_macro_step(s, design, graph)
    warnings = [advice] if level != "ok" else []
    laws = build_laws(s, design, graph)
    names = s.agent_names
    every = s.log_every()
    steps, h_ns = s.steps, s.h_ns
    h = h_ns * 1e-9
    plants = build_plants(s)
    log = RunLogWriter(out, run_meta=run_meta(s, "inprocess", run_id, every), scenario_text=s.source_text,
                       design=design.to_dict()) if out is not None else None
    wall0 = time.perf_counter()
    k = 0
    bar = None
    # a diverging loop is reported by _check_finite with the agent and step; numpy's overflow warnings
    # on the way there would only be noise
    errstate = np.errstate(over="ignore", invalid="ignore")
    errstate.__enter__()
    try:
        if log is not None:
            log.__enter__()
            for w in warnings:
                log.event(0, "warning", w)
        for p in plants.values():
            p.reset()
        index = {name: i for i, name in enumerate(names)}
        agents = [_Agent(name, plants[name], laws[name], index[name],
                         np.array([index[j] for j in laws[name].neighbors], dtype=int)) for name in names]
        n = s.model_matrices()["A"].shape[0]
        V = np.zeros((len(names), n))  # exchanged values v_j(t_k), the only thing neighbours see
        Y: list[np.ndarray] = [None] * len(names)  # type: ignore[list-item]
        recorder = SignalRecorder(log, names, plants, laws) if log is not None else None
        bar = StepProgress(steps, h, progress)
        rec_wall, rec_k = 0.0, 0  # the previous timing record: compute = mean step time since then
        adaptive = s.spec.law.kind in ADAPTIVE_LAWS
        # bound methods hoisted out of the loop: this loop is the in-process speed
        hot = [(a.index, a.neighbors, a.plant.get_outputs, a.law.exchanged, a.law.command,
                a.plant.set_inputs, a.plant.step, a.law.advance) for a in agents]
        for k in range(steps + 1):
            t_ns = k * h_ns
            t = t_ns * 1e-9
            for i, _, get_outputs, exchanged, _, _, _, _ in hot:
                y = get_outputs()
                Y[i] = y
                V[i] = exchanged(y)
            sample = k % every == 0 or k == steps  # recorded (with a log) and checked for divergence
            record = sample and recorder is not None
            if sample:
                U = [command(t, Y[i], V[nb]) for i, nb, _, _, command, _, _, _ in hot]
                for a, u in zip(agents, U):
                    x = a.plant.get_state()
                    d = a.law.internals().get("d") if adaptive else None
                    _check_finite(a.name, k, t, Y[a.index], u, x, d)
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
                for i, nb, _, _, command, set_inputs, step, advance in hot:
                    y = Y[i]
                    u = command(t, y, V[nb])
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
        states = {a.name: (a.plant.get_state() if a.plant.n_states else Y[a.index]) for a in agents}
        gains = {a.name: float(a.law.internals()["d"]) for a in agents if "d" in a.law.internals()}
        final, distance = final_summary(states, gains, s.followers, s.leaders)
        result = RunResult(steps=steps, wall_s=wall, final=final, hull_distance_final=distance,
                           log_path=None if out is None else str(out), mode="inprocess", run_id=run_id,
                           warnings=warnings)
        if log is not None:
            log.set_summary({"steps": str(steps), "wall_s": repr(wall), "status": "completed",
                             "hull_distance_final": repr(distance)})
        return result
    except BaseException as exc:
        # steps 0 .. k-1 are done (step k was in progress): what the progress display shows
        interrupted = isinstance(exc, KeyboardInterrupt)
        if bar is not None:
            bar.update(k)
            bar.close("interrupted" if interrupted else "failed")
        if interrupted:
            exc.step = k  # type: ignore[attr-defined]  # for the CLI's message
        if log is not None:
            t_fail = k * h_ns
            if interrupted:  # the same event and summary as a distributed run's Ctrl-C
                msg = "interrupted (Ctrl-C)"
                log.event(t_fail, "stop", f"run stopped at step {k}: {msg}", reason="interrupted", step=k,
                          last_complete_step=k - 1)
            else:
                msg = str(exc) or type(exc).__name__
                log.event(t_fail, "fault", f"run stopped at step {k}: {type(exc).__name__}: {exc}", step=k,
                          last_complete_step=k - 1)
            log.set_summary({"status": "interrupted" if interrupted else "failed", "failed_step": str(k),
                             "error": msg, "last_complete_step": str(k - 1)})
        raise
    finally:
        errstate.__exit__(None, None, None)
        if log is not None:
            log.__exit__(None, None, None)
        for p in plants.values():
            p.close()


def _check_finite(agent: str, k: int, t: float, y, u, x, d) -> None:
    # one sum per signal: it is non-finite exactly when an entry is (or the loop overflowed)
    for sig, val in (("y", y), ("u", u), ("x", x)):
        if val is not None and not math.isfinite(val.sum()):
            raise DivergenceError(f"agent {agent}: {sig} is not finite at step {k} (t = {t:g} s): the loop "
                                  "diverged (macro step too large for the law's gain?)")
    if d is not None and not math.isfinite(d):
        raise DivergenceError(f"agent {agent}: adaptive gain d is not finite at step {k} (t = {t:g} s)")


