"""Plant backends: ``PlantSpec`` is a discriminated union on ``type`` (one spec class per backend, each with only
its keys), every backend is registered by name, and what the runners ask of a plant is the backend's answer."""

from __future__ import annotations

import typing
from pathlib import Path

import numpy as np
import pytest

from cosim.plants.backend import Backend
from cosim.plants.registry import BACKENDS, backend, backend_of, register_backend
from cosim.plants.spec import PLANT_SPECS, FMUPlantSpec, PlantSpec, StateSpacePlantSpec, parse_plant_spec
from cosim.scenario import ScenarioError, parse_scenario

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
PAPER = (EXAMPLES / "paper_static.toml").read_text()


def _with_plant(agent: str, table: str) -> str:
    head = f'[[agents]]\nname = "{agent}"\n'
    at = PAPER.index(head)
    end = PAPER.index("\n", PAPER.index("x0 = ", at)) + 1
    return PAPER[:end] + "[agents.plant]\n" + table + PAPER[end:]


def _problems(text: str) -> list[str]:
    with pytest.raises(ScenarioError) as e:
        parse_scenario(text)
    return e.value.problems


def test_every_union_member_has_a_registered_backend():
    members = [typing.get_args(a)[0] for a in typing.get_args(typing.get_args(PlantSpec)[0])]
    assert members == list(PLANT_SPECS.values())
    assert list(BACKENDS) == list(PLANT_SPECS)
    for name, b in BACKENDS.items():
        assert isinstance(b, object) and b.name == name and b.spec_class is PLANT_SPECS[name]
        assert backend(name) is b
    with pytest.raises(KeyError, match="no plant backend 'modelica'"):
        backend("modelica")


def test_a_backend_must_own_its_union_member():
    class Wrong:
        name = "fmu"
        spec_class = StateSpacePlantSpec

    with pytest.raises(ValueError, match="is not the PlantSpec union's member for type = 'fmu'"):
        register_backend(typing.cast(Backend, Wrong()))
    assert backend("fmu").spec_class is FMUPlantSpec


def test_the_type_picks_the_spec_class():
    assert type(parse_plant_spec({})) is StateSpacePlantSpec  # type omitted: statespace, as before
    fmu = parse_plant_spec({"type": "fmu", "builtin": "linear_ss", "fmi": 3})
    assert type(fmu) is FMUPlantSpec and fmu.fmi == 3
    assert backend_of(fmu).runs_native_code and backend_of(fmu).isolatable
    ss = parse_plant_spec({"A": [[0.0, 1.0], [-1.0, 0.0]]})
    assert not backend_of(ss).runs_native_code and not backend_of(ss).isolatable
    assert ss.matrix_overrides() == {"A": [[0.0, 1.0], [-1.0, 0.0]]}
    assert not ss.own_motion and FMUPlantSpec(inputs=[]).own_motion and not FMUPlantSpec().own_motion
    assert FMUPlantSpec(path="a.fmu").checks_nominal and not FMUPlantSpec(builtin="linear_ss").checks_nominal
    assert not FMUPlantSpec(path="a.fmu", nominal_check="off").checks_nominal and not ss.checks_nominal


def test_a_key_of_another_backend_names_the_key_the_agent_and_the_backend():
    probs = _problems(_with_plant("3", 'path = "x.fmu"\n'))
    assert probs == ["<scenario>: agents[2 (name '3')].plant.path: only a plant with type = 'fmu' takes path; "
                     "this plant has type = 'statespace'"], probs
    probs = _problems(_with_plant("1", 'type = "fmu"\nbuiltin = "linear_ss"\nA = [[0.0, 1.0], [-1.0, 0.0]]\n'))
    assert probs == ["<scenario>: agents[0 (name '1')].plant.A: only a plant with type = 'statespace' takes A; "
                     "this plant has type = 'fmu' (the design's model of an FMU is plant.nominal)"], probs


def test_unknown_keys_and_types_keep_their_errors():
    probs = _problems(_with_plant("3", 'type = "fmu"\nbuiltin = "linear_ss"\npaht = "x.fmu"\n'))
    assert probs == ["<scenario>: agents[2 (name '3')].plant.paht: unknown key (misspelled?)"], probs
    probs = _problems(_with_plant("3", 'type = "modelica"\n'))
    assert probs == ["<scenario>: agents[2 (name '3')].plant.type: Input should be 'statespace' or 'fmu'"], probs
    probs = _problems(_with_plant("3", 'type = "fmu"\nbuiltin = "linear_ss"\nfmi = 4\n'))
    assert probs == ["<scenario>: agents[2 (name '3')].plant.fmi: Input should be 2 or 3"], probs


def test_backends_answer_for_the_runners():
    model = {"A": np.array([[0.0, 1.0], [-2.0, -1.0]]), "B": np.array([[0.0], [1.0]]), "C": np.eye(2)}
    ss, fmu = StateSpacePlantSpec(), FMUPlantSpec(builtin="linear_ss", fmi=3)
    phi_gamma = backend_of(ss).step_map(ss, model, 0.01)
    assert phi_gamma is not None and phi_gamma.shape == (2, 3)
    assert backend_of(fmu).step_map(fmu, model, 0.01) is None
    assert backend_of(fmu).project_fmu(fmu, model) == (2, 1, 2, 3)
    assert backend_of(ss).project_fmu(ss, model) is None
    m = {"A": model["A"], "B": model["B"], "C": model["C"], "D": np.zeros((2, 1))}
    assert backend_of(ss).describe(ss, m)["D"] == [[0.0], [0.0]]
    assert backend_of(fmu).describe(fmu, m) == {"builtin": "linear_ss", "path": None, "source": None, "fmi": 3}
    s = parse_scenario(_with_plant("3", 'type = "fmu"\nbuiltin = "linear_ss"\n'))
    assert [a.name for a in s.spec.agents if backend_of(a.plant).runs_native_code] == ["3"]
