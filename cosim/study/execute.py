"""One run of a study, start to row: run the scenario, analyse its log, return the table row.

:func:`execute_run` is the Dask task (a plain top-level function of picklable arguments, so any
worker that has cosim installed runs it). Every metric comes from :func:`cosim.analysis.analyze`
on the run's MCAP log (the same numbers as ``cosim analyze``); the macro-step advisor's verdict
(:func:`controllers.advisor.advise_step`) is computed from the design stored in that log. A run
that diverges or fails returns a row with its error instead of raising.
"""

from __future__ import annotations

import math
import os
import socket
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

# columns every row has, whatever the run's fate (the table's fixed part; factors come first)
METRIC_COLUMNS: dict[str, str] = {
    "status": "str",  # ok | diverged | failed
    "error": "str",
    "diverged": "bool",
    "diverged_at_s": "float",
    "contained": "bool",  # the verdict of cosim analyze: settled ultimate band within tol, run finished, no divergence
    "ultimate_band": "float",  # max worst-follower hull distance over the last window (cosim.analysis.ultimate)
    "band_window_s": "float",  # that window: the leaders' common period
    "xi_ultimate": "float",  # post-transient max ||xi|| (what the Theorem 2/3 residual sets bound)
    "xi_final": "float",
    "hull_distance_max": "float",
    "hull_distance_ultimate": "float",  # post-transient max over followers
    "hull_distance_final": "float",
    "entry_time_s": "float",  # from then on the worst hull distance stays <= max(tol, band + 0.1 tol)
    "d_max": "float",  # largest adaptive gain d_i (adaptive laws)
    "bound_name": "str",
    "bound_xi_norm": "float",  # the residual-set bound of the run's own theorem
    "bound_holds": "bool",
    "law": "str",
    "kappa": "float",
    "h_s": "float",
    "h_faithful_s": "float",  # the advisor's largest faithful macro step
    "h_unstable_s": "float",
    "step_advice": "str",  # ok | warn | refuse
    "steps": "int",
    "wall_s": "float",
    "cpu_s": "float",  # CPU time of the run's process (in-process mode): wall_s / cpu_s > 1 = a busy machine
    "started_utc": "float",
    "finished_utc": "float",
    "host": "str",
    "pid": "int",
    "worker": "str",
    "log_path": "str",
}


@dataclass(frozen=True)
class RunOptions:
    """What every run of a study shares (picklable: sent to the workers once per task)."""

    mode: str = "inprocess"
    tol: float = 0.05
    transient: float | None = None
    diverge_above: float = 1e3
    log_dir: str | None = None  # keep each run's MCAP log here; None: a temporary file, deleted


def _worker_address() -> str:
    try:
        from distributed import get_worker

        return str(get_worker().address)
    except ValueError:  # not inside a Dask worker (sequential run)
        return ""


def _finite(v: Any) -> float:
    return float(v) if isinstance(v, (int, float)) and v is not None and math.isfinite(v) else math.nan


def _run(scenario, out: Path, mode: str):
    if mode == "distributed":
        from cosim.runtime.execution import DistributedOptions, run_distributed

        return run_distributed(scenario, DistributedOptions(out=out, progress=False))
    from cosim.inprocess import run_inprocess

    return run_inprocess(scenario, out=out, progress=False, run_id=scenario.name)


def _advice(log_design: dict[str, Any] | None, scenario) -> dict[str, Any]:
    from controllers.advisor import advise_step, check_step
    from controllers.design import Design
    from cosim.build import build_graph

    if not log_design:
        return {}
    law = scenario.spec.law
    advice = advise_step(Design.from_dict(log_design), build_graph(scenario), law.kind, kappa=law.kappa, d0=law.d0)
    level, _ = check_step(scenario.spec.run.step, advice)
    out = {"h_faithful_s": advice.h_faithful, "h_unstable_s": advice.h_unstable, "step_advice": level}
    from cosim.study.rates import rate_advice_columns  # issue 27: multi-rate runs, each agent at its own step

    return out | rate_advice_columns(Design.from_dict(log_design), scenario)


