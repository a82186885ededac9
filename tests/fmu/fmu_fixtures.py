"""Shared fixtures and helpers for the FMU and plant tests (imported by tests/fmu and tests/plants conftest)."""

from __future__ import annotations

import zipfile
from pathlib import Path
from typing import Callable

import numpy as np
import pytest

from cosim.fmu.build import LinearLayout, build_linear_fmu, build_vendor_fmu

PYFMUS = Path(__file__).resolve().parent / "pyfmus"

# the paper's agent (PAPER_NOTES) and the printed gain K
A_PAPER = np.array([[0.0, 1.0], [-1.0, 1.0]])
B_PAPER = np.array([[0.0], [1.0]])
K_PAPER = np.array([[-1.6203, -4.7567]])
X0_1 = np.array([-1.247052, -1.914195])


def linear_params(A, B, C, D, x0, fmi: int) -> dict:
    """Parameter values of the linear FMU (FMI 2 flattened names, FMI 3 arrays)."""
    A, B, C = (np.atleast_2d(np.asarray(m, dtype=float)) for m in (A, B, C))
    n, p = B.shape
    q = C.shape[0]
    D = np.zeros((q, p)) if D is None else np.atleast_2d(np.asarray(D, dtype=float))
    names = LinearLayout(n, p, q).parameter_names(fmi)
    out: dict = {}
    for key, M in (("A", A), ("B", B), ("C", C), ("D", D), ("x0", np.asarray(x0, dtype=float))):
        flat = np.ravel(M)
        if fmi == 3:
            out[key] = flat.tolist()
        else:
            out.update({nm: float(v) for nm, v in zip(names[key], flat)})
    return out


def io_names(n: int, p: int, q: int, fmi: int) -> dict[str, list[str]]:
    return LinearLayout(n, p, q).names(fmi)


def tamper(src: Path, dst: Path, edit: Callable[[str], str]) -> Path:
    """Copy an FMU, rewriting its modelDescription.xml with ``edit``."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == "modelDescription.xml":
                data = edit(data.decode()).encode()
            zout.writestr(item, data)
    return dst


@pytest.fixture(scope="session")
def lin_fmu() -> Callable[..., Path]:
    """``lin_fmu(n, p, q, fmi)`` -> the cached linear FMU."""
    def get(n: int = 2, p: int = 1, q: int = 2, fmi: int = 2) -> Path:
        return build_linear_fmu(n, p, q, fmi)
    return get


@pytest.fixture(scope="session")
def vendor_fmu() -> Path:
    pytest.importorskip("pythonfmu")
    return build_vendor_fmu()


@pytest.fixture(scope="session")
def test_fmus(tmp_path_factory) -> dict[str, Path]:
    """The pythonfmu test FMUs of tests/fmu/pyfmus (bad_init, nan_after, global_state)."""
    pytest.importorskip("pythonfmu")
    d = tmp_path_factory.mktemp("pyfmus")
    return {p.stem: build_vendor_fmu(p, d / f"{p.stem}.fmu") for p in sorted(PYFMUS.glob("*.py"))}
