"""Study files (TOML): a base scenario and the factors that vary it, validated on load.

A study names a base scenario and how to vary it; :func:`cosim.study.expand.expand_runs` turns it into
one scenario per run. Factors combine as a full product: every ``[grid]`` point x every ``[random]``
sample x every ``[initial_states]`` seed x every ``[graphs]`` seed. ``load_study`` reports *all*
problems at once, each as ``<file>: <key>: <reason>`` (like :func:`cosim.scenario.load_scenario`).

Keys of ``[overrides]``, ``[grid]`` and ``[random]`` are dotted paths into the scenario file, written
quoted: ``"law.kappa"``, ``"run.step"``, ``"law.kind"``. See ``docs/STUDIES.md``.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from cosim.analysis.containment import DEFAULT_TOL
from cosim.errors import CosimError

# scenario tables a factor may change (the agents are varied by [initial_states] and [graphs])
SCENARIO_TABLES = ("run", "log", "model", "law", "design", "graph", "network")


class StudyError(CosimError, ValueError):
    """A study file is malformed; ``problems`` lists every ``<file>: <key>: <reason>``."""

    def __init__(self, problems: list[str]) -> None:
        self.problems = problems
        super().__init__("invalid study:\n  " + "\n  ".join(problems))


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class StudySection(_Strict):
    name: str = "study"
    base: str = Field(description="the base scenario file, relative to the study file")
    mode: Literal["inprocess", "distributed"] = "inprocess"
    keep_logs: bool = False
    tol: float = Field(DEFAULT_TOL, gt=0, description="tolerance band of the hull distance (entry time)")
    transient: float | None = Field(None, ge=0, description="seconds excluded from post-transient figures")
    diverge_above: float = Field(1e3, gt=0, description="an ultimate ||xi|| above this counts as divergence")
    seed: int = Field(0, description="seed of every random draw of the study")


class Distribution(_Strict):
    """One random factor: ``uniform`` / ``loguniform`` (low, high), ``normal`` (mean, std), ``choice`` (values)."""

    dist: Literal["uniform", "loguniform", "normal", "choice"]
    low: float | None = None
    high: float | None = None
    mean: float | None = None
    std: float | None = Field(None, gt=0)
    values: list[Any] | None = None

    @model_validator(mode="after")
    def _params(self) -> Distribution:
        if self.dist in ("uniform", "loguniform"):
            if self.low is None or self.high is None:
                raise ValueError(f"{self.dist} needs low and high")
            if not self.low < self.high:
                raise ValueError("low must be < high")
            if self.dist == "loguniform" and self.low <= 0:
                raise ValueError("loguniform needs low > 0")
        elif self.dist == "normal":
            if self.mean is None or self.std is None:
                raise ValueError("normal needs mean and std")
        elif not self.values:
            raise ValueError("choice needs a non-empty list of values")
        return self


class InitialStates(_Strict):
    """``seeds`` random initial states, each entry drawn uniformly from ``[low, high]``."""

    seeds: int = Field(ge=1)
    low: float = -2.0
    high: float = 2.0
    agents: Literal["followers", "all"] = "followers"

    @model_validator(mode="after")
    def _box(self) -> InitialStates:
        if not self.low < self.high:
            raise ValueError("low must be < high")
        return self


class Graphs(_Strict):
    """``seeds`` random graphs of :func:`cosim.generate.random_containment_graph` (Assumption 1 holds):
    they replace the base scenario's ``[graph]`` and ``[[agents]]`` by the generator's (paper's model)."""

    seeds: int = Field(ge=1)
    followers: int = Field(ge=1)
    leaders: int = Field(2, ge=1)
    extra_edges: float = Field(1.0, ge=0)
    first_seed: int = 0


class StudyModel(_Strict):
    study: StudySection
    overrides: dict[str, Any] = Field(default_factory=dict)
    grid: dict[str, list[Any]] = Field(default_factory=dict)
    random: dict[str, Any] = Field(default_factory=dict)
    initial_states: InitialStates | None = None
    graphs: Graphs | None = None


@dataclass
class Study:
    """A validated study plus where it came from."""

    spec: StudyModel
    path: Path | None
    base_path: Path
    random_samples: int
    random_factors: dict[str, Distribution]

    @property
    def name(self) -> str:
        return self.spec.study.name


def _key_problems(table: str, keys: list[str]) -> list[str]:
    out = []
    for key in keys:
        head = key.split(".", 1)[0]
        if head == "agents" and key.count(".") >= 2:  # "agents.<name>.<key>": one agent's key (issue 27)
            continue
        if "." not in key or head not in SCENARIO_TABLES:
            out.append(f"{table}.{key}: not a scenario key path: write it quoted with its table, e.g. "
                       f"\"law.kappa\" (tables: {', '.join(SCENARIO_TABLES)})")
    return out


def parse_study(text: str, path: Path | None = None) -> Study:
    """Validate study ``text``; raise :class:`StudyError` listing every problem as ``file: key: reason``."""
    where = str(path) if path is not None else "<study>"
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise StudyError([f"{where}: not valid TOML: {exc}"]) from None
    problems: list[str] = []
    random_raw = data.get("random", {}) if isinstance(data.get("random"), dict) else {}
    samples = random_raw.get("samples", 1 if random_raw else 0)
    dists: dict[str, Distribution] = {}
    for key, val in random_raw.items():
        if key == "samples":
            if not isinstance(val, int) or isinstance(val, bool) or val < 1:
                problems.append(f"{where}: random.samples: must be an integer >= 1")
            continue
        try:
            dists[key] = Distribution.model_validate(val)
        except ValidationError as exc:
            for err in exc.errors():
                loc = ".".join(str(x) for x in err["loc"])
                msg = "unknown key (misspelled?)" if err["type"] == "extra_forbidden" else err["msg"]
                problems.append(f"{where}: random.{key}{'.' + loc if loc else ''}: {msg}")
    try:
        spec = StudyModel.model_validate(data)
    except ValidationError as exc:
        for err in exc.errors():
            loc = ".".join(str(x) for x in err["loc"])
            msg = err["msg"]
            if err["type"] == "extra_forbidden":
                msg = "unknown key (misspelled?)"
            elif err["type"] == "missing":
                msg = "required key is missing"
            problems.append(f"{where}: {loc}: {msg}")
        raise StudyError(problems) from None
    problems += [f"{where}: {p}" for p in _key_problems("overrides", list(spec.overrides))]
    problems += [f"{where}: {p}" for p in _key_problems("grid", list(spec.grid))]
    problems += [f"{where}: {p}" for p in _key_problems("random", list(dists))]
    for key, values in spec.grid.items():
        if not values:
            problems.append(f"{where}: grid.{key}: needs at least one value")
    both = sorted((set(spec.grid) & set(dists)) | (set(spec.grid) & set(spec.overrides))
                  | (set(dists) & set(spec.overrides)))
    for key in both:
        problems.append(f"{where}: {key}: varied in more than one of [overrides], [grid], [random]")
    if spec.graphs is not None and any(k.startswith("graph.") for k in [*spec.grid, *dists, *spec.overrides]):
        problems.append(f"{where}: graphs: [graphs] generates the graph; do not also set graph.* keys")
    base_dir = path.parent if path is not None else Path.cwd()
    base = Path(spec.study.base)
    base_path = base if base.is_absolute() else (base_dir / spec.study.base).resolve()
    if not base_path.is_file():
        problems.append(f"{where}: study.base: no scenario file {spec.study.base!r} (relative to the study file)")
    if problems:
        raise StudyError(problems)
    return Study(spec, path, base_path, int(samples) if dists else 0, dists)


def load_study(path: str | Path) -> Study:
    """Read and validate a study file (see :func:`parse_study`); the runs are checked by
    :func:`cosim.study.expand.expand_runs`."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise StudyError([f"{path}: cannot read the study file: {exc.strerror}"]) from None
    return parse_study(text, path)
