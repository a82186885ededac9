"""The example controller node (examples/nodes/controller.py, the observer law written from
docs/PROTOCOL.md section 3b with zenoh and numpy only) passes `cosim protocol check`."""

from __future__ import annotations

import ast

import pytest
from protocol_helpers import EXAMPLES, example_controller_cmd

pytestmark = pytest.mark.distributed


@pytest.mark.parametrize("name", ["plant.py", "controller.py"])
def test_example_nodes_import_only_zenoh_and_numpy(name):
    tree = ast.parse((EXAMPLES / "nodes" / name).read_text())
    mods = {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    mods |= {n.module.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    import sys

    third_party = {m for m in mods if m not in sys.stdlib_module_names}
    assert third_party == {"numpy", "zenoh"}, third_party


def test_example_controller_passes(short_observer):
    from cosim.runtime.conformance import CheckOptions, check_node

    r = check_node(short_observer, "controller", "3", CheckOptions(node_cmd=example_controller_cmd("3"),
                                                                          ends=("stop", "vanish")))
    assert r.passed, r.text()
    assert r.rules["values"].checked and r.rules["ack"].checked and r.rules["vanish"].checked


@pytest.mark.parametrize("example, agent", [("paper_adaptive.toml", "3"), ("paper_static.toml", "8"),
                                            ("paper_observer.toml", "7")])
def test_example_controller_passes_for_other_laws_and_leaders(example, agent):
    """The same node applies every law of section 3b: an adaptive follower (d recorded), a static law's
    leader (v = y, no early exchange), an observer law's leader feeding back its state."""
    from cosim.runtime.conformance import CheckOptions, check_node
    from cosim.scenario import load_scenario

    s = load_scenario(EXAMPLES / example).with_overrides(t_end=0.02)
    r = check_node(s, "controller", agent, CheckOptions(node_cmd=example_controller_cmd(agent), ends=("stop",)))
    assert r.passed, r.text()
    assert r.rules["values"].checked
