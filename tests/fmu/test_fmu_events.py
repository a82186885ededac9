"""Every event iteration is bounded: an FMU that never clears newDiscreteStatesNeeded (the C mass-spring-
damper of tests/fmu/cfmu built with -DSTUCK_EVENTS, Model Exchange) gets a named error, as a plant and in
``linearize``, in bounded time; ``on_event_iteration_limit = "proceed"`` runs it with a warning."""

from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

import fmpy
import numpy as np
import pytest

from cosim.fmu.build import fmi_headers_dir
from cosim.fmu.linearize import linearize_model
from cosim.plants import PlantError
from cosim.plants.fmu import FMUPlant

CFMU = Path(__file__).resolve().parent / "cfmu"

pytestmark = pytest.mark.skipif(not sys.platform.startswith(("linux", "darwin")), reason="built with cc")


def _msd_me(d: Path, *defines: str) -> Path:
    lib = d / ("msd_me" + fmpy.sharedLibraryExtension)
    subprocess.run(["cc", "-shared", "-fPIC", "-O0", *defines, "-I", str(fmi_headers_dir()), "-o", str(lib),
                    str(CFMU / "msd_me.c")], check=True, capture_output=True)
    fmu = d / "msd_me.fmu"
    with zipfile.ZipFile(fmu, "w") as zf:
        zf.write(CFMU / "modelDescription.xml", "modelDescription.xml")
        zf.write(lib, f"binaries/{fmpy.platform}/{lib.name}")
    return fmu


@pytest.fixture(scope="module")
def stuck(tmp_path_factory) -> Path:
    return _msd_me(tmp_path_factory.mktemp("stuck"), "-DSTUCK_EVENTS")


@pytest.mark.timeout(120)
def test_plant_that_never_clears_new_discrete_states_is_a_named_error(stuck):
    with pytest.raises(PlantError) as e:
        FMUPlant("3", stuck, ["u"], ["y"], parameters={"stale": 0.0, "partial": 0.0})
    msg = str(e.value)
    assert "agent '3': FMU never cleared newDiscreteStatesNeeded after 100 iterations at t = 0 s" in msg, msg
    assert "fmi2NewDiscreteStates" in msg and "on_event_iteration_limit = 'proceed'" in msg
    with pytest.raises(PlantError, match="after 7 iterations at t = 0 s"):
        FMUPlant("3", stuck, ["u"], ["y"], event_iteration_limit=7)


@pytest.mark.timeout(120)
def test_linearize_of_such_an_fmu_is_a_named_error(stuck):
    with pytest.raises(PlantError, match="FMU never cleared newDiscreteStatesNeeded after 100 iterations"):
        linearize_model(stuck, {}, interface="me")
    lin = linearize_model(stuck, {}, interface="me", proceed_on_event_limit=True, parameters={"partial": 0.0})
    np.testing.assert_allclose(lin.A, [[0.0, 1.0], [-1e4, -10.0]], rtol=1e-6)


@pytest.mark.timeout(120)
def test_proceed_runs_the_fmu_with_a_warning(stuck):
    p = FMUPlant("3", stuck, ["u"], ["y"], proceed_on_event_limit=True)
    try:
        assert any("FMU never cleared newDiscreteStatesNeeded after 100 iterations at t = 0 s" in w
                   and "going on" in w for w in p.warnings), p.warnings
        for k in range(100):
            p.set_inputs(np.array([1.0]))
            p.step(k * 1_000_000, 1_000_000)
        y = p.get_outputs()
        assert 0.0 < y[0] < 2.5e-4  # the spring (k = 1e4) under a unit force: around u / k
    finally:
        p.close()


@pytest.mark.timeout(120)
def test_the_model_exchange_integration_loop_is_bounded(tmp_path):
    """The loop of solver steps and events within one communication step is bounded too (events that
    chatter would spin it forever): past plant._me.max_calls, a named error. Here the bound is set to 5
    and the Euler solver takes 10 steps per macro step."""
    fmu = _msd_me(tmp_path)
    p = FMUPlant("3", fmu, ["u"], ["y"], parameters={"stale": 0.0, "partial": 0.0}, solver="euler", me_step=1e-4)
    try:
        p.step(0, 500_000)  # 5 Euler steps: within the bound
        p._me.max_calls = 5
        with pytest.raises(PlantError, match=r"agent '3': integrating the Model Exchange FMU over \[0.0005, 0.0015\] s "
                                             r"took more than 5 solver steps and events \(at t = 0.001 s\)"):
            p.step(500_000, 1_000_000)
    finally:
        p.close()
