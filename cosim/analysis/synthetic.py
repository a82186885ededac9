"""Synthetic but physically meaningful run logs, for tests and benchmarks of the analysis.

The paper's graph (PAPER_NOTES, the example: followers 1..6 on a ring, leaders 7 -> 1, 7 -> 2, 8 -> 4; with
``leaders=3`` a third leader 9 -> 5 is added). Leaders move on known circles; every follower
converges exponentially to its Lemma 1 target ``sum_j W_ij x_j(t)`` (``W = -L1^{-1} L2``) plus a
small bounded residual, so the containment error is known in closed form:

    xi_i(t) = exp(-decay t) (x_i(0) - (W x_l(0))_i) + residual [sin(3t + i), cos(2t + i)]

and the adaptive gains rise as ``d_i(t) = 1 + g_i (1 - exp(-t / 2))``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cosim.lockstep.rules import recorded_steps
from cosim.log import RunLogWriter

__all__ = ["SyntheticRun", "synthetic_run", "write_synthetic_log"]

_X0 = {
    "1": [-1.247052, -1.914195], "2": [1.550313, 0.493555], "3": [1.345416, 1.374016],
    "4": [1.308383, 1.039074], "5": [-1.966373, 0.699818], "6": [-1.849346, -1.916409],
    "7": [-1.955663, 0.182236], "8": [1.898056, 0.047915], "9": [0.2, 1.8],
}
_RING = [("1", "2"), ("2", "3"), ("3", "4"), ("4", "5"), ("5", "6"), ("6", "1")]


@dataclass
class SyntheticRun:
    followers: list[str]
    leaders: list[str]
    edges: list[tuple[str, str]]
    W: np.ndarray  # (M, N-M)
    t_ns: np.ndarray  # (T,)
    X: np.ndarray  # (T, N, 2)
    U: np.ndarray  # (T, N, 1)
    D: np.ndarray  # (T, M)
    xi: np.ndarray  # (T, M, 2), exact
    h_ns: int

    @property
    def names(self) -> list[str]:
        return self.followers + self.leaders

    def scenario_text(self, every: int = 1) -> str:
        h = self.h_ns * 1e-9
        t_end = (self.t_ns.size - 1) * h
        lines = [
            "# synthetic run (cosim.analysis.synthetic)",
            "[run]", 'name = "synthetic"', f"step = {h!r}", f"t_end = {t_end!r}", "",
            "[log]", f"every = {every}", "",
            "[model]", "A = [[0.0, 1.0], [-1.0, 1.0]]", "B = [[0.0], [1.0]]", "",
            "[law]", 'kind = "adaptive"', "kappa = 0.1", "phi = 0.005", "tau = 5.0", "d0 = 1.0", "",
            "[graph]",
            "undirected = [" + ", ".join(f"[{a}, {b}]" for a, b in _RING) + "]",
            "edges = [" + ", ".join(f"[{a}, {b}]" for a, b in self.edges if a in self.leaders) + "]",
            "",
        ]
        for name in self.names:
            lines += ["[[agents]]", f'name = "{name}"']
            if name in self.leaders:
                lines += ['role = "leader"', "K = [[0.0, -2.0]]",
                          'input = [{ kind = "sin", amplitude = 1.0, omega = 1.0 }]']
            lines += [f"x0 = {list(map(float, _X0[name]))}", ""]
        return "\n".join(lines)

    def design(self) -> dict:
        """A design dict in the format of ``controllers.design.Design.to_dict()`` (the keys the
        analysis reads; the numbers of the paper's example)."""
        M = len(self.followers)
        return {
            "version": 1,
            "law_kind": "adaptive",
            "K": [[-1.6203, -4.7567]],
            "Gamma": [[2.6255, 7.7075], [7.7075, 22.6266]],
            "alpha": 0.9,
            "lambda_min_L1": 0.2,
            "hull_weights": self.W.tolist(),
            "followers": self.followers,
            "leaders": self.leaders,
            "kappa": 0.1,
            "phi": {f: 0.005 for f in self.followers},
            "tau": {f: 5.0 for f in self.followers},
            "bounds": {
                "note": "synthetic",
                "lambda_max_P": 1.5,
                "gamma_max": 4.5,
                "theorem1": {"xi_norm": 0.0, "formula": "xi -> 0"},
                "theorem2_D1": {"radius_sq": 4.0, "xi_norm": 2.0, "rate": 0.9, "formula": "eq. (d)"},
                "theorem3_D2": {
                    "beta": 5.0, "rho": 0.025,
                    "paper": {"radius_sq": 9.0, "xi_norm": 3.0, "rate": 0.025},
                    "rigorous": {"radius_sq": 16.0, "xi_norm": 4.0, "rate": 0.025},
                },
                "theorem4": {"xi_norm": None, "asymptotic_xi_norm_static": 2.0, "asymptotic_xi_norm_adaptive": 4.0},
                "applies": "theorem3_D2",
                "d0": {f: 1.0 for f in self.followers},
            },
            "notes": [f"synthetic design for {M} followers"],
        }


def synthetic_run(
    steps: int = 5000,
    h_ns: int = 1_000_000,
    *,
    leaders: int = 2,
    decay: float = 1.0,
    residual: float = 1e-3,
) -> SyntheticRun:
    """Arrays of a synthetic run of ``steps`` macro steps (``steps + 1`` samples, t_k = k h)."""
    from controllers.graph import ContainmentGraph

    followers = ["1", "2", "3", "4", "5", "6"]
    lead = ["7", "8", "9"][:leaders]
    edges = _RING + [(b, a) for a, b in _RING] + [("7", "1"), ("7", "2"), ("8", "4"), ("9", "5")]
    edges = [e for e in edges if e[0] in followers + lead]
    g = ContainmentGraph(followers, lead, edges)
    W = g.hull_weights
    t_ns = np.arange(steps + 1, dtype=np.int64) * h_ns
    t = t_ns * 1e-9
    Xl = np.empty((t.size, len(lead), 2))
    for j, name in enumerate(lead):
        c = np.asarray(_X0[name]) * 0.6
        r, w, ph = 0.5 + 0.2 * j, 1.0 + 0.5 * j, 0.7 * j
        Xl[:, j, 0] = c[0] + r * np.cos(w * t + ph)
        Xl[:, j, 1] = c[1] - r * np.sin(w * t + ph)
    target = np.einsum("ij,tjn->tin", W, Xl)
    xf0 = np.array([_X0[f] for f in followers])
    idx = np.arange(len(followers))[None, :]
    res = residual * np.stack([np.sin(3 * t[:, None] + idx), np.cos(2 * t[:, None] + idx)], axis=2)
    xi = np.exp(-decay * t)[:, None, None] * (xf0 - target[0])[None] + res
    Xf = target + xi
    X = np.concatenate([Xf, Xl], axis=1)
    U = np.gradient(X[:, :, 1], t, axis=0)[:, :, None] if t.size > 1 else np.zeros(X.shape[:2] + (1,))
    gi = 0.5 + 0.25 * np.arange(len(followers))
    D = 1.0 + gi[None, :] * (1.0 - np.exp(-t / 2.0))[:, None]
    return SyntheticRun(followers, lead, edges, W, t_ns, X, U, D, xi, h_ns)


def write_synthetic_log(
    path: str | Path,
    run: SyntheticRun | None = None,
    *,
    every: int = 1,
    perturb: Callable[[str, str, int, np.ndarray], np.ndarray] | None = None,
    chunk_size: int = 1024 * 1024,
    timing: bool = True,
    **kw,
) -> SyntheticRun:
    """Write ``run`` (default ``synthetic_run(**kw)``) as a cosim log: channels y, u, v, x (all
    agents) and d (followers), ``/run/timing`` (three overruns), a warning and a stop event.

    ``perturb(agent, signal, k, value) -> value`` modifies what is written (to inject differences).
    """
    run = run or synthetic_run(**kw)
    names = run.names
    steps = run.t_ns.size - 1
    meta = {
        "run_id": "synthetic", "name": "synthetic", "mode": "synthetic", "law": "adaptive",
        "h_ns": run.h_ns, "steps": steps, "t_end": repr(steps * run.h_ns * 1e-9), "log_every": every,
        "followers": ",".join(run.followers), "leaders": ",".join(run.leaders),
    }
    with RunLogWriter(path, run_meta=meta, scenario_text=run.scenario_text(every), design=run.design(),
                      chunk_size=chunk_size) as w:
        ch = {(a, s): w.channel(a, s) for a in names for s in ("y", "u", "v", "x")}
        ch.update({(f, "d"): w.channel(f, "d") for f in run.followers})
        w.event(0, "warning", "synthetic data")
        ws = w.write_sample
        overrun = {steps // 4, steps // 2, (3 * steps) // 4}
        for k in recorded_steps(every, steps):
            t_ns = int(run.t_ns[k])
            for i, a in enumerate(names):
                x = run.X[k, i]
                u = run.U[k, i]
                vals = {"y": x, "u": u, "v": x, "x": x}
                if i < len(run.followers):
                    vals["d"] = run.D[k, i : i + 1]
                for s, v in vals.items():
                    if perturb is not None:
                        v = perturb(a, s, k, v)
                    ws(ch[a, s], t_ns, v)
            if timing:
                late = 2e-4 if k in overrun else 0.0
                w.write_timing(t_ns, k, wall=k * 2e-5, compute=1e-5 + 1e-6 * (k % 7), lateness=late)
        w.event(int(run.t_ns[-1]), "stop", "horizon reached", reason="t_end")
        w.set_summary({"status": "completed", "steps": str(steps)})
    return run
