"""The first build says it compiles (and with what), fails with a named error without a compiler, and
writes the FMU with the umask's mode (not mkstemp's 0600)."""

from __future__ import annotations

import os
import stat

import pytest

from cosim.fmu.build import CompilerNotFoundError, FMUBuildError, build_linear_fmu


def test_first_build_says_it_compiles_and_uses_the_umask(tmp_path, monkeypatch, capfd):
    monkeypatch.setenv("COSIM_FMU_CACHE", str(tmp_path / "cache"))
    monkeypatch.delenv("CC", raising=False)
    old = os.umask(0o027)
    try:
        p = build_linear_fmu(1, 1, 1, 2)
    finally:
        os.umask(old)
    err = capfd.readouterr().err
    assert "cosim: compiling the linear FMU (n=1, p=1, q=1, FMI 2) with cc" in err, err
    assert stat.S_IMODE(p.stat().st_mode) == 0o640
    assert build_linear_fmu(1, 1, 1, 2) == p  # cached: silent
    assert "compiling" not in capfd.readouterr().err


def test_no_compiler_is_a_named_error(monkeypatch, tmp_path):
    monkeypatch.setenv("COSIM_FMU_CACHE", str(tmp_path / "cache"))
    monkeypatch.setenv("CC", "no-such-compiler-xyz")
    with pytest.raises(CompilerNotFoundError, match="no C compiler: 'no-such-compiler-xyz' is not on PATH") as ei:
        build_linear_fmu(1, 1, 1, 2, force=True)
    assert isinstance(ei.value, FMUBuildError) and "install gcc or clang, or set $CC" in str(ei.value)
