"""FMI 3 arrays and structural parameters (issue: vendor FMUs used as they come): the project's
structural-parameter FMU (``cosim fmu build --fmi 3 --arrays``) set up from the scenario in Configuration
Mode, its matrices given row-major and checked against the structural parameters, elements mapped by
name, x0 set in Event Mode; examples/vendor_fmi3_arrays.toml equals the state-space run to 1e-9."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cosim.fmu.build import build_linear_fmu
from cosim.fmu.info import fmu_info, format_info
from cosim.inprocess import run_inprocess
from cosim.log import read_log
from cosim.plants import PlantError
from cosim.plants.fmu import FMUPlant
from cosim.scenario import ScenarioError, load_scenario, parse_scenario

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = ROOT / "examples"


def _compare_logs(a: Path, b: Path, agents: list[str], rtol: float = 1e-9) -> None:
    la, lb = read_log(a), read_log(b)
    assert la.complete and lb.complete
    for agent in agents:
        for sig in lb.agent_signals(agent):
            ta, va = la.signals(agent, sig)
            tb, vb = lb.signals(agent, sig)
            np.testing.assert_array_equal(ta, tb)
            err = np.abs(va - vb).max() / max(np.abs(vb).max(), 1e-300)
            assert err <= rtol, f"agent {agent} signal {sig}: relative difference {err:.3g}"


@pytest.fixture(scope="module")
def arrays_fmu() -> Path:
    return build_linear_fmu(2, 1, 1, 3, arrays=True)


def test_info_shows_structural_parameters_and_dimensions(arrays_fmu):
    info = fmu_info(arrays_fmu)
    assert [v.name for v in info.structural_parameters] == ["n", "m", "r"]
    A = next(v for v in info.variables if v.name == "A")
    assert A.dimensions == ["n", "n"] and A.shape == [2, 2]
    text = format_info(info)
    assert "structural     n = 2, m = 1, r = 1" in text
    assert "[n,m]=2x1" in text  # B's dimensions named by their structural parameters


def test_structural_parameters_resize_the_plant(arrays_fmu):
    """n = 3, m = 2, r = 1 set in Configuration Mode: the arrays take those sizes; the step is exact."""
    A = [[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-1.0, -2.0, -3.0]]
    B = [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]
    C = [[1.0, 0.5, 0.0]]
    p = FMUPlant("a", arrays_fmu, ["u"], ["y"], ["x"], structural={"n": 3, "m": 2, "r": 1},
                 parameters={"A": A, "B": B, "C": C, "D": [[0.0, 0.0]], "x0": [1.0, 0.0, -1.0]},
                 x0_check=np.array([1.0, 0.0, -1.0]))
    try:
        assert (p.n_inputs, p.n_outputs, p.n_states) == (2, 1, 3)
        np.testing.assert_allclose(p.get_outputs(), [1.0])
        p.set_inputs(np.array([0.5, -0.25]))
        p.step(0, 100_000_000)
        from scipy.linalg import expm

        M = np.zeros((5, 5))
        M[:3, :3], M[:3, 3:] = A, B
        E = expm(M * 0.1)
        x1 = E[:3, :3] @ [1.0, 0.0, -1.0] + E[:3, 3:] @ [0.5, -0.25]
        np.testing.assert_allclose(p.get_state(), x1, rtol=1e-12, atol=1e-14)
    finally:
        p.close()


def _scenario_text(plant: str) -> str:
    text = (EXAMPLES / "vendor_fmi3_arrays.toml").read_text()
    head, _, _ = text.partition("[[agents]]")
    return head + f"""
[[agents]]
name = "1"
x0 = [1.0, 2.0]
[agents.plant]
{plant}
[[agents]]
name = "7"
role = "leader"
x0 = [0.0, 0.0]
K = [[0.0, -2.0]]
input = [{{ kind = "sin", amplitude = 4.0, omega = 2.0 }}]
"""


def test_bad_shapes_and_elements_are_named(tmp_path):
    plant = """type = "fmu"
builtin = "linear_ss_arrays"
structural = { n = 2, m = 1, r = 2, q = 3 }
parameters = { A = [[0.0, 1.0, 0.0], [-1.0, 1.0, 0.0]], B = [[0.0], [1.0]] }
inputs = ["u[2]"]
outputs = ["y"]
states = ["x"]
x0_at = "event"
"""
    text = _scenario_text(plant).replace('undirected = [[1, 2], [2, 3], [3, 4], [4, 5], [5, 6], [6, 1]]\n', "")
    text = text.replace("edges = [[7, 1], [7, 2], [8, 4]]", "edges = [[7, 1]]")
    with pytest.raises(ScenarioError) as e:
        parse_scenario(text, tmp_path / "s.toml")
    msg = str(e.value)
    assert "structural: structural parameter 'q' is not a variable of the FMU" in msg
    assert "'A' has shape (2, 2)" in msg and "2x3 matrix was given" in msg
    assert "input 'u[2]': 'u' has shape (1,)" in msg


def test_x0_not_in_event_mode_is_refused_by_the_read_back(tmp_path, arrays_fmu):
    """The FMU ignores x0 as a start value (its own x0 parameter sets x): without x0_at = "event" the
    state read back after initialisation differs, named with the FMU parameter that sets it."""
    with pytest.raises(PlantError) as e:
        FMUPlant("3", arrays_fmu, ["u"], ["y"], ["x"], structural={"n": 2, "m": 1, "r": 1},
                 parameters={"A": [[0, 1], [-1, 1]], "B": [[0], [1]], "C": [[1, 0]]},
                 x0_check=np.array([1.0, 2.0]))
    msg = str(e.value)
    assert "after initialisation the FMU's state ['x[1]', 'x[2]'] = [0.0, 0.0] but x0 = [1.0, 2.0]" in msg
    assert "parameters = { x0 = [1.0, 2.0] }, and apply_x0 = false" in msg


def test_example_equals_statespace_in_process(tmp_path):
    s = load_scenario(EXAMPLES / "vendor_fmi3_arrays.toml").with_overrides(t_end=1.0)
    assert all(s.agent(a).plant.structural == {"n": 2, "m": 1, "r": 2} for a in s.followers)
    ref = load_scenario(EXAMPLES / "paper_static.toml").with_overrides(t_end=1.0)
    run_inprocess(s, out=tmp_path / "arr.mcap", progress=False)
    run_inprocess(ref, out=tmp_path / "ss.mcap", progress=False)
    _compare_logs(tmp_path / "arr.mcap", tmp_path / "ss.mcap", ref.agent_names)


@pytest.mark.slow
def test_example_equals_statespace_distributed(tmp_path):
    from cosim.runtime import run_distributed

    s = load_scenario(EXAMPLES / "vendor_fmi3_arrays.toml").with_overrides(t_end=0.3)
    ref = load_scenario(EXAMPLES / "paper_static.toml").with_overrides(t_end=0.3)
    run_distributed(s, out=tmp_path / "arr.mcap", progress=False, group_size=4)
    run_inprocess(ref, out=tmp_path / "ss.mcap", progress=False)
    _compare_logs(tmp_path / "arr.mcap", tmp_path / "ss.mcap", ref.agent_names)
