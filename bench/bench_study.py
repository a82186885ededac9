"""Study speed: ``examples/studies/monte_carlo.toml`` on the default LocalCluster (one worker process
per core) against the same runs one after another in one process (prints figures, asserts nothing).

    python bench/bench_study.py [--limit 100] [--t-end 30] [--repeats 1] [--workers N]

Both sides run the same :func:`cosim.study.execute.execute_run` on the same runs (design, run, log,
analysis); the sequential side in this process (warm, one BLAS thread like a Dask worker), the
parallel side on a warm LocalCluster, writing the Parquet table. The cluster's start-up and the
workers' first imports are printed apart and counted in a second speed-up figure. Speed-up =
sequential wall time / parallel wall time; on 2 cores the ideal is 2. With ``--repeats`` > 1 the
two sides alternate and medians are printed.
"""

from __future__ import annotations

import os

# Dask's worker processes run numpy with one BLAS/OpenMP thread (distributed's pre-spawn environment);
# the sequential side gets the same, or on a loaded machine its thread contention would flatter Dask
for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import statistics  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

STUDY = Path(__file__).resolve().parents[1] / "examples" / "studies" / "monte_carlo.toml"


def _warm() -> None:
    """Imports and a first LMI solve, in whichever process runs this (the driver or a worker)."""
    from cosim.study import load_study, run_sequential

    run_sequential(load_study(STUDY), limit=1, overrides={"run.t_end": 0.05})


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--limit", type=int, default=None, help="runs (spread over the study; default all 100)")
    ap.add_argument("--t-end", type=float, default=None, help="horizon of every run (default the study's 30 s)")
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--workers", type=int, default=None, help="LocalCluster workers (default one per core)")
    args = ap.parse_args()

    from cosim.study import dask_client, load_study, run_sequential, run_study

    study = load_study(STUDY)
    overrides = {"run.t_end": args.t_end} if args.t_end else None
    _warm()  # the sequential side is not charged for imports and the first solve; nor is the warm cluster
    seq, par, rows, same = [], [], 0, True
    t0 = time.perf_counter()
    with dask_client(workers=args.workers) as client:
        started = time.perf_counter() - t0
        client.run(_warm)
        warmed = time.perf_counter() - t0
        n_workers = len(client.scheduler_info()["workers"])
        for _ in range(args.repeats):  # interleaved, so drift on a shared machine hits both sides alike
            t0 = time.perf_counter()
            ts = run_sequential(study, limit=args.limit, overrides=overrides)
            seq.append(time.perf_counter() - t0)
            with tempfile.TemporaryDirectory() as tmp:
                t0 = time.perf_counter()
                tp = run_study(study, Path(tmp) / "mc", client=client, limit=args.limit, overrides=overrides,
                               progress=False)
                par.append(time.perf_counter() - t0)
                assert (Path(tmp) / "mc" / "results.parquet").is_file()
            rows = len(tp)
            same = same and bool((ts["xi_final"].to_numpy() == tp["xi_final"].to_numpy()).all())
    s, p = statistics.median(seq), statistics.median(par)
    cpu = tp["cpu_s"].sum()
    print(f"monte_carlo: {rows} runs, t_end {args.t_end or study.spec.overrides.get('run.t_end')} s, "
          f"{n_workers} workers, {os.cpu_count()} cores, {args.repeats} repeat(s); load average "
          f"{os.getloadavg()[0]:.2f}")
    print(f"LocalCluster start-up:      {started:8.2f} s  (+ {warmed - started:.2f} s workers' first imports)")
    print(f"sequential (one process):   {s:8.2f} s  ({s / rows:.3f} s/run)")
    print(f"LocalCluster (Dask):        {p:8.2f} s  ({p / rows:.3f} s/run, warm cluster, Parquet rows written)")
    print(f"speed-up sequential/parallel: {s / p:.2f}x warm (ideal {n_workers}x), {s / (p + warmed):.2f}x "
          f"counting the cluster's start-up; the runs' CPU time / wall = {cpu / p:.2f} cores in use on average")
    print(f"same results (final ||xi|| of every run, bitwise): {'yes' if same else 'NO'}")


if __name__ == "__main__":
    main()
