"""FMU quirks stated in ``cosim fmu info`` with what ``cosim run`` does about each, the override of a false
fixedInternalStepSize, and Scheduled-Execution-only FMUs refused as such (the cause, not a symptom)."""

from __future__ import annotations

import re
import zipfile

import fmpy
import numpy as np
import pytest

from fmu_fixtures import A_PAPER, B_PAPER, X0_1, linear_params, tamper
from cosim.fmu.info import fmu_info, format_info
from cosim.plants import PlantError
from cosim.plants.factory import check_plant_spec
from cosim.plants.fmu import FMUPlant
from cosim.plants.spec import FMUPlantSpec

MODEL = {"A": A_PAPER, "B": B_PAPER, "C": np.eye(2), "D": np.zeros((2, 1))}
H_NS = 1_000_000


def _quirky(s: str) -> str:
    return s.replace('<CoSimulation modelIdentifier="linear_ss" canHandleVariableCommunicationStepSize="true"',
                     '<CoSimulation modelIdentifier="linear_ss" canHandleVariableCommunicationStepSize="false" '
                     'fixedInternalStepSize="1.0" needsExecutionTool="true"')


def test_info_states_each_quirk_and_what_run_does(tmp_path, lin_fmu):
    q = tamper(lin_fmu(2, 1, 2, 3), tmp_path / "vendor_export.fmu", _quirky)
    text = format_info(fmu_info(q))
    quirks = text[text.index("quirks ("):]
    assert "canHandleVariableCommunicationStepSize = false: `cosim run` steps it with the one macro step h and " \
           "refuses any change of h" in quirks
    assert "fixedInternalStepSize = 1 s: `cosim run` refuses a macro step h that is not a multiple of it" in quirks
    assert "plant.internal_step = <the real step> overrides it" in quirks
    assert "needsExecutionTool = true: the exporting tool must be installed" in quirks
    assert "modelIdentifier 'linear_ss' differs from the file name 'vendor_export.fmu': `cosim run` loads " \
           "binaries/<platform>/linear_ss" in quirks
    # the same FMU without a binary for this platform
    nobin = tmp_path / "linear_ss.fmu"
    with zipfile.ZipFile(q) as zin, zipfile.ZipFile(nobin, "w") as zout:
        for item in zin.infolist():
            name = item.filename.replace(f"binaries/{fmpy.platform_tuple}/", "binaries/elsewhere-os/")
            zout.writestr(name, zin.read(item.filename))
    info = fmu_info(nobin)
    assert any(re.match(r"no binary for this platform \(binaries/[\w-]+; the FMU has elsewhere-os\): "
                        r"`cosim run` refuses it", x)
               for x in info.quirks), info.quirks
    assert not any("modelIdentifier" in x for x in info.quirks)  # file name == modelIdentifier: no quirk
    with pytest.raises(PlantError, match="has no binary for this platform"):
        FMUPlant("5", nobin, ["u"], ["y"], ["x"])


def test_false_fixed_internal_step_can_be_overridden(tmp_path, lin_fmu):
    """fixedInternalStepSize = 1 s declared, but the FMU steps exactly at any h: refused with the hint,
    then run with plant.internal_step = 1e-3 and a warning."""
    q = tamper(lin_fmu(2, 1, 2, 3), tmp_path / "q.fmu", _quirky)
    q.rename(tmp_path / "fixed.fmu")
    params = linear_params(A_PAPER, B_PAPER, np.eye(2), None, X0_1, 3)
    spec = FMUPlantSpec(path="fixed.fmu", inputs=["u"], outputs=["y"], states=["x"], apply_x0=False,
                     parameters=params)
    probs = check_plant_spec("1", spec, MODEL, X0_1, tmp_path, h=1e-3)
    assert len(probs) == 1 and "fixed internal step of 1 s" in probs[0] and "plant.internal_step" in probs[0]
    spec2 = spec.model_copy(update={"internal_step": 1e-3})
    assert check_plant_spec("1", spec2, MODEL, X0_1, tmp_path, h=1e-3) == []
    fp = FMUPlant("1", tmp_path / "fixed.fmu", ["u"], ["y"], ["x"], parameters=params, internal_step=1e-3)
    try:
        assert fp.warnings and "plant.internal_step = 0.001 s overrides the FMU's declared fixedInternalStepSize" \
            in fp.warnings[0]
        for k in range(5):
            fp.step(k * H_NS, H_NS)
        assert np.all(np.isfinite(fp.get_state())) and not np.allclose(fp.get_state(), X0_1)
    finally:
        fp.close()


def test_scheduled_execution_only_is_refused_as_such(tmp_path, lin_fmu):
    def se_only(s: str) -> str:
        s = re.sub(r"<ModelExchange [^>]*/>", "", s)
        s = re.sub(r"<CoSimulation [^>]*/>", '<ScheduledExecution modelIdentifier="linear_ss"/>', s)
        return s.replace('<Float64 name="y"', '<Int32 name="y"').replace(
            'initial="calculated"><Dimension start="2"/></Float64>', 'initial="calculated"><Dimension start="2"/></Int32>', 1)

    tamper(lin_fmu(2, 1, 2, 3), tmp_path / "se.fmu", se_only)
    spec = FMUPlantSpec(path="se.fmu", inputs=["u"], outputs=["y"])
    probs = check_plant_spec("1", spec, MODEL, X0_1, tmp_path)
    assert probs == ["the FMU supports only Scheduled Execution, which cosim cannot drive (a plant needs "
                     "Co-Simulation or Model Exchange)"]
    assert any(x.startswith("only Scheduled Execution: `cosim run` refuses it") for x in fmu_info(tmp_path / "se.fmu").quirks)
