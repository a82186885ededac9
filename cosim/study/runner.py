"""Running a study on Dask: one task per run, rows written as they arrive, resumable.

:func:`run_study` expands the study, skips the runs that already have a row in the study folder,
submits one :func:`cosim.study.execute.execute_run` task per remaining run to a Dask cluster and
writes each row (one Parquet part file) as soon as its task finishes. The cluster is a
``distributed.LocalCluster`` on this machine (worker processes, one thread each, everything on
127.0.0.1, no dashboard) unless a scheduler address is given, e.g. ``tcp://127.0.0.1:8786`` of a
``dask scheduler`` started elsewhere.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import os
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pandas as pd

from .execute import RunOptions, execute_run
from .expand import PlannedRun, expand_runs, spread
from .spec import Study, load_study
from .table import compact, finished_ids, read_table, write_manifest, write_row

LOOPBACK = "127.0.0.1"


def default_out(study: Study) -> Path:
    return Path("logs") / "studies" / study.name


def factor_columns(runs: list[PlannedRun]) -> list[str]:
    return list(dict.fromkeys(k for r in runs for k in r.factors))


@contextlib.contextmanager
def dask_client(scheduler: str | None = None, workers: int | None = None) -> Iterator[Any]:
    """A ``distributed.Client``: of the cluster at ``scheduler``, or of a new LocalCluster of
    ``workers`` processes (default: one per core) bound to loopback, closed on exit."""
    from distributed import Client, LocalCluster

    if scheduler is not None:
        with Client(scheduler, timeout="30s") as client:
            yield client
        return
    n = workers or os.cpu_count() or 1
    # everything on loopback, the scheduler's HTTP endpoint too (on a free port: never 0.0.0.0:8787),
    # quiet unless something is wrong
    with LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host=LOOPBACK, scheduler_port=0,
                      dashboard_address=f"{LOOPBACK}:0", silence_logs=logging.WARNING) as cluster:
        try:
            with Client(cluster) as client:
                yield client
        finally:
            _close_workers(cluster)


WORKER_CLOSE_TIMEOUT_S = 120.0  # a bound, not a delay: an idle worker's process exits in ~1-5 s


def _close_workers(cluster) -> None:
    """Shut the cluster down in order: the client first, then each worker (nanny) with time to exit, then the
    scheduler. Left to itself, LocalCluster gives a worker process 4 s to exit and then kills it with a
    ``distributed.nanny - WARNING ... killing`` line, which a busy machine reaches after every study."""
    import asyncio

    async def close_all() -> None:
        await asyncio.gather(*(w.close(timeout=WORKER_CLOSE_TIMEOUT_S, reason="cosim study finished")
                               for w in list(cluster.workers.values())))

    cluster.sync(close_all)


class Progress:
    """A tqdm bar on a terminal; without one a plain line every ``step_pct`` percent (CI logs)."""

    def __init__(self, total: int, label: str, enabled: bool | None = None, step_pct: int = 5,
                 stream=None) -> None:
        self.total, self.label, self.n = total, label, 0
        self.stream = stream or sys.stderr
        self.bar = None
        self.lines = False
        self.next_pct = step_pct
        self.step_pct = step_pct
        if enabled is False or total == 0:
            return
        if enabled or self.stream.isatty():
            from tqdm.auto import tqdm

            self.bar = tqdm(total=total, unit="run", desc=label, file=self.stream)
        else:
            self.lines = True

    def update(self, failed: int = 0) -> None:
        self.n += 1
        if self.bar is not None:
            self.bar.update(1)
            if failed:
                self.bar.set_postfix_str(f"{failed} failed/diverged", refresh=False)
        elif self.lines:
            pct = 100 * self.n / self.total
            if pct >= self.next_pct or self.n == self.total:
                print(f"{self.label}: {self.n}/{self.total} runs ({pct:.0f} %)"
                      + (f", {failed} failed or diverged" if failed else ""), file=self.stream, flush=True)
                while self.next_pct <= pct:
                    self.next_pct += self.step_pct

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _failed_row(run: PlannedRun, exc: BaseException) -> dict[str, Any]:
    return {"run_id": run.run_id, "status": "failed", "diverged": False, "contained": False,
            "error": f"{type(exc).__name__}: {exc}", "finished_utc": time.time()}


def with_study_overrides(st: Study, overrides: dict[str, Any] | None) -> tuple[Study, dict[str, Any]]:
    """Apply the ``study.*`` keys of ``overrides`` (e.g. ``study.transient``) to the study's ``[study]``
    table; return the study and the remaining (scenario) overrides."""
    overrides = dict(overrides or {})
    mine = {k.split(".", 1)[1]: overrides.pop(k) for k in list(overrides) if k.startswith("study.")}
    if not mine:
        return st, overrides
    from pydantic import ValidationError

    from .spec import StudyError, StudySection

    try:
        section = StudySection.model_validate({**st.spec.study.model_dump(), **mine})
    except ValidationError as exc:
        raise StudyError([f"override study.{'.'.join(str(x) for x in e['loc'])}: {e['msg']}"
                          for e in exc.errors()]) from None
    spec = st.spec.model_copy(update={"study": section})
    return dataclasses.replace(st, spec=spec), overrides


def run_study(
    study: str | Path | Study,
    out: str | Path | None = None,
    *,
    scheduler: str | None = None,
    workers: int | None = None,
    client: Any = None,
    limit: int | None = None,
    overrides: dict[str, Any] | None = None,
    progress: bool | None = None,
    retry_failed: bool = False,
    compact_at_end: bool = True,
) -> pd.DataFrame:
    """Run every run of ``study`` that has no row in ``out`` yet; return the study's table.

    Parameters
    ----------
    study
        A study file or a loaded :class:`~cosim.study.spec.Study`.
    out
        The study folder (default ``logs/studies/NAME``); rows already there are kept and their runs
        skipped.
    scheduler, workers, client
        Where to run: an existing ``distributed.Client``, else the Dask scheduler at ``scheduler``,
        else a new LocalCluster of ``workers`` processes (default one per core).
    limit, overrides
        A reduced study: ``limit`` runs spread over the expansion order, ``overrides`` (dotted keys,
        e.g. ``{"run.t_end": 1.0}``) applied to every run's scenario; ``study.*`` keys (e.g.
        ``{"study.transient": 0.5}``) change the ``[study]`` table. Scenario overrides change the
        runs, hence their ids.
    progress
        Progress bar: None on a terminal only (else a line every 5 %), False never.
    retry_failed
        Run again the runs whose row says ``failed`` (a new row replaces the old one); diverged runs
        are results, not failures, and stay.
    """
    st = study if isinstance(study, Study) else load_study(study)
    st, overrides = with_study_overrides(st, overrides)
    out_dir = Path(out) if out is not None else default_out(st)
    runs = spread(expand_runs(st, overrides=overrides), limit)
    cols = factor_columns(runs)
    opts = st.spec.study
    options = RunOptions(mode=opts.mode, tol=opts.tol, transient=opts.transient, diverge_above=opts.diverge_above,
                         log_dir=str((out_dir / "logs").resolve()) if opts.keep_logs else None)
    write_manifest(out_dir, {
        "name": st.name, "study_file": str(st.path) if st.path else None,
        "study_text": st.path.read_text(encoding="utf-8") if st.path else None,
        "base": st.spec.study.base, "factors": cols, "run_ids": [r.run_id for r in runs],
        "tol": opts.tol, "diverge_above": opts.diverge_above, "mode": opts.mode,
        "limit": limit, "overrides": overrides or {},
    })
    done = finished_ids(out_dir)
    if retry_failed and done:
        old = read_table(out_dir)
        done -= set(old.loc[old["status"] == "failed", "run_id"])
    todo = [r for r in runs if r.run_id not in done]
    if todo:
        ctx = contextlib.nullcontext(client) if client is not None else dask_client(scheduler, workers)
        with ctx as cl:
            _submit_and_collect(cl, st, todo, cols, options, out_dir, progress)
    if compact_at_end and finished_ids(out_dir) >= {r.run_id for r in runs}:
        compact(out_dir)
    table = read_table(out_dir)
    return table[table["run_id"].isin({r.run_id for r in runs})].reset_index(drop=True)


def _submit_and_collect(client: Any, st: Study, todo: list[PlannedRun], cols: list[str], options: RunOptions,
                        out_dir: Path, progress: bool | None) -> None:
    from distributed import as_completed

    by_key = {}
    futures = []
    base = str(st.base_path)
    for r in todo:
        f = client.submit(execute_run, r.run_id, r.scenario_toml, base, options, key=f"cosim-study-{r.run_id}",
                          pure=False, retries=0)
        by_key[f.key] = r
        futures.append(f)
    bar = Progress(len(todo), f"study {st.name}", progress)
    failed = 0
    try:
        for fut in as_completed(futures):
            run = by_key[fut.key]
            try:
                row = fut.result()
            except Exception as exc:  # noqa: BLE001 -- a run's crash (or its worker's death) is its row
                row = _failed_row(run, exc)
            finally:
                fut.release()
            row.update(index=run.index, study=st.name, scenario_toml=run.scenario_toml, **run.factors)
            write_row(out_dir, row, cols)
            failed += row.get("status") != "ok"
            bar.update(failed)
    finally:
        bar.close()


def run_sequential(study: str | Path | Study, *, limit: int | None = None,
                   overrides: dict[str, Any] | None = None) -> pd.DataFrame:
    """The same runs one after another in this process, no Dask, nothing written (the benchmark's
    reference)."""
    st = study if isinstance(study, Study) else load_study(study)
    st, overrides = with_study_overrides(st, overrides)
    runs = spread(expand_runs(st, overrides=overrides), limit)
    o = st.spec.study
    options = RunOptions(mode=o.mode, tol=o.tol, transient=o.transient, diverge_above=o.diverge_above)
    rows = []
    for r in runs:
        row = execute_run(r.run_id, r.scenario_toml, str(st.base_path), options)
        rows.append({**row, "index": r.index, **r.factors})
    return pd.DataFrame(rows)


__all__ = ["Progress", "dask_client", "default_out", "run_sequential", "run_study"]
