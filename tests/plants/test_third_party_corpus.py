"""A corpus of third-party FMUs, exported here by registry packages (nothing third-party in the
repository), each with its expected outcome through `cosim run`'s checks:

| FMU (exporter, FMI, interface)                                  | expected                                   |
|-----------------------------------------------------------------|--------------------------------------------|
| SecondOrderPlant (pythonfmu, 2, CS), x1_0/x2_0 mapping          | runs, = state-space run to 1e-11           |
|   (tests/plants/test_nominal_check.py)                          |                                            |
| SecondOrderPlant3 (pythonfmu3, 3, CS), x1_0/x2_0 mapping        | runs, = state-space run to 1e-11           |
| SecondOrderPlant3 with an input bias of 2                       | refused: derivative at x0                  |
| SecondOrderPlant3 without x1_0/x2_0 set (apply_x0 = false)      | refused: state after initialisation != x0  |
| OtherPlant (pythonfmu, 2, CS), A = [[0, 1], [-4, -2]]           | refused: Markov parameters, poles          |
|   (tests/plants/test_vendor_fmus.py)                            |                                            |
| msd_me -DSTUCK_EVENTS (C, 2, ME)                                | refused: never cleared newDiscreteStates-  |
|   (tests/fmu/test_fmu_events.py)                                | Needed after 100 iterations                |

qfmu is not in the corpus: it pins numpy 1.24.4 and scipy 1.10.1, which cannot be installed next to the
project's numpy 2."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from cosim.build import NominalModelError, build_plants, check_nominal_models
from cosim.inprocess import run_inprocess
from cosim.plants import PlantError

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_nominal_check import X0_3, max_log_difference, scenario  # noqa: E402

pytest.importorskip("pythonfmu3")
PYFMUS3 = Path(__file__).resolve().parent / "pyfmus3"
MAPPING = ('inputs = ["u"]\noutputs = ["x1", "x2"]\nstates = ["x1", "x2"]\napply_x0 = false\n')
OWN_X0 = f"parameters = {{ x1_0 = {X0_3[0]}, x2_0 = {X0_3[1]} }}\n"


def export3(tmp_path: Path, bias: float = 0.0) -> Path:
    """SecondOrderPlant3 exported by pythonfmu3 (its own command line, as a user would)."""
    text = (PYFMUS3 / "second_order3.py").read_text().replace("BIAS = 0.0", f"BIAS = {bias}")
    d = tmp_path / f"bias{bias:g}"
    d.mkdir()
    script = d / "second_order3.py"
    script.write_text(text)
    subprocess.run([sys.executable, "-m", "pythonfmu3", "build", "-f", str(script), "-d", str(d)], check=True,
                   capture_output=True, timeout=300)
    return d / "SecondOrderPlant3.fmu"


def plant(fmu: Path, extra: str) -> str:
    return f'type = "fmu"\npath = "{fmu}"\n' + MAPPING + extra


@pytest.mark.timeout(900)
def test_pythonfmu3_second_order_plant_runs_and_matches_the_statespace_run(tmp_path):
    s = scenario(tmp_path, "3", plant(export3(tmp_path), OWN_X0), t_end=1.0)
    assert check_nominal_models(s) == []
    run_inprocess(s, out=tmp_path / "fmu.mcap", progress=False)
    run_inprocess(scenario(tmp_path, "3", None, t_end=1.0, name="ss.toml"), out=tmp_path / "ss.mcap", progress=False)
    err = max_log_difference(tmp_path / "fmu.mcap", tmp_path / "ss.mcap", s.agent_names)
    assert err <= 1e-11, err


@pytest.mark.timeout(900)
def test_pythonfmu3_with_an_input_bias_is_refused(tmp_path):
    s = scenario(tmp_path, "3", plant(export3(tmp_path, bias=2.0), OWN_X0))
    with pytest.raises(NominalModelError, match=r"\(derivative at x0: relative difference 2 > "):
        check_nominal_models(s)


@pytest.mark.timeout(900)
def test_pythonfmu3_without_its_initial_state_is_refused(tmp_path):
    s = scenario(tmp_path, "3", plant(export3(tmp_path), 'nominal_check = "off"\n'))
    with pytest.raises(PlantError, match=r"after initialisation the FMU's state \['x1', 'x2'\] = \[0.0, 0.0\] but "
                                         r"x0 = \[1.345416, 1.374016\].*x1_0 = 1.345416, x2_0 = 1.374016"):
        build_plants(s)
