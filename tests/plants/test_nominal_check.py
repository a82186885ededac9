"""The nominal check compares models, not coordinates (cosim.plants.nominal), with real FMUs: the pythonfmu
SecondOrderPlant (tests/plants/pyfmus/second_order.py, exported here; variants by rewriting its A / BIAS
lines) and the project's C linear FMU (cosim.fmu.build) parameterised in another state basis. x0 is
applied or refused in every apply_x0 mode."""

from __future__ import annotations

import re
import sys
from pathlib import Path

import numpy as np
import pytest

from cosim.build import NominalModelError, build_plants, check_nominal_models
from cosim.fmu.build import LinearLayout, build_linear_fmu, build_vendor_fmu
from cosim.fmu.linearize import LinearizationUndecided, linearize_model
from cosim.inprocess import run_inprocess
from cosim.log import read_log
from cosim.plants import PlantError

ROOT = Path(__file__).resolve().parents[2]
PYFMUS = Path(__file__).resolve().parent / "pyfmus"
PAPER = (ROOT / "examples" / "paper_static.toml").read_text()
A = np.array([[0.0, 1.0], [-1.0, 1.0]])
B = np.array([[0.0], [1.0]])
X0_3 = [1.345416, 1.374016]
# docs/SCENARIO.md's mapping for an FMU that takes its initial state from its own parameters
X0_MAPPING = ('inputs = ["u"]\noutputs = ["x1", "x2"]\nstates = ["x1", "x2"]\n'
              f"parameters = {{ x1_0 = {X0_3[0]}, x2_0 = {X0_3[1]} }}\napply_x0 = false\n")

pytest.importorskip("pythonfmu")


def scenario_text(agent: str, plant: str | None, t_end: float) -> str:
    text = PAPER.replace("t_end = 50.0", f"t_end = {t_end}")
    if plant is None:
        return text
    m = re.search(rf'\[\[agents\]\]\nname = "{agent}"\nx0 = \[[^\]]*\]\n', text)
    return text[:m.end()] + "[agents.plant]\n" + plant + text[m.end():]


def scenario(tmp_path: Path, agent: str, plant: str | None, t_end: float = 0.1, name: str = "s.toml"):
    from cosim.scenario import parse_scenario

    text = scenario_text(agent, plant, t_end)
    path = tmp_path / name
    path.write_text(text)
    return parse_scenario(text, path)


def variant(tmp_path: Path, name: str, *, a: str | None = None, bias: float | None = None,
            init: str | None = None) -> Path:
    """The SecondOrderPlant script with its A, BIAS or initial-state line rewritten, exported to an FMU."""
    text = (PYFMUS / "second_order.py").read_text()
    if a is not None:
        text = text.replace("A = np.array([[0.0, 1.0], [-1.0, 1.0]])", f"A = np.array({a})")
    if bias is not None:
        text = text.replace("BIAS = 0.0", f"BIAS = {bias}")
    if init is not None:
        text = text.replace("self.x1, self.x2 = self.x1_0, self.x2_0", init)
    script = tmp_path / f"{name}.py"
    script.write_text(text)
    return build_vendor_fmu(script, tmp_path / f"{name}.fmu")


def fmu_plant(path: Path, mapping: str = X0_MAPPING) -> str:
    return f'type = "fmu"\npath = "{path}"\n' + mapping


def max_log_difference(a: Path, b: Path, agents) -> float:
    la, lb = read_log(a), read_log(b)
    assert la.complete and lb.complete
    worst = 0.0
    for agent in agents:
        sigs = [g for g in lb.agent_signals(agent) if g in la.agent_signals(agent)]
        assert "y" in sigs and "u" in sigs
        for sig in sigs:
            ta, va = la.signals(agent, sig)
            tb, vb = lb.signals(agent, sig)
            np.testing.assert_array_equal(ta, tb)
            worst = max(worst, float(np.abs(va - vb).max()))
    return worst


