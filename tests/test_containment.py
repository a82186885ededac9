"""End to end, in one process: each law of the paper brings every follower of the paper's example into the
leaders' convex hull (Theorems 1-4 and the derived adaptive observer law), with a real MCAP log."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from controllers.hull import distance_to_hull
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
CASES = [
    ("paper_discontinuous.toml", 12.0, 8.0),
    ("paper_static.toml", 20.0, 12.0),
    ("paper_adaptive.toml", 20.0, 12.0),
    ("paper_observer.toml", 20.0, 12.0),
    ("paper_observer_adaptive.toml", 20.0, 12.0),
]


def theorem_bound(design: dict, kind: str) -> float:
    """The residual bound on ||xi|| that the law's theorem gives (xi_i bounds follower i's hull distance)."""
    bounds = design["bounds"]
    key = {"static": "theorem2", "adaptive": "theorem3", "observer": "theorem4",
           "observer_adaptive": "observer_adaptive"}[kind]
    return float(bounds[key]["xi_norm"])


@pytest.mark.parametrize("example,t_end,t_settle", CASES, ids=[c[0] for c in CASES])
def test_every_law_reaches_the_hull(tmp_path: Path, example: str, t_end: float, t_settle: float) -> None:
    s = load_scenario(EXAMPLES / example).with_overrides(t_end=t_end)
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
    assert np.all(worst <= tol), f"{kind}: post-transient hull distance {worst} exceeds {tol}"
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
        s = load_scenario(EXAMPLES / example).with_overrides(t_end=10.0, step=1e-4)
        text = s.source_text.replace("every = 10", "every = 1")
        s = parse_scenario(text, s.path).with_overrides(t_end=10.0, step=1e-4)
        out = tmp_path / f"{example}.mcap"
        run_inprocess(s, out=out, progress=False)
        log = read_log(out)
        per_agent = []
        for name in s.followers:
            t_ns, u = log.signals(name, "u")
            keep = t_ns >= 5e9  # after the transient
            per_agent.append(sign_changes_per_second(u[keep], t_ns[keep] * 1e-9))
        rates[s.spec.law.kind] = max(per_agent)
    assert rates["discontinuous"] > 500.0, rates  # switches every few steps
    assert rates["static"] < 10.0, rates  # only as fast as the leaders' signals
    assert rates["discontinuous"] > 100 * rates["static"]
