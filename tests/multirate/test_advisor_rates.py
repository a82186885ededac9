"""The per-agent macro-step advisor (controllers/advisor_rates.py): each agent at its own sampling step."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from controllers.advisor import advise_step, sampled_spectral_radius
from controllers.advisor_rates import acts, advise_per_agent, check_per_agent, multirate_spectral_radius

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module", params=["paper_static.toml", "paper_observer.toml"])
def paper(request):
    from cosim.build import build_design, build_graph
    from cosim.scenario import load_scenario

    s = load_scenario(ROOT / "examples" / request.param)
    return s, build_design(s), build_graph(s)


def _periods(s, slow: int, leaders: int = 5) -> dict[str, tuple[int, int]]:
    per = {a: (leaders, 0) if a in s.leaders else (1, 0) for a in s.agent_names}
    per["6"] = (slow, 0)
    return per


def test_acts_is_the_lockstep_rule():
    from cosim.lockstep.rules import controller_acts

    assert [k for k in range(12) if acts(k, 5, 2)] == [2, 7]
    assert [k for k in range(4) if acts(k, 1, 0)] == [0, 1, 2, 3]
    for period in (1, 2, 3, 5, 10):
        for phase in range(period):
            assert [acts(k, period, phase) for k in range(60)] == [controller_acts(k, period, phase)
                                                                 for k in range(60)]


@pytest.mark.parametrize("h", [1e-3, 4e-3])
def test_lifted_network_with_every_period_1_is_the_single_rate_network(paper, h):
    s, d, g = paper
    base = advise_step(d, g, s.spec.law.kind, kappa=s.spec.law.kappa)
    G = np.asarray(base.details["layer_gain"])
    single = sampled_spectral_radius(s.spec.law.kind, d, g, G, h)
    assert multirate_spectral_radius(d, g, G, h, {}, s.spec.law.kind) == pytest.approx(single, rel=1e-9)


def test_the_slow_follower_limits_the_step_and_is_named(paper):
    s, d, g = paper
    h = s.spec.run.step
    adv = advise_per_agent(d, g, h, _periods(s, 10), s.spec.law.kind, kappa=s.spec.law.kappa)
    assert adv.limiting == "6"
    six = adv.agents["6"]
    assert six.period == 10 and six.step_s == pytest.approx(10 * h)
    # its own sampling step is judged: the same loop gain as at period 1, a ratio 10x larger
    one = advise_per_agent(d, g, h, _periods(s, 1), s.spec.law.kind, kappa=s.spec.law.kappa).agents["6"]
    assert six.loop_gain == pytest.approx(one.loop_gain) and six.ratio == pytest.approx(10 * one.ratio)
    assert six.max_period == math.floor(six.h_faithful / h * (1 + 1e-9))
    level, msg = check_per_agent(adv)
    # period 10 (10 ms) exceeds 2 / g_6: the lifted network is unstable, the advisor refuses and says who
    assert level == "refuse" and adv.rho_multirate > 1.0
    assert "follower 6 at period 10" in msg and "common rate" in msg
    assert "7: 0.005 s" in msg  # the leaders' held exchanged states are stated
    q = adv.details["max_stable_period"]["6"]
    assert 1 <= q < 10 and f"stable with follower 6 at periods up to {q}" in msg


def test_periods_within_the_faithful_step_are_ok_and_between_warn(paper):
    s, d, g = paper
    h = s.spec.run.step
    kw = {"kappa": s.spec.law.kappa}
    ok = advise_per_agent(d, g, h, _periods(s, 2), s.spec.law.kind, **kw)
    assert check_per_agent(ok)[0] == "ok" and ok.rho_multirate < 1.0
    mid = advise_per_agent(d, g, h, _periods(s, ok.agents["6"].max_period + 1), s.spec.law.kind, **kw)
    level, msg = check_per_agent(mid)
    if mid.rho_multirate < 1.0:
        assert level == "warn" and "follower 6" in msg and "above its faithful step" in msg
    else:
        assert level == "refuse"


def test_a_slower_follower_elsewhere_changes_the_limiting_agent(paper):
    s, d, g = paper
    per = _periods(s, 2)
    per["3"] = (3, 1)
    adv = advise_per_agent(d, g, s.spec.run.step, per, s.spec.law.kind, kappa=s.spec.law.kappa)
    # follower 3 (in-degree 2, like 6) at period 3 has the larger n_i h g_i
    assert adv.limiting == "3"
    assert adv.agents["3"].phase == 1


def test_largest_stable_period_is_where_the_lifted_radius_crosses_1(paper):
    from controllers.advisor_rates import largest_stable_period

    s, d, g = paper
    h = s.spec.run.step
    base = advise_step(d, g, s.spec.law.kind, kappa=s.spec.law.kappa)
    G = np.asarray(base.details["layer_gain"])
    per = _periods(s, 1)
    q = largest_stable_period(d, g, G, h, per, "6", s.spec.law.kind)
    assert q is not None and q >= 1
    rho = {n: multirate_spectral_radius(d, g, G, h, {**per, "6": (n, 0)}, s.spec.law.kind) for n in (q, q + 1)}
    assert rho[q] < 1.0 <= rho[q + 1]
    # stable beyond the faithful period: faithful (g h <= 1) is half the first-order stability limit
    adv = advise_per_agent(d, g, h, per, s.spec.law.kind, kappa=s.spec.law.kappa)
    assert adv.agents["6"].max_period <= q <= 2 * adv.agents["6"].max_period + 2
