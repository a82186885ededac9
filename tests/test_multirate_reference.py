"""A multi-rate run of the static law (eq. (ssc), Theorem 2) against an independent implementation of the
same sampled system, written here in numpy with explicit per-agent sample times (docs/SCENARIO.md,
Multi-rate agents):

* agent i's controller samples at the times t = (m_i + j n_i) h, j = 0, 1, ... (period n_i, phase m_i);
* at its sample time it sends v_i = x_i (state feedback) and computes u_i from x_i and the values v_j its
  in-neighbours sent last (a leader: u_j = K_j x_j + w_j(t)); before its first sample u_i = 0 and v_i = x_i(0);
* every plant steps at the base step h with its input held: x(t + h) = e^{A h} x(t) + int_0^h e^{A s} ds B u.

Nothing of cosim's stepping is used: only the designed gains K, c1, c2 and the graph's weights are read
from cosim (the design is not what this test checks). Tolerance: 1e-10 absolute over 3 s (3000 steps),
round-off only -- the two compute the same arithmetic in different orders (numpy matrix products here,
Python float kernels in cosim); measured 7e-13.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.linalg import expm

ROOT = Path(__file__).resolve().parents[1]
PERIODS = {"1": (1, 0), "2": (2, 1), "3": (10, 0), "4": (3, 2), "5": (1, 0), "6": (5, 4), "7": (5, 0), "8": (4, 3)}
T_END = 3.0  # 3000 steps: a multiple of every period above
TOL = 1e-10


def _scenario_text() -> str:
    text = (ROOT / "examples" / "paper_static.toml").read_text()
    text = text.replace("t_end = 50.0", f"t_end = {T_END}").replace("every = 10", "every = 1")
    # the per-agent advisor refuses follower 3 at 10 ms (the lifted network chatters): the comparison runs anyway
    text = text.replace("[law]\n", '[law]\nstep_check = "warn"\n', 1)
    for name, (per, ph) in PERIODS.items():
        text = text.replace(f'name = "{name}"', f'name = "{name}"\nperiod = {per}\nphase = {ph}', 1)
    return text


def _reference(s, design, graph) -> dict[str, dict[str, np.ndarray]]:
    """x, u, v of every agent at every base step 0..N, by the numpy implementation of the module docstring."""
    A, B = np.array(s.spec.model.A, float), np.array(s.spec.model.B, float)
    n, p = B.shape
    h = s.h_ns * 1e-9
    Z = np.zeros((n + p, n + p))
    Z[:n, :n], Z[:n, n:] = A, B
    E = expm(Z * h)
    Phi, Gam = E[:n, :n], E[:n, n:]
    K, c1, c2, kappa = np.array(design.K), design.c1, design.c2, s.spec.law.kappa
    N = s.steps
    names = s.agent_names
    samples = {i: set(range(PERIODS[i][1], N + 1, PERIODS[i][0])) for i in names}  # explicit sample steps
    x = {i: np.array(s.agent(i).x0, float) for i in names}
    v = {i: x[i].copy() for i in names}  # before i's first sample: its initial measurement
    u = {i: np.zeros(p) for i in names}  # before i's first sample: no input
    out = {i: {"x": np.zeros((N + 1, n)), "u": np.zeros((N + 1, p)), "v": np.zeros((N + 1, n))} for i in names}
    for k in range(N + 1):
        t = k * h
        acting = [i for i in names if k in samples[i]]
        for i in acting:
            v[i] = x[i].copy()
        for i in acting:
            if i in s.leaders:
                a = s.agent(i)
                w = sum((term.amplitude * (np.sin if term.kind == "sin" else np.cos)(term.omega * t + term.phase)
                         for term in a.input), np.zeros(p))
                u[i] = np.array(a.K, float) @ x[i] + w
            else:
                e = sum((a_ij * (x[i] - v[j]) for j, a_ij in graph.in_neighbors(i)), np.zeros(n))
                wv = K @ e
                u[i] = (c1 + c2 / max(np.linalg.norm(wv), kappa)) * wv
        for i in names:
            out[i]["x"][k], out[i]["u"][k], out[i]["v"][k] = x[i], u[i], v[i]
            x[i] = Phi @ x[i] + Gam @ u[i]
    return out


def test_multirate_static_law_equals_the_numpy_sampled_system(tmp_path):
    from cosim.build import build_design, build_graph
    from cosim.inprocess import run_inprocess
    from cosim.log import read_log
    from cosim.scenario import parse_scenario

    s = parse_scenario(_scenario_text(), ROOT / "examples" / "paper_static.toml")
    assert {i: (s.period_of(i), s.phase_of(i)) for i in s.agent_names} == PERIODS
    run_inprocess(s, out=tmp_path / "mr.mcap", progress=False)
    log = read_log(tmp_path / "mr.mcap")
    graph = build_graph(s)
    ref = _reference(s, build_design(s, graph), graph)
    worst = 0.0
    for i in s.agent_names:
        for sig in ("x", "u", "v"):
            t_ns, val = log.signals(i, sig)
            assert np.array_equal(t_ns, np.arange(s.steps + 1) * s.h_ns), (i, sig)
            err = float(np.abs(val - ref[i][sig]).max())
            worst = max(worst, err)
            assert err <= TOL, (i, sig, err)
    # the multi-rate system is not the single-rate one: the slow agents' holds show in the states
    assert np.abs(ref["3"]["u"][1:10] - ref["3"]["u"][0]).max() == 0.0
    print(f"largest |cosim - numpy reference| over x, u, v: {worst:.3g}")
