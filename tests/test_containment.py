"""End to end, in one process: each law of the paper brings every follower of the paper's example into the
leaders' convex hull (Theorems 1-4 and the derived adaptive observer law), with a real MCAP log."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from controllers.hull import distance_to_hull
from controllers.advisor import advise_step
from cosim.build import build_design, build_graph
from cosim.inprocess import run_inprocess
from cosim.log import read_log
from cosim.scenario import load_scenario, parse_scenario

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def hull_distances(log_path: Path, followers: list[str], leaders: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """Distance of every follower's true state to the hull of the leaders' true states, per recorded step."""
    log = read_log(log_path)
    t, _ = log.signals(leaders[0], "x")
    V = np.stack([log.signals(j, "x")[1] for j in leaders], axis=1)  # (T, m, n)
    D = np.stack([distance_to_hull(log.signals(i, "x")[1], V) for i in followers], axis=1)
    return t * 1e-9, D


# law example, horizon [s], time after which the follower must stay inside the bound [s]
CASES = [  # horizons from measured 50 s runs: every law has settled by then
    ("paper_discontinuous.toml", 25.0, 20.0),
    ("paper_static.toml", 25.0, 15.0),
    ("paper_adaptive.toml", 25.0, 20.0),
    ("paper_observer.toml", 25.0, 18.0),
    ("paper_observer.toml:estimate", 25.0, 18.0),  # law.leader_feedback = "estimate"
    ("paper_observer_adaptive.toml", 25.0, 20.0),
]
# a practical tolerance on top of the theorem's (much looser) residual bound, from the same measurements
PRACTICAL = {"discontinuous": 1e-2, "static": 0.1, "adaptive": 0.05, "observer": 0.06, "observer_adaptive": 0.05}
# The observer law with leaders feeding back their state (law.leader_feedback = "state", the default since
# issue 12; the 0.06 above was measured with leaders feeding back their estimate, kept for that case): the
# leaders' inputs carry no observer transient, so gamma_7 is 4.71 instead of 8.74 and c2 = 1.05 max gamma_j
# halves (4.94 vs 9.17); the boundary-layer residual grows accordingly. Measured over 50 s: the largest
# post-transient hull distance is 0.0700 (follower 6; 0.0379 with "estimate"), steady from 18 s on.
PRACTICAL_STATE_LEADERS = {"observer": 0.08}


def theorem_bound(design: dict, kind: str) -> float:
    """The residual bound on ||xi|| that the law's theorem gives (xi_i bounds follower i's hull distance)."""
    bounds = design["bounds"]
    if kind == "static":
        return float(bounds["theorem2_D1"]["xi_norm"])
    if kind == "adaptive":
        return float(bounds["theorem3_D2"]["rigorous"]["xi_norm"])
    # Theorem 4 proves boundedness only; the design derives the asymptotic bound of the observer laws
    key = "asymptotic_xi_norm_static" if kind == "observer" else "asymptotic_xi_norm_adaptive"
    return float(bounds["theorem4"][key])


@pytest.mark.parametrize("example,t_end,t_settle", CASES, ids=[c[0] for c in CASES])
def test_every_law_reaches_the_hull(tmp_path: Path, example: str, t_end: float, t_settle: float) -> None:
    example, _, feedback = example.partition(":")
    s = load_scenario(EXAMPLES / example)
    if feedback:
        s = parse_scenario(s.source_text.replace(f'kind = "{s.spec.law.kind}"\n',
                                                 f'kind = "{s.spec.law.kind}"\nleader_feedback = "{feedback}"\n', 1),
                           s.path)
        assert s.spec.law.leader_feedback == feedback
    s = s.with_overrides(t_end=t_end)
    out = tmp_path / "run.mcap"
    result = run_inprocess(s, out=out, progress=False)
    t, D = hull_distances(out, s.followers, s.leaders)
    after = t >= t_settle
    worst = D[after].max(axis=0)
    kind = s.spec.law.kind
    if kind == "discontinuous":
        tol = 1e-2  # Theorem 1: asymptotic; sampled at h = 0.1 ms the chattering leaves a small residue
    else:
        design = build_design(s, build_graph(s)).to_dict()
        tol = theorem_bound(design, kind)
        assert np.isfinite(tol) and tol > 0
    assert np.all(worst <= tol), f"{kind}: post-transient hull distance {worst} exceeds the bound {tol}"
    practical = PRACTICAL_STATE_LEADERS.get(kind, PRACTICAL[kind]) if s.spec.law.leader_feedback == "state" \
        else PRACTICAL[kind]
    assert np.all(worst <= practical), f"{kind}: post-transient hull distance {worst}"
    # the summary agrees with the log
    last = D[-1]
    for i, name in enumerate(s.followers):
        assert abs(result.hull_distance_final[name] - last[i]) < 1e-12
    # adaptive gains stay bounded and were logged
    if kind in ("adaptive", "observer_adaptive"):
        log = read_log(out)
        for name in s.followers:
            _, d = log.signals(name, "d")
            assert np.all(np.isfinite(d)) and d.max() < 100.0 and d.min() > 0.0


def sign_changes_per_second(u: np.ndarray, t: np.ndarray) -> float:
    s = np.sign(u[:, 0])
    return float(np.count_nonzero(s[1:] * s[:-1] < 0) / (t[-1] - t[0]))


def test_continuous_laws_do_not_chatter(tmp_path: Path) -> None:
    """Remark 3: the boundary layer removes the chattering of the sign function (same h, same agents)."""
    rates = {}
    for example in ("paper_discontinuous.toml", "paper_static.toml"):
        s = load_scenario(EXAMPLES / example)
        text = s.source_text.replace("every = 10", "every = 1")
        s = parse_scenario(text, s.path).with_overrides(t_end=4.0, step=1e-4)
        out = tmp_path / f"{example}.mcap"
        run_inprocess(s, out=out, progress=False)
        log = read_log(out)
        per_agent = []
        for name in s.followers:
            t_ns, u = log.signals(name, "u")
            keep = t_ns >= 3e9  # after the first approach
            per_agent.append(sign_changes_per_second(u[keep], t_ns[keep] * 1e-9))
        rates[s.spec.law.kind] = per_agent
    assert min(rates["discontinuous"]) > 500.0, rates  # every follower switches every few steps
    assert max(rates["static"]) < 10.0, rates  # no faster than the leaders' signals



def test_paper_gains_given_by_hand(tmp_path: Path) -> None:
    """The paper's printed K and Gamma (Section 6), given in the scenario, also bring the followers in."""
    text = (EXAMPLES / "paper_adaptive.toml").read_text().replace(
        'K = "auto"', "K = [[-1.6203, -4.7567]]").replace(
        'Gamma = "auto"', "Gamma = [[2.6255, 7.7075], [7.7075, 22.6266]]")
    s = parse_scenario(text, EXAMPLES / "hand.toml")
    graph = build_graph(s)
    design = build_design(s, graph)
    assert np.allclose(design.K, [[-1.6203, -4.7567]])
    # the paper's K is twice the designed one, so its boundary-layer loop needs a smaller step
    advice = advise_step(design, graph, "adaptive", kappa=0.1, d0=1.0)
    h = float(f"{advice.h_faithful:.1e}")
    h = h if h <= advice.h_faithful else float(f"{advice.h_faithful * 0.9:.1e}")
    h_ns = round(h * 1e9)  # a horizon of whole steps near 20 s
    s = s.with_overrides(t_end=round(20e9 / h_ns) * h_ns / 1e9, step=h)
    out = tmp_path / "hand.mcap"
    run_inprocess(s, out=out, progress=False)
    t, D = hull_distances(out, s.followers, s.leaders)
    assert np.all(D[t >= 15.0] <= theorem_bound(design.to_dict(), "adaptive"))
    assert np.all(D[t >= 15.0] <= PRACTICAL["adaptive"]), D[t >= 15.0].max(axis=0)
