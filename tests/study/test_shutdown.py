"""A successful study ends quietly: the Dask cluster is shut down in order (client, then each worker with
time to exit, then the scheduler), so no ``distributed.nanny - WARNING ... killing`` lines (issue 24)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from .conftest import ROOT, write_study


@pytest.mark.slow  # a whole `cosim study run` with its cluster
def test_a_study_ends_without_nanny_warnings(tmp_path: Path) -> None:
    study = write_study(tmp_path, '[overrides]\n"run.t_end" = 0.5\n\n[grid]\n"law.kappa" = [0.1, 0.2]\n',
                        base="paper_observer.toml")
    r = subprocess.run([sys.executable, "-m", "cosim", "study", "run", str(study), "--workers", "2", "--out",
                        str(tmp_path / "out")], capture_output=True, text=True, timeout=600, cwd=ROOT,
                       stdin=subprocess.DEVNULL)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "2 runs in" in r.stdout and "(ok 2)" in r.stdout, r.stdout
    assert "distributed.nanny" not in r.stderr and "killing" not in r.stderr, r.stderr[-2000:]
    assert "WARNING" not in r.stderr, r.stderr[-2000:]
