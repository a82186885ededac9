"""``linearize`` on a mass-spring-damper FMU (C, Model Exchange, built here) with two vendor quirks: a stale
output read after the derivatives, and directional derivatives that cover the state derivatives only.
The right C = [[1, 0]] either way (it was [[0, 0]])."""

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

CFMU = Path(__file__).resolve().parent / "cfmu"
A_TRUE = np.array([[0.0, 1.0], [-1e4, -10.0]])

pytestmark = pytest.mark.skipif(not sys.platform.startswith(("linux", "darwin")), reason="built with cc")


@pytest.fixture(scope="module")
def msd(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("msd")
    lib = d / ("msd_me" + fmpy.sharedLibraryExtension)
    subprocess.run(["cc", "-shared", "-fPIC", "-O0", "-I", str(fmi_headers_dir()), "-o", str(lib),
                    str(CFMU / "msd_me.c")], check=True, capture_output=True)
    fmu = d / "msd_me.fmu"
    with zipfile.ZipFile(fmu, "w") as zf:
        zf.write(CFMU / "modelDescription.xml", "modelDescription.xml")
        zf.write(lib, f"binaries/{fmpy.platform}/{lib.name}")
    return fmu


@pytest.mark.parametrize("method", ["fd", "auto"])
@pytest.mark.parametrize("partial", [0.0, 1.0])
def test_c_is_right_with_stale_outputs_and_partial_directional_derivatives(msd, method, partial):
    lin = linearize_model(msd, parameters={"stale": 1.0, "partial": partial}, method=method)
    np.testing.assert_allclose(lin.A, A_TRUE, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(lin.B, [[0.0], [1.0]], atol=1e-6)
    np.testing.assert_allclose(lin.C, [[1.0, 0.0]], atol=1e-6)
    np.testing.assert_allclose(lin.D, [[0.0]], atol=1e-6)
    if method == "auto" and partial:
        assert "finite differences" in lin.method and "directional" in lin.method
