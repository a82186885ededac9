"""One root exception: ``except CosimError`` catches every error of the framework and of its control core."""

from __future__ import annotations

import ast
import pickle
from pathlib import Path

import numpy as np
import pytest

import cosim.errors as E
from cosim.errors import CosimError

ROOT = Path(__file__).resolve().parents[1]


def _framework_error_classes() -> list[type]:
    from controllers import errors as ce
    from cosim import build, inprocess, paths, runstop, scenario
    from cosim.analysis import replay
    from cosim.fmu import build as fbuild, info
    from cosim.live import server
    from cosim.lockstep import loopback
    from cosim.log import reader, schema
    from cosim.runtime import cluster, execution, host, integrity, node_main, placement, protocol, scheduler, senders, transport
    from cosim.study import spec

    return [scenario.ScenarioError, E.PlantError, E.PlantTerminated, replay.ReplayError, host.NodeFailure,
            node_main.NodeUsageError, inprocess.DivergenceError, reader.LogError, schema.SchemaDecodeError, runstop.LogWriteError,
            paths.OutputPathError, protocol.ProtocolError, senders.SenderError, integrity.IntegrityError,
            transport.TransportError, execution.OptionsError, scheduler.RunFailure, scheduler.RunTerminated, fbuild.FMUBuildError,
            fbuild.CompilerNotFoundError, info.FMUReadError, info.ElementError, build.StepSizeError,
            build.NominalModelError, server.LiveViewError, spec.StudyError, ce.ControlError, ce.GraphError,
            ce.DesignError, ce.InfeasibleLMIError, ce.UnstabilizableError, ce.UndetectableError, cluster.ClusterError,
            placement.PlacementError, loopback.LoopbackError, ce.MissingMapError]


def _instance(cls: type) -> BaseException:
    if cls.__name__ == "GraphError":
        return cls(["edge [9, 1]: agent 9 is unknown"])
    if cls.__name__ == "RunFailure":
        return cls("plant 3 died at step 7")
    if cls.__name__ == "LogWriteError":
        return cls("logs/run.mcap", OSError(28, "No space left on device"))
    import inspect

    required = [p for p in list(inspect.signature(cls.__init__).parameters.values())[1:]
                if p.default is p.empty and p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)]
    return cls(*(["something is wrong"] * max(1, len(required))))


@pytest.mark.parametrize("cls", _framework_error_classes(), ids=lambda c: c.__name__)
def test_except_cosim_error_catches_each_class(cls):
    try:
        raise _instance(cls)
    except CosimError as exc:
        assert type(exc) is cls
    # and the built-in it is still catches it (callers that only know built-ins)
    assert issubclass(cls, (ValueError, RuntimeError, OSError))


def test_every_error_class_of_the_code_is_rooted():
    """No exception class defined in cosim/ or controllers/ escapes the root (a new one must join it)."""
    # runstop.Terminated is SIGTERM, a KeyboardInterrupt (a stop request, not an error)
    listed = {c.__name__ for c in _framework_error_classes()} | {"CosimError", "Terminated"}
    found = set()
    for path in list((ROOT / "cosim").rglob("*.py")) + list((ROOT / "controllers").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ClassDef) and (node.name.endswith(("Error", "Failure", "Terminated"))):
                found.add(node.name)
    assert found <= listed, f"error classes not checked by this test: {sorted(found - listed)}"


def test_controllers_imports_nothing_of_cosim():
    for path in (ROOT / "controllers").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            assert not any(n == "cosim" or n.startswith("cosim.") for n in names), f"{path.name} imports {names}"


def test_real_errors_are_caught_by_the_root(tmp_path):
    from controllers.design import solve_lmi
    from controllers.graph import ContainmentGraph
    from cosim.log import read_log
    from cosim.scenario import load_scenario

    bad = tmp_path / "bad.toml"
    bad.write_text("[run]\nt_end = 'soon'\n")
    not_a_log = tmp_path / "x.mcap"
    not_a_log.write_bytes(b"not an mcap file")
    for call in (lambda: load_scenario(bad), lambda: read_log(not_a_log),
                 lambda: ContainmentGraph(["1"], ["2"], [("3", "1")])):
        with pytest.raises(CosimError):
            call()
    # the solver's status is a field of InfeasibleLMIError: t I <= P <= I caps the margin at < 2 here
    with pytest.raises(CosimError) as info:
        solve_lmi(np.array([[0.0, 1.0], [-1.0, 1.0]]), np.array([[0.0], [1.0]]), margin=100.0)
    assert type(info.value).__name__ == "InfeasibleLMIError"
    assert info.value.status and ":" in info.value.status  # "SOLVER: status"


def test_plant_error_fields_survive_pickling():
    """Errors cross processes (isolated plants, Dask studies) with their fields."""
    e = E.PlantError("agent '3': fmi2DoStep returned Error (status 3)", agent="3", function="fmi2DoStep",
                     status="Error")
    back = pickle.loads(pickle.dumps(e))
    assert (str(back), back.agent, back.function, back.status) == (str(e), "3", "fmi2DoStep", "Error")
    t = pickle.loads(pickle.dumps(E.PlantTerminated("ended", "7", 1.5, function="fmi3DoStep", status="OK")))
    assert (t.agent, t.t, t.function) == ("7", 1.5, "fmi3DoStep")
