"""``cosim.fmu.info``: the interface of any FMU (ours and a pythonfmu one)."""

from __future__ import annotations

import json

import pytest
import typer
from typer.testing import CliRunner

from cosim.cli.fmu_cmd import register
from cosim.fmu.info import FMUReadError, close_names, fmu_info, format_info


def _app() -> typer.Typer:
    app = typer.Typer()
    register(app)

    @app.callback()
    def main() -> None:  # a group, so "fmu" is a subcommand
        pass

    return app


def test_info_fmi2(lin_fmu):
    info = fmu_info(lin_fmu(2, 1, 2, 2))
    assert info.fmi_version == "2.0" and info.kinds == ["CS", "ME"]
    assert [v.name for v in info.inputs] == ["u[1]"]
    assert [v.name for v in info.outputs] == ["y[1]", "y[2]"]
    params = {v.name: v for v in info.parameters}
    assert len(params) == 4 + 2 + 4 + 2 + 2
    a11 = params["A[1,1]"]
    assert (a11.type, a11.causality, a11.variability, a11.initial, a11.start) == ("Real", "parameter", "fixed", "exact", "0.0")
    assert params["C[1,1]"].start == "1.0"
    assert info.capabilities["CS"]["canHandleVariableCommunicationStepSize"] is True
    assert info.continuous_states == 2


def test_info_fmi3_arrays(lin_fmu):
    info = fmu_info(lin_fmu(2, 1, 2, 3))
    assert info.fmi_version == "3.0"
    assert [v.name for v in info.inputs] == ["u"]
    A = next(v for v in info.parameters if v.name == "A")
    assert A.shape == [2, 2] and A.type == "Float64"
    text = format_info(info, all_variables=True)
    assert "Co-Simulation (CS)" in text and "Model Exchange (ME)" in text and "der(x)" in text


def test_info_vendor(vendor_fmu):
    info = fmu_info(vendor_fmu)
    assert info.kinds == ["CS"] and info.fmi_version == "2.0"
    assert {v.name for v in info.outputs} == {"x1", "x2"}
    assert "pythonfmu" in (info.generation_tool or "").lower()


def test_info_errors(tmp_path):
    with pytest.raises(FMUReadError, match="not found"):
        fmu_info(tmp_path / "nope.fmu")
    bad = tmp_path / "bad.fmu"
    bad.write_bytes(b"not a zip")
    with pytest.raises(FMUReadError, match="cannot read the model description"):
        fmu_info(bad)


def test_close_names():
    cands = ["u[1]", "y[1]", "y[2]", "x1", "x2", "u"]
    assert "u[1]" in close_names("u[l]", cands)
    assert close_names("X1", cands)[0] == "x1"
    assert close_names("u[3]", ["u", "y"])[0] == "u"  # FMI 3 array base name


def test_cli_info_text_and_json(lin_fmu):
    r = CliRunner()
    path = lin_fmu(2, 1, 1, 3)
    res = r.invoke(_app(), ["fmu", "info", str(path)])
    assert res.exit_code == 0, res.output
    assert "FMI version    3.0" in res.output and "parameters (5)" in res.output
    res = r.invoke(_app(), ["fmu", "info", str(path), "--json"])
    assert res.exit_code == 0
    data = json.loads(res.output)
    assert data["fmi_version"] == "3.0" and data["kinds"] == ["CS", "ME"]
    assert {v["name"]: v["causality"] for v in data["variables"]}["u"] == "input"
    res = r.invoke(_app(), ["fmu", "info", "missing.fmu"])
    assert res.exit_code == 2 and "not found" in res.output
