"""A study -> its runs: one complete scenario (TOML text) per run, each with a stable run id.

The factors combine as a full product, in this order (the expansion order, also the table's):
``[grid]`` points (the first key varies slowest) x ``[random]`` samples x ``[graphs]`` seeds x
``[initial_states]`` seeds. Every random draw comes from a generator seeded by the study's
``seed``, the kind of draw and its index only, so sample ``r`` (or initial-state seed ``s``) is the
same at every grid point and in every re-run. The run id is the run's index and a hash of its
scenario text and of the study options that shape its row (mode, tol, transient, diverge_above): a
resumed study finds its finished runs by id, and a changed run gets a new id.
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import tomllib
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import tomli_w

from cosim.generate import generate_scenario
from cosim.scenario import Scenario, ScenarioError, parse_scenario

from .spec import Distribution, Study, StudyError

# the independent random streams of a study (the second entry of every generator's seed)
_STREAM_RANDOM, _STREAM_X0 = 1, 2


@dataclass(frozen=True)
class PlannedRun:
    """One run of a study: its id, the factor values that make it, and its whole scenario."""

    run_id: str
    index: int
    factors: dict[str, Any] = field(hash=False)
    scenario_toml: str = field(hash=False)


def set_path(data: dict[str, Any], key: str, value: Any) -> None:
    """Set the dotted ``key`` (``"law.kappa"``) in the nested scenario dict ``data``; ``"agents.<name>.<key>"``
    sets a key of the ``[[agents]]`` entry named ``<name>`` (e.g. ``"agents.6.period"``)."""
    if key.startswith("agents.") and isinstance(data.get("agents"), list):
        set_agent_key(data["agents"], key, value)
        return
    *tables, leaf = key.split(".")
    node = data
    for t in tables:
        nxt = node.setdefault(t, {})
        if not isinstance(nxt, dict):
            raise StudyError([f"{key}: {t!r} is not a table in the scenario"])
        node = nxt
    node[leaf] = value


def set_agent_key(agents: list[dict[str, Any]], key: str, value: Any) -> None:
    """``"agents.<name>.<leaf>" = value`` on the agent named ``<name>`` (the name may hold dots)."""
    name, leaf = key[len("agents."):].rsplit(".", 1)
    for a in agents:
        if str(a.get("name")) == name:
            a[leaf] = value
            return
    raise StudyError([f"{key}: no [[agents]] entry named {name!r} in the scenario "
                      f"(agents: {', '.join(str(a.get('name')) for a in agents)})"])


def draw(dist: Distribution, rng: np.random.Generator) -> Any:
    """One value of a ``[random]`` factor (:class:`Distribution` has checked that its parameters are given)."""
    if dist.dist in ("uniform", "loguniform"):
        assert dist.low is not None and dist.high is not None
        if dist.dist == "uniform":
            return float(rng.uniform(dist.low, dist.high))
        return float(np.exp(rng.uniform(np.log(dist.low), np.log(dist.high))))
    if dist.dist == "normal":
        assert dist.mean is not None and dist.std is not None
        return float(rng.normal(dist.mean, dist.std))
    assert dist.values
    v = dist.values[int(rng.integers(0, len(dist.values)))]
    return v.item() if isinstance(v, np.generic) else v


def _generated_agents(study: Study, graph_seed: int, base: dict[str, Any]) -> dict[str, Any]:
    """``[graph]`` and ``[[agents]]`` of the generator's scenario for ``graph_seed``."""
    g = study.spec.graphs
    assert g is not None  # called for the seeds of [graphs] only
    law = base.get("law", {}).get("kind", "static")
    text = generate_scenario(g.followers, g.leaders, seed=graph_seed, law=law, extra_edges=g.extra_edges)
    gen = tomllib.loads(text)
    return {"graph": gen["graph"], "agents": gen["agents"]}


def _random_x0(study: Study, seed: int, agents: list[dict[str, Any]]) -> None:
    ini = study.spec.initial_states
    assert ini is not None  # called for the seeds of [initial_states] only
    rng = np.random.default_rng([study.spec.study.seed, _STREAM_X0, seed])
    for a in agents:
        if ini.agents == "all" or a.get("role", "follower") == "follower":
            a["x0"] = [round(float(v), 6) for v in rng.uniform(ini.low, ini.high, size=len(a["x0"]))]


