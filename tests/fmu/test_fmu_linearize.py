"""``linearize``: recovers (A, B, C, D) of the linear FMU (all three methods) and of the vendor FMU."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from cosim.cli.fmu_cmd import register
from cosim.fmu.linearize import linearize, linearize_model
from cosim.plants.base import PlantError
from fmu_fixtures import A_PAPER, B_PAPER, linear_params


def _random_system(seed=7, n=3, p=2, q=2):
    rng = np.random.default_rng(seed)
    return (rng.standard_normal((n, n)), rng.standard_normal((n, p)), rng.standard_normal((q, n)),
            rng.standard_normal((q, p)))


def _close(lin, A, B, C, D, tol=1e-6):
    for got, want in zip(lin, (A, B, C, D)):
        np.testing.assert_allclose(got, want, atol=tol, rtol=tol)


@pytest.mark.parametrize("fmi", [2, 3])
def test_linear_fmu_me_directional(lin_fmu, fmi):
    A, B, C, D = _random_system()
    path = lin_fmu(3, 2, 2, fmi)
    lin = linearize_model(path, {"u[1]" if fmi == 2 else "u": 0.3 if fmi == 2 else [0.3, -0.1]},
                          parameters=linear_params(A, B, C, D, np.zeros(3), fmi))
    assert lin.method.startswith("directional")
    assert lin.states == ["x[1]", "x[2]", "x[3]"]
    _close(lin.matrices(), A, B, C, D, 1e-12)


@pytest.mark.parametrize("fmi", [2, 3])
def test_linear_fmu_me_finite_differences(lin_fmu, fmi):
    A, B, C, D = _random_system(8)
    path = lin_fmu(3, 2, 2, fmi)
    got = linearize(path, {"x[2]": 0.5}, parameters=linear_params(A, B, C, D, np.zeros(3), fmi), method="fd")
    _close(got, A, B, C, D)


@pytest.mark.parametrize("fmi", [2, 3])
def test_linear_fmu_cs_finite_differences(lin_fmu, fmi):
    """CS only: states named with the parameter that initialises them (x[i] is calculated from x0[i])."""
    A, B, C, D = _random_system(9)
    A = A - 2 * np.eye(3)
    path = lin_fmu(3, 2, 2, fmi)
    states = [f"x[{i}]:x0[{i}]" for i in (1, 2, 3)] if fmi == 2 else ["x:x0"]
    lin = linearize_model(path, {}, parameters=linear_params(A, B, C, D, [0.1, 0.2, 0.3], fmi),
                          interface="cs", states=states)
    assert lin.method.startswith("finite differences over one Co-Simulation step")
    _close(lin.matrices(), A, B, C, D)


def test_vendor_fmu_at_origin(vendor_fmu):
    """The nonlinear vendor plant linearises to the paper's (A, B) at the origin; y = x gives C = I."""
    A, B, C, D = linearize(vendor_fmu, {"x1": 0.0, "x2": 0.0, "u": 0.0}, states=["x1", "x2"])
    np.testing.assert_allclose(A, A_PAPER, atol=1e-6)
    np.testing.assert_allclose(B, B_PAPER, atol=1e-6)
    np.testing.assert_allclose(C, np.eye(2), atol=1e-9)
    np.testing.assert_allclose(D, np.zeros((2, 1)), atol=1e-9)
    # away from the origin the cubic damping shows: d(x2')/dx2 = 1 - 3 eps x2^2
    A2, *_ = linearize(vendor_fmu, {"x1": 0.0, "x2": 2.0}, states=["x1", "x2"], cs_step=1e-4, eps=1e-5)
    assert A2[1, 1] == pytest.approx(1 - 3 * 0.01 * 4.0, abs=1e-3)


def test_errors(vendor_fmu, lin_fmu):
    with pytest.raises(PlantError, match="name them"):
        linearize(vendor_fmu, {})
    with pytest.raises(PlantError, match="close names: 'x1'"):
        linearize(vendor_fmu, {}, states=["x_1", "x2"])
    with pytest.raises(PlantError, match="cannot be initialised through"):
        linearize(lin_fmu(2, 1, 1, 2), {}, interface="cs", states=["x[1]", "x[2]"])
    with pytest.raises(PlantError, match="neither"):
        linearize(lin_fmu(2, 1, 1, 2), {"nope": 1.0})


def test_cli_linearize(vendor_fmu, lin_fmu):
    app = typer.Typer()
    register(app)

    @app.callback()
    def main() -> None:
        pass

    r = CliRunner()
    res = r.invoke(app, ["fmu", "linearize", str(vendor_fmu), "--state", "x1", "--state", "x2", "--at", "x1=0",
                         "--json"])
    assert res.exit_code == 0, res.output
    data = json.loads(res.output)
    np.testing.assert_allclose(data["A"], A_PAPER, atol=1e-6)
    res = r.invoke(app, ["fmu", "linearize", str(lin_fmu(2, 1, 1, 3)), "--param", "A=[0,1,-1,1]",
                         "--param", "B=[0,1]"])
    assert res.exit_code == 0, res.output
    assert "directional derivatives" in res.output and "[-1.  1.]" in res.output
    res = r.invoke(app, ["fmu", "linearize", str(vendor_fmu)])
    assert res.exit_code == 2 and "--state" in res.output
    res = r.invoke(app, ["fmu", "build", "--n", "2", "--p", "1", "--q", "1", "--fmi", "5"])
    assert res.exit_code == 2


def test_cli_linearize_structural_parameters_and_perturbation_routes(tmp_path):
    """`--structural` sizes an FMI 3 array FMU in Configuration Mode (here n = 3); `--state x1 --state x2`
    on an FMU that overwrites its states' start values from x1_0/x2_0 perturbs through those (it printed
    A = -4605 I, C = 0 before), and says so; the affine term at the operating point is printed."""
    from cosim.fmu.build import build_linear_fmu, build_vendor_fmu

    app = typer.Typer()
    register(app)

    @app.callback()
    def main() -> None:
        pass

    r = CliRunner()
    arrays = build_linear_fmu(2, 1, 1, 3, arrays=True)
    res = r.invoke(app, ["fmu", "linearize", str(arrays), "--structural", "n=3", "--structural", "m=1",
                         "--structural", "r=1", "--param", "A=[[0,1,0],[0,0,1],[-1,-2,-3]]",
                         "--param", "B=[[0],[0],[1]]", "--param", "C=[[1,0,0]]", "--param", "D=[[0]]", "--json"])
    assert res.exit_code == 0, res.output
    data = json.loads(res.output)
    np.testing.assert_allclose(data["A"], [[0, 1, 0], [0, 0, 1], [-1, -2, -3]], atol=1e-12)
    assert data["states"] == ["x[1]", "x[2]", "x[3]"]
    res = r.invoke(app, ["fmu", "linearize", str(arrays), "--structural", "n=2.5"])
    assert res.exit_code == 2 and "--structural takes integers: n" in res.output
    pytest.importorskip("pythonfmu")
    so = build_vendor_fmu(Path(__file__).resolve().parents[1] / "plants" / "pyfmus" / "second_order.py",
                          tmp_path / "so.fmu")
    res = r.invoke(app, ["fmu", "linearize", str(so), "--state", "x1", "--state", "x2", "--at", "x1=1.0"])
    assert res.exit_code == 0, res.output
    assert "state x1 perturbed through x1_0; state x2 perturbed through x2_0" in res.output
    assert "[-1.  1.]" in res.output and "x' = [ 0. -1.], y = [1. 0.]" in res.output  # A x, x at x = (1, 0)
