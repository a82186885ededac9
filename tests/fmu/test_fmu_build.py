"""The project's linear FMU: generated for any (n, p, q), FMI 2 and 3, cached, valid, exact."""

from __future__ import annotations

import os
import zipfile
from pathlib import Path

import fmpy
import numpy as np
import pytest
from fmpy.validation import validate_fmu
from scipy.linalg import expm

from cosim.fmu.build import FMUBuildError, binary_platform, build_linear_fmu, fmi_headers_dir
from fmu_fixtures import linear_params


@pytest.mark.parametrize("fmi", [2, 3])
@pytest.mark.parametrize("dims", [(2, 1, 1), (2, 1, 2), (3, 2, 2), (1, 1, 1), (4, 1, 3)])
def test_build_validates_without_problems(dims, fmi):
    path = build_linear_fmu(*dims, fmi)
    assert path.suffix == ".fmu" and path.is_file()
    assert validate_fmu(str(path)) == []
    md = fmpy.read_model_description(str(path), validate=True, validate_variable_names=True,
                                     validate_model_structure=True)
    n, p, q = dims
    assert md.fmiVersion == f"{fmi}.0"
    assert md.coSimulation is not None and md.modelExchange is not None
    assert md.numberOfContinuousStates == n
    with zipfile.ZipFile(path) as zf:
        names = zf.namelist()
    assert f"binaries/{binary_platform(fmi)}/linear_ss{fmpy.sharedLibraryExtension}" in names
    assert binary_platform(2) == fmpy.platform and binary_platform(3) == fmpy.platform_tuple


def test_fmpy_dump_runs(capsys):
    for fmi in (2, 3):
        fmpy.dump(str(build_linear_fmu(2, 1, 1, fmi)))
    out = capsys.readouterr().out
    assert "Co-Simulation" in out and "Model Exchange" in out


def test_cache_reuses_and_rebuilds(tmp_path):
    a = build_linear_fmu(2, 1, 1, 2)
    mtime = a.stat().st_mtime_ns
    assert build_linear_fmu(2, 1, 1, 2) == a
    assert a.stat().st_mtime_ns == mtime  # not rebuilt
    out = tmp_path / "sub" / "lin.fmu"
    b = build_linear_fmu(2, 1, 1, 2, out)
    assert b == out and out.is_file()
    m2 = out.stat().st_mtime_ns
    build_linear_fmu(2, 1, 1, 2, out)
    assert out.stat().st_mtime_ns == m2  # the key stored in the FMU matches: reused
    build_linear_fmu(2, 1, 1, 3, out)  # other FMI version at the same path: rebuilt
    assert fmpy.read_model_description(str(out)).fmiVersion == "3.0"
    build_linear_fmu(2, 1, 1, 3, out, force=True)
    assert not [p for p in out.parent.iterdir() if p.name.endswith(".part")]


def test_cache_dir_env(tmp_path, monkeypatch):
    monkeypatch.setenv("COSIM_FMU_CACHE", str(tmp_path / "cache"))
    p = build_linear_fmu(1, 1, 1, 2)
    assert p.parent == tmp_path / "cache"


def test_bad_dimensions_and_compiler(monkeypatch):
    with pytest.raises(ValueError, match="n must be an integer >= 1"):
        build_linear_fmu(0, 1, 1, 2)
    with pytest.raises(ValueError, match="fmi must be 2 or 3"):
        build_linear_fmu(1, 1, 1, 4)  # type: ignore[arg-type]
    monkeypatch.setenv("CC", "no-such-compiler-xyz")
    with pytest.raises(FMUBuildError, match="no C compiler"):
        build_linear_fmu(1, 1, 1, 2, force=True)


def test_headers_found_in_fmpy():
    d = fmi_headers_dir()
    assert (d / "fmi2Functions.h").is_file() and (d / "fmi3Functions.h").is_file()
    assert str(d).startswith(os.path.dirname(fmpy.__file__))


def test_nothing_machine_specific_in_the_fmu():
    """The description names no path of this machine (the binary is built here, of course)."""
    for fmi in (2, 3):
        with zipfile.ZipFile(build_linear_fmu(2, 1, 1, fmi)) as zf:
            md = zf.read("modelDescription.xml").decode()
        repo = str(Path(__file__).resolve().parents[2])
        assert os.path.expanduser("~") not in md and repo not in md


@pytest.mark.parametrize("fmi", [2, 3])
@pytest.mark.parametrize("fmi_type", ["CoSimulation", "ModelExchange"])
def test_fmpy_simulates_it(fmi, fmi_type):
    """FMPy's own simulate_fmu (CS and ME) agrees with expm."""
    rng = np.random.default_rng(3)
    n, p, q = 3, 2, 2
    A = rng.standard_normal((n, n)) - 2 * np.eye(n)
    B = rng.standard_normal((n, p))
    C = rng.standard_normal((q, n))
    D = rng.standard_normal((q, p))
    x0 = rng.standard_normal(n)
    path = build_linear_fmu(n, p, q, fmi)
    sv = linear_params(A, B, C, D, x0, fmi)
    out = [f"y[{i + 1}]" for i in range(q)] if fmi == 2 else ["y"]
    res = fmpy.simulate_fmu(str(path), fmi_type=fmi_type, start_values=sv, stop_time=1.0, output_interval=0.25,
                            output=out, relative_tolerance=1e-10)
    y_end = np.array([res[o][-1] for o in out]).ravel() if fmi == 2 else np.asarray(res["y"][-1]).ravel()
    y_ref = C @ expm(A * 1.0) @ x0  # u = 0
    tol = 1e-12 if fmi_type == "CoSimulation" else 1e-6
    np.testing.assert_allclose(y_end, y_ref, rtol=tol, atol=tol)
