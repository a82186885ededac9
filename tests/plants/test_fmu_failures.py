"""FMUs as users get them: every failure is a clear PlantError naming the agent (and the variable/function)."""

from __future__ import annotations

import re

import numpy as np
import pytest

from cosim.plants import PlantError
from cosim.plants.fmu import FMUPlant
from fmu_fixtures import A_PAPER, B_PAPER, X0_1, io_names, linear_params, tamper

H_NS = 1_000_000


def _linear(lin_fmu, fmi=2, path=None, **kw):
    names = io_names(2, 1, 2, fmi)
    kw.setdefault("parameters", linear_params(A_PAPER, B_PAPER, np.eye(2), None, X0_1, fmi))
    return FMUPlant("agent7", path or lin_fmu(2, 1, 2, fmi), kw.pop("inputs", names["inputs"]),
                    kw.pop("outputs", names["outputs"]), kw.pop("states", names["states"]), **kw)


def test_broken_path(tmp_path):
    with pytest.raises(PlantError, match=r"agent 'agent7': FMU file not found: .*nowhere\.fmu"):
        FMUPlant("agent7", tmp_path / "nowhere.fmu", ["u"], ["y"])


def test_corrupted_fmu(tmp_path, lin_fmu):
    bad = tmp_path / "bad.fmu"
    bad.write_bytes(b"PK\x03\x04 definitely not an FMU")
    with pytest.raises(PlantError, match=r"agent 'agent7': cannot read the model description"):
        FMUPlant("agent7", bad, ["u"], ["y"])
    # a valid description but a broken binary
    src = lin_fmu(2, 1, 2, 2)
    import zipfile

    broken = tmp_path / "broken_bin.fmu"
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(broken, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename.startswith("binaries/"):
                data = b"\x7fELF garbage"
            zout.writestr(item, data)
    with pytest.raises(PlantError, match=r"agent 'agent7': cannot load the FMU's binary"):
        _linear(lin_fmu, path=broken)


def test_missing_variable_lists_close_names(lin_fmu):
    with pytest.raises(PlantError) as e:
        _linear(lin_fmu, inputs=["u[l]"], outputs=["y[1]", "Y[2]"])
    msg = str(e.value)
    assert "agent 'agent7'" in msg
    assert re.search(r"input 'u\[l\]' is not a variable of the FMU; close names: 'u\[1\]'", msg)
    assert re.search(r"output 'Y\[2\]' is not a variable of the FMU; close names: 'y\[2\]'", msg)


def test_wrong_causality_type_variability(lin_fmu, test_fmus):
    with pytest.raises(PlantError) as e:
        _linear(lin_fmu, inputs=["y[1]"], outputs=["A[1,1]", "y[2]"])
    msg = str(e.value)
    assert "input 'y[1]' has causality 'output'; a plant input needs causality 'input'" in msg
    assert "output 'A[1,1]' has causality 'parameter'" in msg
    assert "output 'A[1,1]' has variability 'fixed'" in msg
    with pytest.raises(PlantError, match=r"output 'count' has type Integer; a plant output must be Real"):
        FMUPlant("agent7", test_fmus["nan_after"], ["u"], ["count"])
    with pytest.raises(PlantError, match=r"'y\[1\]' cannot be set before initialisation"):
        _linear(lin_fmu, start={"y[1]": 1.0})
    with pytest.raises(PlantError, match=r"'A\[1,1\]' has type Real; the value 'abc' does not fit"):
        _linear(lin_fmu, parameters={"A[1,1]": "abc"})


def test_fmu_that_fails_to_instantiate(test_fmus):
    with pytest.raises(PlantError, match=r"agent 'agent7': fmi2Instantiate failed \(returned NULL\)") as info:
        FMUPlant("agent7", test_fmus["bad_init"], ["u"], ["y"])
    assert (info.value.agent, info.value.function, info.value.status) == ("agent7", "fmi2Instantiate", "NULL")


def test_wrong_guid_is_reported_with_the_fmu_message(tmp_path, lin_fmu):
    bad = tamper(lin_fmu(2, 1, 2, 2), tmp_path / "guid.fmu", lambda s: re.sub(r'guid="[^"]*"', 'guid="{0}"', s))
    with pytest.raises(PlantError, match=r"agent 'agent7': fmi2Instantiate failed .*wrong GUID"):
        _linear(lin_fmu, path=bad)


@pytest.mark.parametrize("fmi", [2, 3])
def test_fmu_error_status_names_function_and_status(lin_fmu, fmi):
    params = linear_params(A_PAPER * np.nan, B_PAPER, np.eye(2), None, X0_1, fmi)
    fp = _linear(lin_fmu, fmi, parameters=params)
    with pytest.raises(PlantError, match=rf"agent 'agent7': fmi{fmi}DoStep returned Error \(status 3\).*"
                                         "matrix exponential failed") as info:
        fp.step(0, H_NS)
    # the FMI function and status are fields too (a program need not parse the message)
    assert (info.value.agent, info.value.function, info.value.status) == ("agent7", f"fmi{fmi}DoStep", "Error")
    with pytest.raises(PlantError, match="broken FMU instance"):
        fp.step(0, H_NS)
    fp.close()


def test_non_finite_output(test_fmus):
    fp = FMUPlant("agent7", test_fmus["nan_after"], ["u"], ["y"], parameters={"t_nan": 0.0025})
    fp.set_inputs(np.array([1.0]))
    fp.step(0, H_NS)
    fp.step(H_NS, H_NS)
    assert fp.get_outputs()[0] == pytest.approx(0.002)
    fp.step(2 * H_NS, H_NS)
    with pytest.raises(PlantError, match=r"agent 'agent7': non-finite output at t = 0.003 s: y = nan"):
        fp.get_outputs()
    fp.close()


def test_non_finite_output_of_the_linear_fmu(lin_fmu):
    """A huge unstable plant overflows: named by the variable (y[1], y[2])."""
    params = linear_params(A_PAPER * 1e6, B_PAPER, np.eye(2), None, X0_1, 2)
    fp = _linear(lin_fmu, 2, parameters=params)
    with pytest.raises(PlantError, match=r"non-finite output .*y\[1\] = (-?inf|nan)"):
        for k in range(100):
            fp.step(k * H_NS, H_NS)
            fp.get_outputs()
    fp.close()


def test_fmu_requests_termination(test_fmus):
    fp = FMUPlant("agent7", test_fmus["nan_after"], ["u"], ["y"], parameters={"t_stop": 0.0025})
    fp.step(0, H_NS)
    fp.step(H_NS, H_NS)
    with pytest.raises(PlantError, match=r"agent 'agent7': the FMU requested termination at t = 0.002 s "
                                         r"\(fmi2DoStep returned Discard and fmi2Terminated = true\)") as info:
        fp.step(2 * H_NS, H_NS)
    assert (info.value.function, info.value.status, info.value.t) == ("fmi2DoStep", "Discard", pytest.approx(0.002))
    fp.close()


def test_module_globals_are_per_agent(test_fmus):
    """An FMU keeping its state in a module global (pythonfmu): two agents still do not share it."""
    a = FMUPlant("a", test_fmus["global_state"], ["u"], ["y"])
    b = FMUPlant("b", test_fmus["global_state"], ["u"], ["y"])
    for k in range(10):
        a.set_inputs(np.array([1.0]))
        b.set_inputs(np.array([-1.0]))
        a.step(k * H_NS, H_NS)
        b.step(k * H_NS, H_NS)
    assert a.get_outputs()[0] == pytest.approx(0.01)
    assert b.get_outputs()[0] == pytest.approx(-0.01)
    a.close()
    b.close()


def test_scheduled_execution_only_is_refused(tmp_path, lin_fmu):
    def se_only(s: str) -> str:
        s = re.sub(r"<ModelExchange [^>]*/>", "", s)
        return re.sub(r"<CoSimulation [^>]*/>", '<ScheduledExecution modelIdentifier="linear_ss"/>', s)

    bad = tamper(lin_fmu(2, 1, 2, 3), tmp_path / "se.fmu", se_only)
    with pytest.raises(PlantError, match="agent 'agent7': the FMU supports only Scheduled Execution"):
        _linear(lin_fmu, 3, path=bad)
    with pytest.raises(PlantError, match="no Model Exchange interface"):
        _linear(lin_fmu, 3, path=tamper(lin_fmu(2, 1, 2, 3), tmp_path / "cs.fmu",
                                         lambda s: re.sub(r"<ModelExchange [^>]*/>", "", s)), interface="me")


def test_fixed_step_and_variable_step_capabilities(tmp_path, lin_fmu):
    fixed = tamper(lin_fmu(2, 1, 2, 3), tmp_path / "fixed.fmu",
                   lambda s: s.replace('canHandleVariableCommunicationStepSize="true"',
                                       'canHandleVariableCommunicationStepSize="false" fixedInternalStepSize="0.003"'))
    fp = _linear(lin_fmu, 3, path=fixed)
    with pytest.raises(PlantError, match=r"fixed internal step of 0.003 s .* does not divide the macro step "
                                         r"h = 0.001 s"):
        fp.step(0, H_NS)
    fp.close()
    fp = _linear(lin_fmu, 3, path=fixed)
    fp.step(0, 6 * H_NS)  # a multiple is fine ...
    with pytest.raises(PlantError, match="cannot handle a variable communication step size"):
        fp.step(6 * H_NS, 3 * H_NS)  # ... but not a change
    fp.close()


def test_once_per_process(tmp_path, lin_fmu):
    once = tamper(lin_fmu(2, 1, 2, 2), tmp_path / "once.fmu",
                  lambda s: s.replace('<CoSimulation modelIdentifier="linear_ss"',
                                      '<CoSimulation modelIdentifier="linear_ss" canBeInstantiatedOnlyOncePerProcess="true"'))
    a = _linear(lin_fmu, path=once)
    with pytest.raises(PlantError, match="instantiated only once per process and agent 'agent7' already uses it"):
        _linear(lin_fmu, path=once)
    a.close()
    _linear(lin_fmu, path=once).close()  # free again after close


def test_reset_falls_back_to_reinstantiation(lin_fmu):
    """An FMU whose fmi2Reset fails is thrown away and instantiated again (same library copy)."""
    fp = _linear(lin_fmu, 2)
    y0 = fp.get_outputs()
    fp.set_inputs(np.array([1.0]))
    for k in range(10):
        fp.step(k * H_NS, H_NS)
    fp._inst.fn["fmi2Reset"] = lambda c: 3  # noqa: ARG005 - "Error"
    fp.reset()
    np.testing.assert_array_equal(fp.get_outputs(), y0)
    fp.step(0, H_NS)
    fp.close()


def test_fmi3_terminate_and_early_return(lin_fmu):
    fp = _linear(lin_fmu, 3)
    real = fp._inst.fn["fmi3DoStep"]

    def terminating(*args):
        st = real(*args)
        fp._term.value = True
        fp._last.value = 0.0005
        return st

    fp._inst.fn["fmi3DoStep"] = terminating
    with pytest.raises(PlantError, match=r"agent 'agent7': the FMU requested termination at t = 0.0005 s "
                                         r"\(fmi3DoStep returned terminateSimulation = true\)"):
        fp.step(0, H_NS)
    fp.close()
    fp = _linear(lin_fmu, 3)
    real2 = fp._inst.fn["fmi3DoStep"]

    def early(*args):
        st = real2(*args)
        fp._early.value = True
        fp._last.value = 0.0004
        return st

    fp._inst.fn["fmi3DoStep"] = early
    with pytest.raises(PlantError, match=r"fmi3DoStep returned early at t = 0.0004 s"):
        fp.step(0, H_NS)
    fp.close()
