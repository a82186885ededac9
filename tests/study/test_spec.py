"""Study files: every problem at once as ``file: key: reason``; expansion is a deterministic product."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from cosim.scenario import parse_scenario
from cosim.study import StudyError, expand_runs, load_study
from cosim.study.expand import spread

from .conftest import STUDIES, write_study


def test_every_problem_reported_at_once(tmp_path: Path) -> None:
    p = write_study(tmp_path, """
mode = "cluster"
kapa = 1
[grid]
kappa = [0.1, 0.2]
"law.phi" = []
[random]
samples = 0
"law.tau" = { dist = "uniform", low = 2.0, high = 1.0 }
[initial_states]
seeds = 0
""")
    with pytest.raises(StudyError) as exc:
        load_study(p)
    problems = exc.value.problems
    text = "\n".join(problems)
    assert all(pr.startswith(f"{p}: ") for pr in problems)
    for key in ("study.mode", "study.kapa: unknown key", "initial_states.seeds", "random.samples",
                "random.law.tau: ", "low must be < high"):
        assert key in text, (key, text)


def test_key_paths_and_runs_are_checked(tmp_path: Path) -> None:
    p = write_study(tmp_path, '[grid]\nkappa = [0.1]\n"agents.x0" = [[0, 0]]\n')
    with pytest.raises(StudyError) as exc:
        load_study(p)
    assert any("grid.kappa: not a scenario key path" in pr for pr in exc.value.problems)
    assert any("grid.agents.x0: not a scenario key path" in pr for pr in exc.value.problems)
    # a value the scenario rejects is named with the run and its factors
    p = write_study(tmp_path, '[grid]\n"law.kappa" = [0.1, -1.0]\n')
    with pytest.raises(StudyError) as exc:
        expand_runs(load_study(p))
    assert len(exc.value.problems) == 1
    assert "law.kappa = -1.0" in exc.value.problems[0] and "kappa" in exc.value.problems[0]
    missing = write_study(tmp_path, "", base="no_such.toml")
    with pytest.raises(StudyError, match="study.base: no scenario file"):
        load_study(missing)


def test_expansion_is_a_deterministic_product(tmp_path: Path) -> None:
    p = write_study(tmp_path, """
seed = 7
[grid]
"law.kappa" = [0.1, 0.2]
[random]
samples = 2
"law.c2" = { dist = "loguniform", low = 1.0, high = 10.0 }
[initial_states]
seeds = 3
""")
    st = load_study(p)
    runs = expand_runs(st)
    assert len(runs) == 2 * 2 * 3
    again = expand_runs(load_study(p))
    assert [r.run_id for r in runs] == [r.run_id for r in again]
    assert len({r.run_id for r in runs}) == len(runs)
    x0 = {}
    for r in runs:
        s = parse_scenario(r.scenario_toml)
        assert s.spec.law.kappa == r.factors["law.kappa"]
        assert s.spec.law.c2 == pytest.approx(r.factors["law.c2"]) and 1.0 <= s.spec.law.c2 <= 10.0
        x0.setdefault(r.factors["x0_seed"], set()).add(tuple(s.agent("1").x0))
        assert s.agent("7").x0 == [-1.955663, 0.182236]  # leaders keep the base's states
    # initial-state seed s is the same state at every grid point and sample; seeds differ
    assert all(len(v) == 1 for v in x0.values()) and len({next(iter(v)) for v in x0.values()}) == 3
    # sample r draws the same c2 at every kappa
    c2 = {(r.factors["sample"], r.factors["law.c2"]) for r in runs}
    assert len(c2) == 2
    # a changed run gets a new id, the unchanged ones keep theirs
    p.write_text(p.read_text().replace("[0.1, 0.2]", "[0.1, 0.3]"))
    changed = expand_runs(load_study(p))
    assert sum(a.run_id == b.run_id for a, b in zip(runs, changed)) == 6


def test_spread_reaches_both_ends() -> None:
    runs = expand_runs(load_study(STUDIES / "kappa_sweep.toml"))
    few = spread(runs, 4)
    assert len(few) == 4 and few[0] is runs[0] and few[-1] is runs[-1]
    assert {r.factors["law.kind"] for r in few} == {"static", "adaptive"}


@pytest.mark.parametrize("path", sorted(STUDIES.glob("*.toml")), ids=lambda p: p.name)
def test_example_studies_are_valid_in_full(path: Path) -> None:
    st = load_study(path)
    runs = expand_runs(st)  # validates every run's scenario
    expected = {"kappa_sweep": 16, "step_map": 28, "monte_carlo": 100, "graphs": 12, "period_sweep": 6}[st.name]
    assert len(runs) == expected
    if st.name == "graphs":
        edges = set()
        for r in runs:
            data = tomllib.loads(r.scenario_toml)
            s = parse_scenario(r.scenario_toml)  # Assumption 1 is checked on parse
            assert len(s.followers) == 16
            edges.add(str(data["graph"]))
        assert len(edges) == len(runs)  # every seed a different graph


def test_cli_names_the_problem(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from cosim.cli import app

    bad = write_study(tmp_path, '[grid]\n"law.kappa" = "0.1"\n')
    r = CliRunner().invoke(app, ["study", "run", str(bad), "--out", str(tmp_path / "o")])
    assert r.exit_code == 2 and f"{bad}: grid.law.kappa:" in r.output
    assert not (tmp_path / "o").exists()  # nothing started
    good = write_study(tmp_path, "", name="good.toml")
    r = CliRunner().invoke(app, ["study", "run", str(good), "--set", "nonsense", "--out", str(tmp_path / "o")])
    assert r.exit_code == 2 and "--set 'nonsense': write KEY=VALUE" in r.output and not (tmp_path / "o").exists()
    r = CliRunner().invoke(app, ["study", "report", str(tmp_path)])
    assert r.exit_code == 2 and "not a study folder" in r.output
