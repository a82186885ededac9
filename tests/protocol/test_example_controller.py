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
