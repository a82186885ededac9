"""The checker's receiving-side, subscription and heartbeat-step rules (issue 23): copies of the example
nodes, each broken by one text substitution made at test time, fail naming the rule and saying what was
wrong; the example nodes themselves pass (test_checker.py, test_example_node.py)."""

from __future__ import annotations

import pytest
from protocol_helpers import patched_example, script_cmd

from cosim.runtime.conformance import CheckOptions, check_node

pytestmark = pytest.mark.distributed

# (example node, fault) -> (text, replacement, the rule that must fail, what its finding must say)
FAULTS = {
    # never checks a tag: a forged message is taken (the plant: first the forged GRANT)
    ("plant", "accepts-forged"): (
        "return msg if len(buf) >= 16 and hmac.compare_digest(tag(key, sender, msg), t) else None", "return msg",
        "receive", "forged GRANT"),
    ("controller", "accepts-forged"): (
        "return msg if len(buf) >= 16 and hmac.compare_digest(tag(key, sender, msg), t) else None", "return msg",
        "receive", "forged"),
    # checks the tags of GRANT and STOP but not those of u: a forged u(t_k) is taken
    ("plant", "accepts-forged-u"): (
        'msg = unseal(str(sample.key_expr), f"controller {AGENT}", sample.payload.to_bytes())',
        "msg = sample.payload.to_bytes()[:-16]", "receive", "forged u(t_4)"),
    # fails on a copy of u for a step it has executed (a replay) instead of dropping it
    ("plant", "fails-on-replay"): ('k < st["k"]:', "k < 0:", "receive", "replayed u(t_4)"),
    # subscribes to every agent's u (all commands), though its READY lists only its own
    ("plant", "over-subscribes"): (
        'z.declare_subscriber(f"{R}/agent/{AGENT}/u", on_u)', 'z.declare_subscriber(f"{R}/agent/*/u", on_u)',
        "subscriptions", "agent/1/u"),
    # also subscribes to every agent's output y, though its READY lists only its own
    ("controller", "over-subscribes"): (
        "for key in [Y_KEY, *V_KEYS]]", 'for key in [Y_KEY, *V_KEYS, f"{R}/agent/*/y"]]',
        "subscriptions", "agent/1/y"),
    # heartbeats always carry step 0
    ("plant", "constant-heartbeat-step"): ('header(HEARTBEAT, 2, st["k"] - 1)', "header(HEARTBEAT, 2, 0)",
                                           "heartbeat", "step field"),
    ("controller", "constant-heartbeat-step"): ("header(HEARTBEAT, 2, last)", "header(HEARTBEAT, 2, 0)",
                                                "heartbeat", "step field"),
}


@pytest.mark.parametrize("node, fault", sorted(FAULTS))
def test_broken_example_fails_naming_the_rule(short_observer, tmp_path, node, fault):
    old, new, rule, said = FAULTS[(node, fault)]
    script = patched_example(tmp_path, node, old, new)
    r = check_node(short_observer, node, "3", CheckOptions(node_cmd=script_cmd(script, "3"), ends=("stop",)))
    last = r.text().splitlines()[-1]
    assert not r.passed and r.rules[rule].failures, r.text()
    assert last.startswith(f"FAIL: {node} 3 breaks") and rule in last, r.text()
    assert any(said in f for f in r.rules[rule].failures), r.text()
    if fault in ("over-subscribes", "constant-heartbeat-step"):  # otherwise a correct node
        assert not r.rules["values"].failures and not r.rules["receive"].failures, r.text()
        assert [n for n, x in r.rules.items() if x.failures] == [rule], r.text()
