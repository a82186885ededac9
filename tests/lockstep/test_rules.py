"""The lockstep's rule book (cosim.lockstep.rules): each rule against its definition, by brute force."""

from __future__ import annotations

import pytest

from controllers.registry import LAW_KINDS
from cosim.lockstep import rules as R


@pytest.mark.parametrize("every, steps", [(1, 0), (1, 5), (3, 10), (4, 12), (7, 3), (10, 1000), (1000, 999)])
def test_recorded_steps_follow_the_rule(every, steps):
    brute = [k for k in range(steps + 1) if k % every == 0 or k == steps]
    assert [k for k in range(steps + 1) if R.is_recorded(k, every, steps)] == brute
    assert R.recorded_steps(every, steps) == brute
    for first in range(0, steps + 1, max(1, steps // 7)):
        for last in (first, first + every, steps):
            assert R.recorded_steps(every, steps, first, last) == [k for k in brute if first <= k <= last]
    # next_recorded walks the same list
    walk, k = [0], 0
    while (k := R.next_recorded(k, every, steps)) <= steps:
        walk.append(k)
    assert walk == brute


@pytest.mark.parametrize("ack_every, steps", [(1, 4), (2, 9), (4, 8), (4, 10), (16, 5)])
def test_ack_cadence(ack_every, steps):
    brute = [k for k in range(steps + 1) if (k + 1) % ack_every == 0 or k == steps]
    assert [k for k in range(steps + 1) if R.ack_due(k, ack_every, steps)] == brute
    walk, prev = [], -1
    while prev < steps:
        prev = R.next_ack(prev, ack_every, steps)
        walk.append(prev)
    assert walk == brute


def test_controller_acts():
    assert all(R.controller_acts(k) for k in range(50))  # single rate: every step
    assert [k for k in range(20) if R.controller_acts(k, 4)] == [0, 4, 8, 12, 16]
    assert [k for k in range(20) if R.controller_acts(k, 5, 2)] == [2, 7, 12, 17]
    assert [k for k in range(6) if R.controller_acts(k, 1, 3)] == [3, 4, 5]  # nothing before the phase


def test_record_layouts_come_from_the_registry():
    for name, kind in LAW_KINDS.items():
        assert R.logged_internals(name, "follower") == kind.logged_internals
        assert R.logged_internals(name, "leader") == ()
        assert R.controller_record_layout(name, "follower", 1, 2) == (
            [("u", 1), ("v", 2)] + [(i, 1) for i in kind.logged_internals])
    assert R.logged_internals("adaptive", "follower") == ("d",)  # the adaptive gain d_i (Theorem 3)
    assert R.plant_record_layout(2, 2) == [("y", 2), ("x", 2)]
    assert R.plant_record_layout(1, 0) == [("y", 1)]
    with pytest.raises(ValueError, match="unknown"):
        R.logged_internals("no-such-law", "follower")


def test_the_heartbeat_period_is_the_one_hosts_use_and_config_sends():
    from cosim.runtime import host, nodeconfig

    assert host.HEARTBEAT_S is R.HEARTBEAT_S and nodeconfig.HEARTBEAT_S is R.HEARTBEAT_S
