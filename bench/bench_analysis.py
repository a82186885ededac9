"""Benchmark of the log writer, the reader and ``cosim analyze`` (a script, not a test).

Writes a log like the paper's example at full resolution -- 50,000 steps x 8 agents (50 s at 1 ms),
every step, channels y, u, v, x for all agents and d for the 6 followers, plus /run/timing -- and times:

* the writer (messages/s, as a runner's recorder calls it),
* ``read_log`` (all channels decoded into numpy),
* ``analyze`` (read + containment error + hull distances + gains + bounds + timing); target < 5 s,
* ``frames.load`` and the figures (for information).

Usage: python bench/bench_analysis.py [--steps 50000] [--repeat 3] [--out FILE] [--plots]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


from cosim.analysis import analyze, load_run  # noqa: E402
from cosim.analysis.synthetic import synthetic_run  # noqa: E402
from cosim.log import RunLogWriter, read_log  # noqa: E402


def write(path: Path, steps: int) -> tuple[int, float]:
    run = synthetic_run(steps=steps, h_ns=1_000_000, decay=1.0, residual=1e-3)
    names, M = run.names, len(run.followers)
    # per-step rows prepared up front, as a runner holds its arrays
    X, U, D = run.X, run.U, run.D
    n = 0
    t0 = time.perf_counter()
    with RunLogWriter(path, run_meta={"run_id": "bench", "h_ns": run.h_ns, "steps": steps, "log_every": 1,
                                      "followers": ",".join(run.followers), "leaders": ",".join(run.leaders)},
                      scenario_text=run.scenario_text(1), design=run.design()) as w:
        ch = [(w.channel(a, "y"), w.channel(a, "u"), w.channel(a, "v"), w.channel(a, "x"),
               w.channel(a, "d") if i < M else None) for i, a in enumerate(names)]
        ws = w.write_sample
        for k in range(steps + 1):
            t_ns = k * run.h_ns
            for i, (cy, cu, cv, cx, cd) in enumerate(ch):
                x = X[k, i]
                ws(cy, t_ns, x)
                ws(cu, t_ns, U[k, i])
                ws(cv, t_ns, x)
                ws(cx, t_ns, x)
                if cd is not None:
                    ws(cd, t_ns, D[k, i])
            w.write_timing(t_ns, k, k * 1e-5, 1e-5, 0.0)
        n = (steps + 1) * (4 * len(names) + M + 1)
    return n, time.perf_counter() - t0


def median_time(fn, repeat: int) -> tuple[float, list[float], object]:
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), times, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=50_000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--out", type=Path, default=None, help="keep the log here (default: a temporary file)")
    ap.add_argument("--plots", action="store_true", help="also time the figures and the HTML report")
    args = ap.parse_args()
    tmp = tempfile.TemporaryDirectory()
    path = args.out or Path(tmp.name) / "bench.mcap"

    n, tw = write(path, args.steps)
    size = path.stat().st_size
    print(f"log: {args.steps} steps x 8 agents, {n:,} messages, {size / 1e6:.1f} MB ({size / n:.1f} B/message)")
    print(f"write:    {tw:6.2f} s  = {n / tw:,.0f} messages/s")

    tr, trs, log = median_time(lambda: read_log(path), args.repeat)
    print(f"read_log: {tr:6.2f} s  = {n / tr:,.0f} messages/s   (runs {', '.join(f'{x:.2f}' for x in trs)})")

    ta, tas, a = median_time(lambda: analyze(path), args.repeat)
    print(f"analyze:  {ta:6.2f} s  (read + analysis; runs {', '.join(f'{x:.2f}' for x in tas)})  "
          f"target < 5 s: {'OK' if ta < 5 else 'MISSED'}")
    t0 = time.perf_counter()
    analyze(log)
    print(f"  of which the analysis proper (log in memory): {time.perf_counter() - t0:.2f} s")
    print(f"  ||xi|| final {a.containment['xi_norm_final']:.3e}, worst hull distance post-transient "
          f"{a.containment['hull_distance_post_max']:.3e}")

    from cosim.analysis import frames

    tf, _, dfs = median_time(lambda: frames.load(log), args.repeat)
    print(f"frames.load (log in memory): {tf:.2f} s  ({', '.join(f'{k}{v.shape}' for k, v in dfs.items())})")

    if args.plots:
        from cosim.analysis.plots import make_figures, render_png
        from cosim.analysis.report import render_html

        run = load_run(log)
        t0 = time.perf_counter()
        pngs = render_png(make_figures(run, a))
        tp = time.perf_counter() - t0
        t0 = time.perf_counter()
        render_html(run, a, pngs)
        print(f"figures: {tp:.2f} s ({len(pngs)} PNG), HTML: {time.perf_counter() - t0:.2f} s")
    tmp.cleanup()


if __name__ == "__main__":
    main()