def _run_id(index: int, text: str, study: Study) -> str:
    # what a row holds depends on the scenario and on how the run is run and analysed
    o = study.spec.study
    key = f"{text}\n{o.mode}|{o.tol!r}|{o.transient!r}|{o.diverge_above!r}"
    return f"r{index:05d}-{hashlib.sha1(key.encode()).hexdigest()[:10]}"


def expand_runs(study: Study, *, overrides: dict[str, Any] | None = None, validate: bool = True) -> list[PlannedRun]:
    """Every run of ``study`` (in expansion order); ``overrides`` (dotted keys) apply last, e.g.
    ``{"run.t_end": 0.5}`` for a short test. With ``validate`` every scenario is checked and all
    problems are raised at once as :class:`StudyError` (``file: run RUN_ID (factors): reason``)."""
    spec = study.spec
    where = str(study.path) if study.path is not None else "<study>"
    try:
        base_text = study.base_path.read_text(encoding="utf-8")
        base = tomllib.loads(base_text)
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise StudyError([f"{where}: study.base: cannot read the base scenario {study.base_path.name}: "
                          f"{exc}"]) from None
    grid_keys = list(spec.grid)
    grid_points = list(itertools.product(*(spec.grid[k] for k in grid_keys))) if grid_keys else [()]
    samples = range(study.random_samples) if study.random_factors else [None]
    draws = {}
    for r in samples:
        if r is None:
            continue
        rng = np.random.default_rng([spec.study.seed, _STREAM_RANDOM, r])
        draws[r] = {k: draw(d, rng) for k, d in sorted(study.random_factors.items())}
    graph_seeds = ([spec.graphs.first_seed + g for g in range(spec.graphs.seeds)] if spec.graphs else [None])
    x0_seeds = range(spec.initial_states.seeds) if spec.initial_states else [None]
    runs: list[PlannedRun] = []
    problems: list[str] = []
    graph_cache: dict[int, dict[str, Any]] = {}
    for index, (point, r, g, s) in enumerate(itertools.product(grid_points, samples, graph_seeds, x0_seeds)):
        data = copy.deepcopy(base)
        factors: dict[str, Any] = {}
        for key, value in spec.overrides.items():
            set_path(data, key, value)
        for key, value in zip(grid_keys, point, strict=True):
            set_path(data, key, value)
            factors[key] = value
        if r is not None:
            factors["sample"] = r
            for key, value in draws[r].items():
                set_path(data, key, value)
                factors[key] = value
        if g is not None:
            if g not in graph_cache:
                graph_cache[g] = _generated_agents(study, g, data)
            data.update(copy.deepcopy(graph_cache[g]))
            factors["graph_seed"] = g
        if s is not None:
            _random_x0(study, s, data["agents"])
            factors["x0_seed"] = s
        for key, value in (overrides or {}).items():
            set_path(data, key, value)
        run_name = f"{spec.study.name}-{index:05d}"
        set_path(data, "run.name", run_name)
        text = (f"# run {index} of study {spec.study.name!r}; factors: "
                + (", ".join(f"{k} = {v!r}" for k, v in factors.items()) or "none") + "\n" + tomli_w.dumps(data))
        rid = _run_id(index, text, study)
        if validate:
            try:
                parse_scenario(text, study.base_path)
            except ScenarioError as exc:
                label = ", ".join(f"{k} = {v!r}" for k, v in factors.items())
                problems += [f"{where}: run {rid} ({label}): {p.split(': ', 1)[-1]}" for p in exc.problems]
        runs.append(PlannedRun(rid, index, factors, text))
    if problems:
        # the same mistake at every grid point is one problem to fix: show each distinct reason once
        seen: dict[str, str] = {}
        for p in problems:
            seen.setdefault(p.rsplit("): ", 1)[-1], p)
        raise StudyError(list(seen.values()))
    return runs


def scenario_of(run: PlannedRun, study: Study) -> Scenario:
    """The validated scenario of one run (FMU paths resolve against the base scenario's folder)."""
    return parse_scenario(run.scenario_toml, study.base_path)


def spread(runs: list[PlannedRun], limit: int | None) -> list[PlannedRun]:
    """``limit`` runs spread evenly over the expansion order (a reduced study that still reaches
    every end of the grid), or all runs."""
    if limit is None or limit >= len(runs):
        return list(runs)
    if limit < 1:
        raise ValueError("limit must be >= 1")
    idx = sorted({int(round(i)) for i in np.linspace(0, len(runs) - 1, limit)})
    return [runs[i] for i in idx]


__all__ = ["PlannedRun", "draw", "expand_runs", "scenario_of", "set_agent_key", "set_path", "spread"]
