"""The checker's receiving-side, subscription and heartbeat-step rules (issue 23): copies of the example
plant, each broken by one text substitution made at test time, fail naming the rule; the example
plant itself passes them (test_checker.py)."""

from __future__ import annotations

import pytest
from protocol_helpers import patched_example, script_cmd

from cosim.runtime.conformance import CheckOptions, check_node

pytestmark = pytest.mark.distributed

FAULTS = {
    # never checks a tag: a forged message is taken
    "accepts-forged": ("return msg if len(buf) >= 16 and hmac.compare_digest(tag(key, sender, msg), t) else None",
                       "return msg", "receive"),
    # checks the tags of GRANT and STOP but not those of u: a forged u(t_k) is taken
    "accepts-forged-u": ('msg = unseal(str(sample.key_expr), f"controller {I}", sample.payload.to_bytes())',
                         "msg = sample.payload.to_bytes()[:-16]", "receive"),
    # fails on a copy of u for a step it has executed (a replay) instead of dropping it
    "fails-on-replay": ('k < st["k"]:', "k < 0:", "receive"),
    # subscribes to every agent's u (all commands), though its READY lists only its own
    "over-subscribes": ('z.declare_subscriber(f"{R}/agent/{I}/u", on_u)', 'z.declare_subscriber(f"{R}/agent/*/u", on_u)',
                        "subscriptions"),
    # heartbeats always carry step 0
    "constant-heartbeat-step": ('header(HEARTBEAT, 2, st["k"] - 1)', "header(HEARTBEAT, 2, 0)", "heartbeat"),
}


@pytest.mark.parametrize("fault", sorted(FAULTS))
def test_broken_example_plant_fails_naming_the_rule(short_observer, tmp_path, fault):
    old, new, rule = FAULTS[fault]
    script = patched_example(tmp_path, "plant", old, new)
    r = check_node(short_observer, "plant", "3", CheckOptions(node_cmd=script_cmd(script, "3"), ends=("stop",)))
    last = r.text().splitlines()[-1]
    assert not r.passed and r.rules[rule].failures, r.text()
    assert last.startswith("FAIL: plant 3 breaks") and rule in last, r.text()
    if fault == "over-subscribes":  # the finding names a key it must not hear
        assert any("agent/1/u" in f and "does not list" in f for f in r.rules[rule].failures), r.text()
        assert not r.rules["values"].failures, r.text()  # otherwise a correct plant
    if fault == "constant-heartbeat-step":
        assert any("step field" in f for f in r.rules[rule].failures), r.text()
        assert not r.rules["values"].failures and not r.rules["receive"].failures, r.text()
    if fault == "accepts-forged":  # the forged GRANT comes first
        assert any("forged GRANT" in f for f in r.rules[rule].failures), r.text()
    if fault == "accepts-forged-u":
        assert any("forged u(t_4)" in f and "differs from the reference" in f for f in r.rules[rule].failures), r.text()
    if fault == "fails-on-replay":
        assert any("replayed u(t_4)" in f and "it failed" in f for f in r.rules[rule].failures), r.text()
