"""Study speed: ``examples/studies/monte_carlo.toml`` on the default LocalCluster (one worker process
per core) against the same runs one after another in one process (prints figures, asserts nothing).

    python bench/bench_study.py [--limit 100] [--t-end 30] [--repeats 1] [--workers N]

Both sides run the same :func:`cosim.study.execute.execute_run` on the same runs (design, run, log,
analysis). The parallel side includes the cluster's start-up and the workers' first imports, and
writes the Parquet table; the sequential side runs in an already warm process. Speed-up =
sequential wall time / parallel wall time; on 2 cores the ideal is 2. With ``--repeats`` > 1 the
two sides alternate and medians are printed.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

STUDY = Path(__file__).resolve().parents[1] / "examples" / "studies" / "monte_carlo.toml"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--limit", type=int, default=None, help="runs (spread over the study; default all 100)")
    ap.add_argument("--t-end", type=float, default=None, help="horizon of every run (default the study's 30 s)")
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--workers", type=int, default=None, help="LocalCluster workers (default one per core)")
    args = ap.parse_args()

    from cosim.study import load_study, run_sequential, run_study

    study = load_study(STUDY)
    overrides = {"run.t_end": args.t_end} if args.t_end else None
    # warm this process (imports, first LMI solve) so the sequential side is not charged for them
    run_sequential(study, limit=1, overrides={"run.t_end": 0.05})
    seq, par, rows = [], [], 0
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        ts = run_sequential(study, limit=args.limit, overrides=overrides)
        seq.append(time.perf_counter() - t0)
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            tp = run_study(study, Path(tmp) / "mc", workers=args.workers, limit=args.limit, overrides=overrides,
                           progress=False)
            par.append(time.perf_counter() - t0)
            assert (Path(tmp) / "mc" / "results.parquet").is_file()
        rows = len(tp)
        same = (ts["xi_final"].to_numpy() == tp["xi_final"].to_numpy()).all()
    n_workers = args.workers or os.cpu_count()
    s, p = statistics.median(seq), statistics.median(par)
    busy = tp["wall_s"].sum()
    print(f"monte_carlo: {rows} runs, t_end {args.t_end or study.spec.overrides.get('run.t_end')} s, "
          f"{n_workers} workers, {os.cpu_count()} cores; load average {os.getloadavg()[0]:.2f}")
    print(f"sequential (one process):   {s:8.2f} s  ({s / rows:.3f} s/run)")
    print(f"LocalCluster (Dask):        {p:8.2f} s  ({p / rows:.3f} s/run, incl. cluster start-up)")
    print(f"speed-up sequential/parallel: {s / p:.2f}x (ideal {n_workers}x); "
          f"worker busy time / wall = {busy / p:.2f} cores in use on average")
    print(f"same results (final ||xi|| of every run, bitwise): {'yes' if same else 'NO'}")


if __name__ == "__main__":
    main()