@pytest.mark.timeout(900)
def test_second_order_plant_with_the_documented_x0_mapping_runs_and_matches_the_statespace_run(tmp_path):
    """The check is on (default), linearises the FMU through x1_0/x2_0 (its states' own start values are
    overwritten at initialisation), passes it, and the run equals the state-space run to 1e-11."""
    fmu = build_vendor_fmu(PYFMUS / "second_order.py", tmp_path / "so.fmu")
    s = scenario(tmp_path, "3", fmu_plant(fmu), t_end=1.0)
    assert s.agent("3").plant.nominal_check == "refuse"
    assert check_nominal_models(s) == []  # decided, and it agrees: no warning at all
    r = run_inprocess(s, out=tmp_path / "fmu.mcap", progress=False)
    assert not [w for w in r.warnings if "nominal" in w], r.warnings
    run_inprocess(scenario(tmp_path, "3", None, t_end=1.0, name="ss.toml"), out=tmp_path / "ss.mcap", progress=False)
    err = max_log_difference(tmp_path / "fmu.mcap", tmp_path / "ss.mcap", s.agent_names)
    assert err <= 1e-11, err


def test_linearize_perturbs_through_the_initial_state_parameters(tmp_path):
    """`cosim fmu linearize --state x1 --state x2` gave A = -4605 I, C = 0 (the perturbation of x1's start
    value did not take): now the state is read back and x1_0 is used, as `--state x1:x1_0` does."""
    fmu = build_vendor_fmu(PYFMUS / "second_order.py", tmp_path / "so.fmu")
    for states in (["x1", "x2"], ["x1:x1_0", "x2:x2_0"]):
        lin = linearize_model(fmu, {"x1": X0_3[0], "x2": X0_3[1]}, states=states)
        np.testing.assert_allclose(lin.A, A, atol=1e-6)
        np.testing.assert_allclose(lin.B, B, atol=1e-6)
        np.testing.assert_allclose(lin.C, np.eye(2), atol=1e-9)
        np.testing.assert_allclose(lin.dx0, A @ X0_3, atol=1e-6)  # the affine term: x' at x0, u = 0
        np.testing.assert_allclose(lin.y0, X0_3, atol=1e-12)
    assert "x1 perturbed through x1_0" in lin.method


def test_perturbation_that_does_not_take_is_undecided_and_the_run_goes_on(tmp_path):
    """An FMU that sets its state itself (here: to agent 3's x0, so x0 is right): the linearisation says
    it cannot decide and why; the check says so and the run goes on, never blaming the model."""
    fmu = variant(tmp_path, "fixed", init=f"self.x1, self.x2 = {X0_3[0]}, {X0_3[1]}")
    with pytest.raises(LinearizationUndecided, match=r"the perturbation of state 'x1' does not take \(set x1 = "):
        linearize_model(fmu, {"x1": X0_3[0], "x2": X0_3[1]}, states=["x1", "x2"])
    s = scenario(tmp_path, "3", fmu_plant(fmu))
    said = check_nominal_models(s)
    assert len(said) == 1 and "plant.nominal_check cannot decide" in said[0] and "does not take" in said[0], said
    assert "differs from the nominal model" not in said[0]
    r = run_inprocess(s, out=tmp_path / "u.mcap", progress=False)
    assert r.steps == s.steps and any("cannot decide" in w for w in r.warnings)


