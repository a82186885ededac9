"""The figure of docs/MANIPULATORS.md: containment error against communication delay (observer law).

Runs examples/paper_observer.toml in process with a ``delay`` manipulator of n macro steps on every
exchanged value (signal v, the whole run), for a few n, and plots the maximum over the last quarter
of the run of the worst follower's hull distance and of ||xi|| against the delay n h. Prints the figures as a table.

    python docs/make_delay_figure.py [--t-end 30] [--out docs/delay_containment.png]
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from cosim.analysis.containment import analyze
from cosim.inprocess import DivergenceError, run_inprocess
from cosim.scenario import load_scenario, parse_scenario

ROOT = Path(__file__).resolve().parents[1]
DELAYS = (0, 5, 10, 15, 20, 30, 40, 50, 100, 200, 500)  # macro steps (h = 1 ms)


def measure(base, n: int, t_end: float, out: Path) -> tuple[float, float]:
    """(worst follower's hull distance, ||xi||), maxima over the last quarter of a run of ``base`` with a delay
    of n macro steps on every exchanged value (inf, inf if the loop diverges). docs/MANIPULATORS.md quotes these
    (``tests/test_docs_figures.py`` recomputes the ones it quotes)."""
    text = base.source_text
    if n:
        text += f'\n[[manipulators]]\nkind = "delay"\nsignal = "v"\nn = {n}\n'
    s = parse_scenario(text, base.path).with_overrides(t_end=t_end)
    try:
        run_inprocess(s, out=out, progress=False)
    except DivergenceError:  # the loop blew up: no containment at all
        return math.inf, math.inf
    a = analyze(out, transient=0.75 * t_end)  # the last quarter: the steady state
    return a.containment["hull_distance_post_max"], a.containment["xi_norm_post_max"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--t-end", type=float, default=30.0, help="horizon of each run [s]")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "delay_containment.png")
    ap.add_argument("--logs", type=Path, default=None, help="directory for the runs' logs (default: not kept)")
    args = ap.parse_args()
    import tempfile

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    base = load_scenario(ROOT / "examples" / "paper_observer.toml")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        logs = args.logs or Path(tmp)
        logs.mkdir(parents=True, exist_ok=True)
        for n in DELAYS:
            rows.append((n, *measure(base, n, args.t_end, logs / f"delay_{n}.mcap")))
    h = base.h_ns * 1e-9
    print(f"observer law, delay of n steps on every v (h = {h:g} s), t_end = {args.t_end:g} s, "
          "maxima over the last quarter of the run")
    print(f"{'n':>5} {'delay [s]':>10} {'hull dist':>12} {'||xi||':>12}")
    for n, d, x in rows:
        print(f"{n:>5} {n * h:>10.3f} {d:>12.4g} {x:>12.4g}")
    big = 1e3
    fig, ax = plt.subplots(figsize=(5.5, 3.2), dpi=100)
    pos = [r for r in rows if r[0] > 0]
    dl = np.array([n * h * 1e3 for n, _, _ in pos])
    for k, label, color in ((1, "hull distance (worst follower)", "C0"), (2, "||xi||", "C1")):
        ax.loglog(dl, [min(r[k], big) for r in pos], "o-", color=color, label=label)
        zero = [r[k] for r in rows if r[0] == 0]
        if zero:
            ax.axhline(zero[0], color=color, lw=0.8, ls=":", label=f"{label.split(' (')[0]}, no delay")
    ax.axhline(0.05, color="grey", lw=0.8, ls="--", label="tol 0.05")
    ax.set_xlabel("delay of every exchanged value v [ms]")
    ax.set_ylabel("max over the last quarter")
    ax.set_title("observer law (Thm 4) under delay", fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
