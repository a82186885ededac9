"""The manipulator kinds: one ``Kind`` class per ``[[manipulators]] kind``, registered by name, each needing
parameters of the spec; the package never imports the scenario (no cycle)."""

from __future__ import annotations

import ast
import typing
from pathlib import Path

from cosim.manipulators import KINDS, Kind, kind_of
from cosim.manipulators.spec import ManipulatorSpec

PACKAGE = Path(__file__).resolve().parents[1] / "cosim" / "manipulators"


def test_every_kind_of_the_spec_has_one_registered_class():
    kinds = typing.get_args(ManipulatorSpec.model_fields["kind"].annotation)
    assert sorted(KINDS) == sorted(kinds)
    assert len({type(k) for k in KINDS.values()}) == len(KINDS)  # one class per kind
    for name, kind in KINDS.items():
        assert isinstance(kind, Kind) and kind.name == name
        assert kind.needs <= set(ManipulatorSpec.model_fields), name
        assert kind.targets <= {"agents", "edges", "signal"}, name
        assert kind_of(ManipulatorSpec(kind=name)) is kind


def test_the_kinds_read_as_before():
    """The log's descriptions (recorded in ``manipulator`` events: the logs compared in process vs distributed)."""
    m = ManipulatorSpec(kind="delay", n=3, signal="v", agents=["1", "2"])
    assert kind_of(m).describe(m) == "delay on v of agents 1, 2 (n = 3)"
    m = ManipulatorSpec(kind="noise", sigma=0.5)
    assert kind_of(m).describe(m) == "noise on y of every agent (sigma = 0.5)"
    m = ManipulatorSpec(kind="dropout", agents=["4"], window=[1.0, 2.0])
    assert kind_of(m).describe(m) == "dropout on controllers 4"
    m = ManipulatorSpec(kind="loss", p=0.2, edges=[["1", "2"]])
    assert kind_of(m).describe(m) == "loss on edges 1->2 (p = 0.2)"
    m = ManipulatorSpec(kind="fault", agents=["3"], role="plant", action="raise", step=5)
    assert kind_of(m).describe(m) == "fault on plant 3 (action = raise, step = 5)"
    assert kind_of(m).event_window_ns(m, 10) == (50, 50) and not kind_of(m).logs_window
    m = ManipulatorSpec(kind="switching", graph={"edges": [["1", "2"], ["2", "1"]]})
    assert kind_of(m).describe(m) == "switching to a graph of 2 edges" and kind_of(m).switches_graph


def test_the_package_never_imports_the_scenario():
    for path in PACKAGE.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):
                assert node.module != "cosim.scenario", path.name
            elif isinstance(node, ast.Import):
                assert all(a.name != "cosim.scenario" for a in node.names), path.name