@pytest.mark.parametrize("kind", ["bias", "pole"])
def test_input_bias_or_a_wrong_pole_is_refused(tmp_path, kind):
    """x' = A x + B (u + 2) has the nominal Jacobians (the old check passed it): its x' at x0 differs. A
    wrong pole (A = [[0, 1], [-4, -2]]) differs in the Markov parameters and the poles."""
    fmu = variant(tmp_path, kind, bias=2.0) if kind == "bias" else variant(tmp_path, kind, a="[[0.0, 1.0], [-4.0, -2.0]]")
    s = scenario(tmp_path, "3", fmu_plant(fmu))
    with pytest.raises(NominalModelError) as e:
        check_nominal_models(s)
    msg = str(e.value)
    crit = {k: float(v) for k, v in re.findall(r"([A-Za-z][A-Za-z0-9 ]*?) ([0-9.e+-]+|inf)(?=[,)])",
                                                  msg.split("all criteria: ")[1].split("):")[0] + ")")}
    assert "derivative at x0" in crit and "Markov parameters" in crit, msg
    if kind == "bias":  # the Jacobians agree, the operating point does not
        assert crit["derivative at x0"] == pytest.approx(2.0, rel=1e-6)
        assert max(crit["Markov parameters"], crit["poles"], crit["DC gain"]) < 1e-5
    else:  # the model itself differs
        assert crit["Markov parameters"] > 1 and crit["poles"] > 1
    if kind == "bias":
        assert re.search(r"all criteria: Markov parameters [0-9.e-]+, poles [0-9.e-]+", msg)
        assert "eig(A) = [0.5-0.866j, 0.5+0.866j]; at x0: x' = [[1.37402, 2.0286]]" in msg  # B (u + 2) at u = 0
        assert "nominal: A = [[0, 1], [-1, 1]]" in msg and "at x0: x' = [[1.37402, 0.0286]]" in msg
    else:
        assert "poles" in msg and "eig(A) = [-1-1.732j, -1+1.732j]" in msg


def _linear_fmu_plant(T: np.ndarray, A_true: np.ndarray = A) -> str:
    """The project's C linear FMU (FMI 2, no states mapped) with its states in the basis z = T x."""
    Ti = np.linalg.inv(T)
    C = np.eye(2)
    names = LinearLayout(2, 1, 2).parameter_names(2)
    vals = {"A": T @ A_true @ Ti, "B": T @ B, "C": C @ Ti, "D": np.zeros((2, 1)), "x0": T @ np.array(X0_3)}
    params = ", ".join(f'"{nm}" = {float(v)!r}' for key, M in vals.items() for nm, v in zip(names[key], np.ravel(M)))
    io = LinearLayout(2, 1, 2).names(2)
    path = build_linear_fmu(2, 1, 2, 2)
    return (f'type = "fmu"\npath = "{path}"\ninputs = {io["inputs"]}\noutputs = {io["outputs"]}\n'
            f"parameters = {{ {params} }}\n").replace("'", '"')


@pytest.mark.parametrize("basis", ["negated", "permuted"])
def test_an_fmu_in_another_state_basis_passes_and_matches(tmp_path, basis):
    """Same plant, states z = -x or z = (x2, x1): the check (Model Exchange, through the FMU's own
    continuous states) passes it; x0 is checked through y(0) = C x0; the run matches the state-space run."""
    T = -np.eye(2) if basis == "negated" else np.array([[0.0, 1.0], [1.0, 0.0]])
    s = scenario(tmp_path, "3", _linear_fmu_plant(T), t_end=1.0)
    assert check_nominal_models(s) == []
    run_inprocess(s, out=tmp_path / "fmu.mcap", progress=False)
    run_inprocess(scenario(tmp_path, "3", None, t_end=1.0, name="ss.toml"), out=tmp_path / "ss.mcap", progress=False)
    err = max_log_difference(tmp_path / "fmu.mcap", tmp_path / "ss.mcap", s.agent_names)
    assert err <= 1e-9, err


def test_an_fmu_in_another_basis_with_a_wrong_pole_is_refused(tmp_path):
    s = scenario(tmp_path, "3", _linear_fmu_plant(-np.eye(2), np.array([[0.0, 1.0], [-4.0, -2.0]])))
    with pytest.raises(NominalModelError, match=r"all criteria: Markov parameters [1-9][0-9.]*, poles [1-9]"):
        check_nominal_models(s)


