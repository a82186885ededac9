"""The zero-order-hold lockstep runner converges to the continuous-time closed loop at first order.

The continuous reference integrates x_i' = A x_i + B u_i(x) with scipy's DOP853 at tight tolerances,
where u_i is computed by the *same* law objects the runner uses (the static law (ssc) has no internal
state, so its command is the whole law). Halving h must roughly halve the error at the horizon.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp

from cosim.build import build_design, build_graph, build_laws
from cosim.inprocess import run_inprocess
from cosim.scenario import load_scenario

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
T = 2.0


def continuous_reference(s) -> dict[str, np.ndarray]:
    graph = build_graph(s)
    laws = build_laws(s, build_design(s, graph), graph)
    names = s.agent_names
    idx = {n: i for i, n in enumerate(names)}
    m = s.model_matrices()
    A, B = m["A"], m["B"]
    n = A.shape[0]
    nbrs = {name: np.array([idx[j] for j in laws[name].neighbors], dtype=int) for name in names}

    def f(t: float, X: np.ndarray) -> np.ndarray:
        Xs = X.reshape(len(names), n)
        dX = np.empty_like(Xs)
        for name in names:
            i = idx[name]
            u = laws[name].command(t, Xs[i], Xs[nbrs[name]])
            dX[i] = A @ Xs[i] + B @ u
        return dX.ravel()

    X0 = np.concatenate([np.asarray(s.agent(name).x0, dtype=float) for name in names])
    sol = solve_ivp(f, (0.0, T), X0, method="DOP853", rtol=1e-11, atol=1e-12)
    assert sol.success, sol.message
    XT = sol.y[:, -1].reshape(len(names), n)
    return {name: XT[idx[name]] for name in names}


def runner_error(s, h: float, ref: dict[str, np.ndarray]) -> float:
    r = run_inprocess(s.with_overrides(t_end=T, step=h), out=None, progress=False)
    return max(float(np.linalg.norm(np.asarray(r.final[name]["x"]) - ref[name])) for name in ref)


def test_zoh_runner_converges_at_first_order() -> None:
    s = load_scenario(EXAMPLES / "paper_static.toml").with_overrides(t_end=T)
    ref = continuous_reference(s)
    e1 = runner_error(s, 2e-4, ref)
    e2 = runner_error(s, 1e-4, ref)
    assert e1 < 5e-2, e1  # close to the continuous loop at all
    order = np.log2(e1 / e2)
    assert 0.8 < order < 1.25, f"observed order {order:.3f} (errors {e1:.3e}, {e2:.3e})"