def metrics_of(analysis, diverge_above: float) -> dict[str, Any]:
    """The row's metrics from an :class:`cosim.analysis.Analysis` (no computation of our own)."""
    c = analysis.containment
    row: dict[str, Any] = {
        "xi_ultimate": _finite(c.get("xi_norm_post_max")),
        "xi_final": _finite(c.get("xi_norm_final")),
        "hull_distance_max": (max((_finite(f["hull_distance_max"]) for f in analysis.followers.values()),
                                  default=math.nan)),
        "hull_distance_ultimate": _finite(c.get("hull_distance_post_max")),
        "hull_distance_final": _finite(c.get("hull_distance_final_max")),
        "entry_time_s": _finite(analysis.entry_time_s),
        "d_max": max((_finite(g["d_max"]) for g in analysis.gains.values()), default=math.nan),
        "contained": analysis.contained,
        "ultimate_band": _finite(analysis.verdict.get("ultimate_band")),
        "band_window_s": _finite(analysis.verdict.get("window_s")),
    }
    own = [b for b in analysis.bounds if b.get("applies") and b.get("bound_xi_norm") is not None]
    # Theorem 3 has the paper's and the rigorous bound: the rigorous one is the claim we check
    own.sort(key=lambda b: not b["name"].endswith("rigorous"))
    if own:
        row.update(bound_name=own[0]["name"], bound_xi_norm=_finite(own[0]["bound_xi_norm"]),
                   bound_holds=bool(own[0].get("holds")))
    xi = analysis.series.get("xi_norm")
    if xi is not None and xi.size and np.nanmax(xi) > diverge_above:
        t = analysis.series["t"]
        row["diverged"] = True
        row["diverged_at_s"] = float(t[int(np.argmax(xi > diverge_above))])
    return row


def execute_run(run_id: str, scenario_toml: str, base_path: str, options: RunOptions) -> dict[str, Any]:
    """Run one scenario of a study and return its row (``METRIC_COLUMNS`` plus ``run_id``)."""
    from cosim.analysis import analyze
    from cosim.build import StepSizeError
    from cosim.inprocess import DivergenceError
    from cosim.log import read_log
    from cosim.scenario import parse_scenario

    started = time.time()
    row: dict[str, Any] = {"run_id": run_id, "status": "ok", "error": "", "diverged": False,
                           "started_utc": started, "host": socket.gethostname(), "pid": os.getpid(),
                           "worker": _worker_address()}
    s = parse_scenario(scenario_toml, Path(base_path))
    row.update(law=s.spec.law.kind, kappa=s.spec.law.kappa, h_s=s.spec.run.step, steps=s.steps)
    tmp = None
    if options.log_dir is not None:
        Path(options.log_dir).mkdir(parents=True, exist_ok=True)
        log_path = Path(options.log_dir) / f"{run_id}.mcap"
        row["log_path"] = str(log_path)
    else:
        tmp = tempfile.TemporaryDirectory(prefix="cosim-study-")
        log_path = Path(tmp.name) / f"{run_id}.mcap"
    try:
        wall0, cpu0 = time.perf_counter(), time.process_time()
        try:
            _run(s, log_path, options.mode)
        except DivergenceError as exc:
            row.update(status="diverged", diverged=True, error=str(exc))
        except (StepSizeError, RuntimeError, ValueError, OSError) as exc:
            # StepSizeError: the advisor refused h (law.step_check = "refuse"); RunFailure (a
            # RuntimeError) a node died; PlantError an FMU failed: all a row with the cause
            row.update(status="failed", error=f"{type(exc).__name__}: {exc}")
        row["wall_s"] = time.perf_counter() - wall0
        row["cpu_s"] = time.process_time() - cpu0
        if log_path.is_file():
            log = read_log(log_path)
            a = analyze(log, tol=options.tol, transient=options.transient)
            row.update(metrics_of(a, options.diverge_above))
            row.update(_advice(log.design, s))
            summary = log.summary or {}
            if row["status"] == "diverged" and summary.get("failed_step", "").isdigit():
                row["diverged_at_s"] = int(summary["failed_step"]) * s.h_ns * 1e-9
        if row["diverged"]:
            row["contained"] = False
            if row["status"] == "ok":
                row["status"] = "diverged"
                row["error"] = (f"||xi|| exceeded study.diverge_above = {options.diverge_above:g} "
                                f"at t = {row['diverged_at_s']:g} s")
    finally:
        if tmp is not None:
            tmp.cleanup()
    row["finished_utc"] = time.time()
    return row


__all__ = ["METRIC_COLUMNS", "RunOptions", "execute_run", "metrics_of"]
