"""``make_plant`` / ``check_plant_spec`` / ``nominal_model``: the scenario's [agents.plant] table."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from pydantic import ValidationError

from cosim.plants import PlantError, StateSpacePlant
from cosim.plants.factory import check_plant_spec, make_plant, nominal_model
from cosim.plants.fmu import FMUPlant
from cosim.plants.spec import FMUPlantSpec, StateSpacePlantSpec, parse_plant_spec
from fmu_fixtures import A_PAPER, B_PAPER, X0_1

MODEL = {"A": A_PAPER, "B": B_PAPER, "C": np.eye(2), "D": np.zeros((2, 1))}
MODEL_OBS = {"A": A_PAPER, "B": B_PAPER, "C": np.array([[1.0, 0.0]]), "D": np.zeros((1, 1))}
H_NS = 1_000_000


def _run(p, steps=300):
    out = []
    for k in range(steps):
        y = p.get_outputs()
        out.append(y)
        p.set_inputs(np.array([np.sin(0.01 * k)]))
        p.step(k * H_NS, H_NS)
    return np.array(out)


def test_statespace_default_and_override(tmp_path):
    p = make_plant("1", StateSpacePlantSpec(), MODEL, X0_1, tmp_path)
    assert isinstance(p, StateSpacePlant)
    p2 = make_plant("1", StateSpacePlantSpec(C=[[1.0, 0.0]]), MODEL, X0_1, tmp_path)
    assert p2.n_outputs == 1
    assert check_plant_spec("1", StateSpacePlantSpec(), MODEL, X0_1, tmp_path) == []


@pytest.mark.parametrize("fmi", [2, 3])
@pytest.mark.parametrize("model", [MODEL, MODEL_OBS], ids=["state", "output"])
def test_builtin_linear_fmu_equals_statespace(tmp_path, fmi, model):
    spec = FMUPlantSpec(builtin="linear_ss", fmi=fmi)
    assert check_plant_spec("1", spec, model, X0_1, tmp_path) == []
    fp = make_plant("1", spec, model, X0_1, tmp_path)
    assert isinstance(fp, FMUPlant) and fp.fmi == fmi and fp.n_states == 2
    ss = make_plant("1", StateSpacePlantSpec(), model, X0_1, tmp_path)
    a, b = _run(fp), _run(ss)
    np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(fp.get_state(), ss.get_state(), rtol=1e-12)
    fp.close()


def test_fmu_by_path_relative_to_base_dir(tmp_path, vendor_fmu):
    (tmp_path / "models").mkdir()
    shutil.copy(vendor_fmu, tmp_path / "models" / "vendor.fmu")
    spec = FMUPlantSpec(path="models/vendor.fmu", inputs=["u"], outputs=["x1", "x2"], states=["x1", "x2"])
    assert check_plant_spec("3", spec, MODEL, X0_1, tmp_path) == []
    p = make_plant("3", spec, MODEL, X0_1, tmp_path)
    np.testing.assert_allclose(p.get_outputs(), X0_1)  # x0 applied as the states' start values
    np.testing.assert_allclose(p.get_state(), X0_1)
    p.close()


def test_fmu_from_pythonfmu_source(tmp_path):
    pytest.importorskip("pythonfmu")
    from cosim.fmu.build import VENDOR_SCRIPT

    spec = FMUPlantSpec(source=str(VENDOR_SCRIPT), inputs=["u"], outputs=["x1"], states=["x1", "x2"],
                     parameters={"eps": 0.0})
    assert check_plant_spec("3", spec, MODEL_OBS, X0_1, tmp_path) == []
    p = make_plant("3", spec, MODEL_OBS, X0_1, tmp_path)
    ss = StateSpacePlant("3", A_PAPER, B_PAPER, [[1.0, 0.0]], None, X0_1)
    a, b = _run(p), _run(ss)
    np.testing.assert_allclose(a, b, atol=1e-9)  # eps = 0: linear, RK4 at 1e-4 is ~exact
    p.close()


def test_check_reports_every_problem_at_once(tmp_path, vendor_fmu):
    shutil.copy(vendor_fmu, tmp_path / "v.fmu")
    spec = FMUPlantSpec(path="v.fmu", inputs=["U", "eps"], outputs=["x1", "x_2", "x2"],
                     states=["x1"], parameters={"epsilon": 0.1})
    probs = check_plant_spec("3", spec, MODEL, X0_1, tmp_path)
    text = "\n".join(probs)
    assert "input 'U' is not a variable of the FMU; close names: 'u'" in text
    assert "input 'eps' has causality 'parameter'" in text
    assert "output 'x_2' is not a variable of the FMU; close names: 'x2'" in text
    assert "start value for 'epsilon' is not a variable of the FMU; close names: 'eps'" in text
    assert "outputs: ['x1', 'x_2', 'x2']" not in text  # sizes are only checked once the names exist
    assert "states: ['x1'] give 1 value(s) but x0 has 2" in text
    assert len(probs) >= 5


def test_check_sizes_and_mapping(tmp_path, vendor_fmu):
    shutil.copy(vendor_fmu, tmp_path / "v.fmu")
    spec = FMUPlantSpec(path="v.fmu", inputs=["u"], outputs=["x1", "x2"])
    probs = check_plant_spec("3", spec, MODEL_OBS, X0_1, tmp_path)
    assert probs == ["outputs: ['x1', 'x2'] give 2 value(s) but the law's y has q = 1"]
    probs = check_plant_spec("3", FMUPlantSpec(path="v.fmu"), MODEL, X0_1, tmp_path)
    assert any(p.startswith("inputs: missing mapping") and "the FMU's inputs are: u" in p for p in probs)
    assert any(p.startswith("outputs: missing mapping") and "x1, x2" in p for p in probs)
    with pytest.raises(PlantError, match="needs inputs"):
        make_plant("3", FMUPlantSpec(path="v.fmu"), MODEL, X0_1, tmp_path)


def test_check_broken_path_and_bad_tables(tmp_path):
    probs = check_plant_spec("3", FMUPlantSpec(path="nope/missing.fmu", inputs=["u"], outputs=["y"]),
                             MODEL, X0_1, tmp_path)
    assert len(probs) == 1 and probs[0].startswith("path: FMU file not found:") and "missing.fmu" in probs[0]
    (tmp_path / "junk.fmu").write_text("junk")
    probs = check_plant_spec("3", FMUPlantSpec(path="junk.fmu", inputs=["u"], outputs=["y"]),
                             MODEL, X0_1, tmp_path)
    assert "cannot read the model description" in probs[0]
    probs = check_plant_spec("3", FMUPlantSpec(), MODEL, X0_1, tmp_path)
    assert "exactly one of path" in probs[0]
    with pytest.raises(ValidationError, match=r"statespace\.path\n  Extra inputs"):  # each backend its keys
        parse_plant_spec({"path": "x.fmu"})
    probs = check_plant_spec("3", FMUPlantSpec(source="nope.py", inputs=["u"], outputs=["y"]),
                             MODEL, X0_1, tmp_path)
    assert "pythonfmu script not found" in probs[0]
    probs = check_plant_spec("3", FMUPlantSpec(builtin="linear_ss"), MODEL, [1.0, 2.0, 3.0], tmp_path)
    assert probs == ["x0 has 3 entries, the model has 2 states"]


def test_check_x0_not_settable(tmp_path, lin_fmu):
    shutil.copy(lin_fmu(2, 1, 2, 2), tmp_path / "lin.fmu")
    spec = FMUPlantSpec(path="lin.fmu", inputs=["u[1]"], outputs=["y[1]", "y[2]"], states=["x[1]", "x[2]"])
    probs = check_plant_spec("1", spec, MODEL, X0_1, tmp_path)
    assert len(probs) == 2 and all("x0 cannot be applied" in p for p in probs)
    own = {"x0[1]": float(X0_1[0]), "x0[2]": float(X0_1[1]), "A[1,2]": 1.0}
    spec2 = spec.model_copy(update={"apply_x0": False, "parameters": own})
    assert check_plant_spec("1", spec2, MODEL, X0_1, tmp_path) == []
    p = make_plant("1", spec2, MODEL, X0_1, tmp_path)
    np.testing.assert_allclose(p.get_state(), X0_1)
    p.close()
    # x0 is read back with apply_x0 = false too: the FMU's own initial state must be x0
    spec3 = spec.model_copy(update={"apply_x0": False, "parameters": {**own, "x0[1]": 1.0, "x0[2]": 2.0}})
    with pytest.raises(PlantError, match=r"state \['x\[1\]', 'x\[2\]'\] = \[1.0, 2.0\] but x0 = \[-1.247052, "
                                         r"-1.914195\].*parameters = \{ x0\[1\] = -1.247052, x0\[2\] = -1.914195 \}"):
        make_plant("1", spec3, MODEL, X0_1, tmp_path)


def test_check_step_capability(tmp_path, lin_fmu):
    import re

    from fmu_fixtures import tamper

    tamper(lin_fmu(2, 1, 2, 3), tmp_path / "fixed.fmu",
           lambda s: s.replace('canHandleVariableCommunicationStepSize="true"', 'fixedInternalStepSize="0.003"'))
    spec = FMUPlantSpec(path="fixed.fmu", inputs=["u"], outputs=["y"], states=["x"], apply_x0=False)
    assert check_plant_spec("1", spec, MODEL, X0_1, tmp_path) == []
    probs = check_plant_spec("1", spec, MODEL, X0_1, tmp_path, h=1e-3)
    assert len(probs) == 1 and re.search("fixed internal step of 0.003 s", probs[0])


def test_nominal_model():
    spec = FMUPlantSpec(path="v.fmu", nominal={"A": [[0, 1], [-2, 0]], "B": [[0], [2]]})
    A, B, C = nominal_model(spec, MODEL)
    np.testing.assert_array_equal(A, [[0, 1], [-2, 0]])
    np.testing.assert_array_equal(C, np.eye(2))
    A, B, C = nominal_model(StateSpacePlantSpec(), MODEL_OBS)
    np.testing.assert_array_equal(C, [[1.0, 0.0]])
    bad = FMUPlantSpec(builtin="linear_ss", nominal={"A": [[1.0]], "B": [[1.0]]})
    probs = check_plant_spec("1", bad, MODEL, X0_1, ".")
    assert any(p.startswith("nominal: ") for p in probs)
    good = FMUPlantSpec(builtin="linear_ss", nominal={"A": [[0, 1], [-2, 0]], "B": [[0], [2]]})
    assert check_plant_spec("1", good, MODEL, X0_1, ".") == []