@pytest.mark.skipif(not sys.platform.startswith(("linux", "darwin")), reason="built with cc")
def test_a_model_exchange_fmu_is_linearised_at_x0(tmp_path):
    """The C mass-spring-damper (Model Exchange, tests/fmu/cfmu) with k = 1, c = -1 is the paper's agent
    seen through y = x1; x0 goes to its states x1, x2 as start values. The check linearises it at x0, not
    at its default state 0 (there the output would be 0, not C x0: "output at x0" 1), and passes it; the
    state read back after initialisation is x0."""
    from cosim.build import linearize_plant
    from test_fmu_events import _msd_me

    from cosim.scenario import parse_scenario

    fmu = _msd_me(tmp_path)
    text = (ROOT / "examples" / "paper_observer.toml").read_text()  # the paper's agents, y = x1
    head = '[[agents]]\nname = "3"\nx0 = [1.345416, 1.374016]\n'
    assert head in text
    text = text.replace(head, head + f'[agents.plant]\ntype = "fmu"\npath = "{fmu}"\ninputs = ["u"]\n'
                        'outputs = ["y"]\nstates = ["x1", "x2"]\n'
                        "parameters = { k = 1.0, c = -1.0, stale = 0.0, partial = 0.0 }\n")
    (tmp_path / "o.toml").write_text(text)
    s = parse_scenario(text, tmp_path / "o.toml")
    lin = linearize_plant(s, "3")
    assert "Model Exchange" in lin.method and lin.at == {"x1": X0_3[0], "x2": X0_3[1], "u": 0.0}, lin
    np.testing.assert_allclose(lin.y0, [X0_3[0]], rtol=1e-12)
    np.testing.assert_allclose(lin.dx0, A @ X0_3, rtol=1e-9)
    assert check_nominal_models(s) == []
    plants = build_plants(s)
    try:
        np.testing.assert_array_equal(plants["3"].get_state(), X0_3)
    finally:
        for p in plants.values():
            p.close()


@pytest.mark.parametrize("mode", ["apply_x0", "own_parameters", "no_states"])
def test_x0_not_applied_is_refused_in_every_mode(tmp_path, mode):
    """The SecondOrderPlant takes its state from x1_0, x2_0: with apply_x0 (start values overwritten), with
    apply_x0 = false and no parameters (it starts at 0), and without states mapped (y(0) = 0 != C x0)."""
    fmu = build_vendor_fmu(PYFMUS / "second_order.py", tmp_path / "so.fmu")
    mapping = {"apply_x0": 'inputs = ["u"]\noutputs = ["x1", "x2"]\nstates = ["x1", "x2"]\n',
               "own_parameters": 'inputs = ["u"]\noutputs = ["x1", "x2"]\nstates = ["x1", "x2"]\napply_x0 = false\n',
               "no_states": 'inputs = ["u"]\noutputs = ["x1", "x2"]\n'}[mode]
    s = scenario(tmp_path, "3", fmu_plant(fmu, mapping + 'nominal_check = "off"\n'))
    with pytest.raises(PlantError) as e:
        build_plants(s)
    msg = str(e.value)
    if mode == "no_states":
        assert ("agent '3': no states are mapped and after initialisation the FMU's output ['x1', 'x2'] = [0.0, 0.0] "
                "but y(0) = C x0 = [1.345416, 1.374016]") in msg, msg
        assert "Add the mapping: states = ['x1', 'x2']" in msg
    else:
        assert ("agent '3': after initialisation the FMU's state ['x1', 'x2'] = [0.0, 0.0] but x0 = "
                "[1.345416, 1.374016]") in msg, msg
        assert "parameters = { x1_0 = 1.345416, x2_0 = 1.374016 }" in msg


@pytest.mark.distributed
@pytest.mark.timeout(900)
def test_internal_step_override_is_reported_once_by_both_runtimes(tmp_path):
    """The plant.internal_step warning comes from the load-time checks, so the distributed result and log
    carry it as the in-process ones do (once)."""
    from cosim.runtime import run_distributed

    fmu = build_vendor_fmu(PYFMUS / "second_order.py", tmp_path / "so.fmu")
    s = scenario(tmp_path, "3", fmu_plant(fmu) + "internal_step = 1e-3\n", t_end=0.05)
    said = "agent '3': plant.internal_step = 0.001 s overrides the FMU's declared fixedInternalStepSize = None s"
    for run, name in ((run_inprocess, "i.mcap"), (run_distributed, "d.mcap")):
        r = run(s, out=tmp_path / name, progress=False)
        assert sum(w.count(said) for w in r.warnings) == 1, r.warnings
        log = read_log(tmp_path / name)
        assert sum(e["message"].count(said) for e in log.events if e["kind"] == "warning") == 1, log.events
