"""Extraction folders do not outlive a native crash of an FMU (the C segv FMU of tests/plants/cfmu): with
plant.isolate the parent removes its child's folder; in process, the next process that extracts an FMU
removes the folders of processes that are gone."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cosim.fmu.instance import sweep_stale_extractions
from cosim.plants import PlantError
from cosim.plants.spec import FMUPlantSpec

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_vendor_fmus import _segv_fmu  # noqa: E402

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the test FMU is built for linux64")
MODEL = {"A": np.array([[0.0, 1.0], [-1.0, 1.0]]), "B": np.array([[0.0], [1.0]]), "C": np.eye(2)}


@pytest.mark.timeout(300)
def test_isolated_plant_folder_is_removed_after_its_child_crashed(tmp_path):
    from cosim.plants.isolated import IsolatedPlant

    fmu = _segv_fmu(tmp_path)
    spec = FMUPlantSpec(path=str(fmu), inputs=["u"], outputs=["x1", "x2"], states=["x1", "x2"],
                     parameters={"crash_at": 0.002}, isolate=True, nominal_check="off")
    p = IsolatedPlant("3", spec, MODEL, np.zeros(2), tmp_path)
    assert any(p.work_dir.iterdir())  # the child's copy of the FMU
    with pytest.raises(PlantError, match="killed by SIGSEGV"):
        for k in range(10):
            p.set_inputs(np.zeros(1))
            p.step(k * 1_000_000, 1_000_000)
    p.close()
    assert not p.work_dir.exists()


@pytest.mark.timeout(300)
def test_folders_of_a_crashed_process_are_swept(tmp_path):
    fmu = _segv_fmu(tmp_path)
    work = tmp_path / "work"
    code = ("import numpy as np\nfrom cosim.plants.fmu import FMUPlant\n"
            f"p = FMUPlant('3', {str(fmu)!r}, ['u'], ['x1', 'x2'], ['x1', 'x2'], parameters={{'crash_at': 0.002}}, "
            f"work_dir={str(work)!r})\n"
            "for k in range(10):\n    p.set_inputs(np.zeros(1)); p.step(k * 1_000_000, 1_000_000)\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=240)
    assert res.returncode == -11, res.stderr[-2000:]
    left = list(work.glob("cosim_fmu_*_3_*"))
    assert len(left) == 1 and (left[0] / "modelDescription.xml").is_file()
    assert sweep_stale_extractions(work) == left and not left[0].exists()
