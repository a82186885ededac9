"""Scenario files (TOML): everything a run needs, validated on load.

A scenario names the agents (plant, initial state, role), the graph, the leaders' input signals, the law
and its parameters, the macro step and the horizon. ``load_scenario`` reports *all* problems at once, each
as ``<file>: <key>: <reason>``, so a user fixes a broken file in one pass. See ``examples/`` for files.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, ValidationInfo, field_validator, model_validator

from cosim.errors import CosimError
from cosim.plants.spec import Matrix, PlantSpec, reject_booleans

LawKind = Literal["discontinuous", "static", "adaptive", "observer", "observer_adaptive"]
OBSERVER_LAWS = ("observer", "observer_adaptive")
ADAPTIVE_LAWS = ("adaptive", "observer_adaptive")
NS_PER_S = 1_000_000_000
MAX_STATE = 1e150  # largest |x0| entry: its square (in x^T P x) still fits a float64


class ScenarioError(CosimError, ValueError):
    """A scenario is malformed; ``problems`` lists every ``<file>: <key>: <reason>``."""

    def __init__(self, problems: list[str]) -> None:
        self.problems = problems
        super().__init__("invalid scenario:\n  " + "\n  ".join(problems))


class _Strict(BaseModel):
    # NaN and infinities are refused wherever a number is read (x0, gains, kappa, c1, c2, matrices)
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    @field_validator("*", mode="before")
    @classmethod
    def _no_booleans(cls, v: Any, info: ValidationInfo) -> Any:
        """``true`` is not the number 1 (pydantic would take it as one)."""
        return reject_booleans(v, cls.model_fields[info.field_name].annotation)


class RunSpec(_Strict):
    name: str = "run"
    step: float = Field(gt=0, description="macro step h [s]")
    t_end: float = Field(gt=0, description="horizon [s]")
    seed: int = 0
    pacing: Literal["asap", "realtime"] = "asap"
    realtime_factor: float = Field(1.0, gt=0)


class LogSpec(_Strict):
    """Logging interval: ``every`` k-th macro step, or a time ``interval`` [s]; neither means automatic
    (at most ``max_records`` recorded steps, so a 500,000-step run stays well under 100 MB)."""

    every: int | None = Field(None, ge=1)
    interval: float | None = Field(None, gt=0)
    max_records: int = Field(20_000, ge=2)

    @model_validator(mode="after")
    def _one_of(self) -> LogSpec:
        if self.every is not None and self.interval is not None:
            raise ValueError("give either 'every' or 'interval', not both")
        return self


class ModelSpec(_Strict):
    A: Matrix
    B: Matrix
    C: Matrix | None = None
    D: Matrix | None = None


ScalarOrPerAgent = float | dict[str, float]


class LawSpec(_Strict):
    kind: LawKind
    kappa: float = Field(0.1, gt=0, description="boundary-layer width")
    phi: ScalarOrPerAgent = 0.005
    tau: ScalarOrPerAgent = 5.0
    d0: ScalarOrPerAgent = 1.0
    c1: float | Literal["auto"] = "auto"
    c2: float | Literal["auto"] = "auto"
    step_check: Literal["refuse", "warn", "off"] = "refuse"
    # observer laws: a leader feeds back its state (u_j = K_j x_j + w_j) or its own estimate (K_j v_j + w_j)
    leader_feedback: Literal["state", "estimate"] = "state"

    @field_validator("c1", "c2")
    @classmethod
    def _positive(cls, v: Any) -> Any:
        if v != "auto" and v <= 0:
            raise ValueError("must be > 0 or 'auto'")
        return v

    @field_validator("phi", "tau")
    @classmethod
    def _positive_map(cls, v: Any) -> Any:
        vals = v.values() if isinstance(v, dict) else [v]
        if any(x <= 0 for x in vals):
            raise ValueError("must be > 0")
        return v


class DesignSpec(_Strict):
    """Designed quantities: ``"auto"`` (LMI (7), observer by pole placement) or given by hand."""

    P: Matrix | Literal["auto"] = "auto"
    K: Matrix | Literal["auto"] = "auto"
    Gamma: Matrix | Literal["auto"] = "auto"
    L: Matrix | Literal["auto"] = "auto"
    observer_poles: list[float] | None = None
    gamma_margin: float = Field(1.05, ge=1.0, description="c2 = 'auto' is gamma_margin * max_j gamma_j")
    P_for_K: Literal["min_bound", "centre"] = "min_bound"


class GraphSpec(_Strict):
    """``edges``: ``[from, to]`` pairs, "from" sends to "to" (a_to,from = 1); ``undirected``: both ways."""

    edges: list[tuple[str, str]] = Field(default_factory=list)
    undirected: list[tuple[str, str]] = Field(default_factory=list)

    @field_validator("edges", "undirected", mode="before")
    @classmethod
    def _names(cls, v: Any) -> Any:
        if isinstance(v, list):
            return [[str(a) for a in e] if isinstance(e, list) else e for e in v]
        return v

    def directed_edges(self) -> list[tuple[str, str]]:
        out = list(self.edges)
        for a, b in self.undirected:
            out += [(a, b), (b, a)]
        return out


class SignalTermSpec(_Strict):
    """A term of w_j(t): ``sin``/``cos``/``const`` (amplitude, omega, phase), or ``fmu``: the output(s)
    ``output`` of a signal FMU with no inputs (``path`` to a .fmu or ``source`` a pythonfmu script, relative
    to the scenario), sampled at the macro steps and scaled by ``amplitude`` (default 1)."""

    kind: Literal["sin", "cos", "const", "fmu"]
    amplitude: float | list[float] | None = None
    omega: float = 0.0
    phase: float = 0.0
    path: str | None = None
    source: str | None = None
    output: str | list[str] | None = None

    @model_validator(mode="after")
    def _fields_of_kind(self) -> SignalTermSpec:
        if self.kind == "fmu":
            if (self.path is None) == (self.source is None):
                raise ValueError("a signal term with kind = 'fmu' needs exactly one of path = '....fmu' or "
                                 "source = '....py' (pythonfmu)")
            if not self.output:
                raise ValueError("a signal term with kind = 'fmu' needs output = 'NAME' (the FMU output for w_j)")
        else:
            if self.amplitude is None:
                raise ValueError(f"a {self.kind!r} term needs an amplitude")
            if self.path or self.source or self.output:
                raise ValueError("path, source and output belong to kind = 'fmu' terms")
        return self


class AgentSpec(_Strict):
    name: str
    role: Literal["follower", "leader"] = "follower"
    x0: list[float]
    v0: list[float] | None = None
    K: Matrix | None = None
    input: list[SignalTermSpec] = Field(default_factory=list)
    plant: PlantSpec = Field(default_factory=PlantSpec)
    # multi-rate agents (cosim.multirate): the controller acts every `period` macro steps from step `phase`
    period: int = Field(1, ge=1, description="controller period [macro steps]")
    phase: int = Field(0, ge=0, description="first step of the controller [macro steps], below the period")

    @field_validator("name", mode="before")
    @classmethod
    def _str_name(cls, v: Any) -> Any:
        return str(v) if isinstance(v, int) and not isinstance(v, bool) else v

    @field_validator("x0", "v0")
    @classmethod
    def _simulable(cls, v: list[float] | None) -> list[float] | None:
        # finite is not enough: a state of 1e308 overflows the first product of the loop
        if v is not None and any(abs(x) > MAX_STATE for x in v):
            raise ValueError(f"entries must be below {MAX_STATE:g} in magnitude (larger ones overflow float64)")
        return v


class NetworkSpec(_Strict):
    """Zenoh networking for the distributed runtime (loopback peer mode by default)."""

    listen: list[str] = Field(default_factory=lambda: ["tcp/127.0.0.1:0"])
    connect: list[str] = Field(default_factory=list)
    username: str | None = None
    password: str | None = None
    tls_root_ca: str | None = None
    tls_cert: str | None = None
    tls_key: str | None = None
    group_size: int = Field(1, ge=1, description="nodes hosted per worker process")
    step_timeout: float = Field(2.0, gt=0, description="seconds one step may compute, while its process keeps "
                                "responding, before the node is called hung")
    # failure detector knobs (docs/PROTOCOL.md, Failure semantics); None: the default
    heartbeat_timeout: float | None = Field(None, gt=0, description="seconds a process's heartbeats may lag "
                                            "behind the other processes' before it is not responding (default 10)")
    lease: float | None = Field(None, gt=0, description="Zenoh link lease [s]: a link silent this long is "
                                "closed (default 10)")
    startup_timeout: float | None = Field(None, gt=0, description="seconds for every node to be alive and ready "
                                          "(default 120 + 2 per process; 600 for nodes started by hand)")
    stall_timeout: float | None = Field(None, gt=0, description="seconds with no node progressing and none "
                                        "computing before the run is stalled (default 30)")
    cluster: str | None = Field(None, description="address of a running Dask scheduler (tcp://HOST:8786) whose "
                                "workers run the nodes (docs/DISTRIBUTED.md); --cluster on the command line")


class PlacementSpec(_Strict):
    """``[placement]``: which Dask workers run which agents' nodes (``cosim.runtime.placement``). Each table maps
    a target (a worker name or address, or ``resource:NAME``) to a list of agents or ``"*"`` (the rest)."""

    controllers: dict[str, list[str] | Literal["*"]] = Field(default_factory=dict)
    plants: dict[str, list[str] | Literal["*"]] = Field(default_factory=dict)

    @model_validator(mode="before")
    @classmethod
    def _names(cls, data: Any) -> Any:
        if isinstance(data, dict):
            data = {k: ({t: [str(a) if isinstance(a, int) and not isinstance(a, bool) else a for a in v]
                         if isinstance(v, list) else v for t, v in val.items()} if isinstance(val, dict) else val)
                    for k, val in data.items()}
        return data


class ManipulatorSpec(_Strict):
    """One ``[[manipulators]]`` table (docs/MANIPULATORS.md)."""

    kind: Literal["delay", "loss", "dropout", "switching", "saturation", "quantization", "noise", "fault"]
    # target: agents, edges [from, to], or a signal (y, u, v) of the agents
    agents: list[str] | None = None
    edges: list[tuple[str, str]] | None = None
    signal: Literal["y", "u", "v"] | None = None
    # time window [t_start, t_end] in seconds (t_end may be omitted: to the end of the run)
    window: list[float] = Field(default_factory=lambda: [0.0])
    n: int | None = Field(None, ge=1, description="delay: macro steps")
    p: float | None = Field(None, ge=0.0, le=1.0, description="loss: probability a message is lost")
    sigma: float | None = Field(None, gt=0.0, description="noise: standard deviation")
    limit: float | None = Field(None, gt=0.0, description="saturation: |u_c| <= limit")
    quantum: float | None = Field(None, gt=0.0, description="quantization: u_c = quantum * round(u_c / quantum)")
    graph: GraphSpec | None = None
    action: Literal["raise", "hang", "kill"] | None = None
    role: Literal["plant", "controller"] | None = None
    step: int | None = Field(None, ge=0, description="fault: the macro step at which the node fails")

    @model_validator(mode="before")
    @classmethod
    def _names(cls, data: Any) -> Any:
        if isinstance(data, dict):
            data = dict(data)
            if isinstance(data.get("agents"), list):
                data["agents"] = [str(a) if isinstance(a, int) and not isinstance(a, bool) else a
                                  for a in data["agents"]]
            if isinstance(data.get("edges"), list):
                data["edges"] = [[str(a) for a in e] if isinstance(e, list) else e for e in data["edges"]]
        return data



class ScenarioModel(_Strict):
    run: RunSpec
    log: LogSpec = Field(default_factory=LogSpec)
    model: ModelSpec
    law: LawSpec
    design: DesignSpec = Field(default_factory=DesignSpec)
    graph: GraphSpec
    agents: list[AgentSpec]
    network: NetworkSpec = Field(default_factory=NetworkSpec)
    manipulators: list[ManipulatorSpec] = Field(default_factory=list)  # docs/MANIPULATORS.md
    placement: PlacementSpec = Field(default_factory=PlacementSpec)  # runs on a Dask cluster (docs/DISTRIBUTED.md)


@dataclass
class Scenario:
    """A validated scenario plus where it came from (the text is stored in every log)."""

    spec: ScenarioModel
    source_text: str
    path: Path | None

    @property
    def base_dir(self) -> Path:
        return self.path.parent if self.path is not None else Path.cwd()

    @property
    def name(self) -> str:
        return self.spec.run.name

    @property
    def h_ns(self) -> int:
        return round(self.spec.run.step * NS_PER_S)

    @property
    def steps(self) -> int:
        return int(round(self.spec.run.t_end * NS_PER_S)) // self.h_ns

    @property
    def followers(self) -> list[str]:
        return [a.name for a in self.spec.agents if a.role == "follower"]

    @property
    def leaders(self) -> list[str]:
        return [a.name for a in self.spec.agents if a.role == "leader"]

    @property
    def agent_names(self) -> list[str]:
        """Followers first, then leaders (the order of L = [[L1, L2], [0, 0]])."""
        return self.followers + self.leaders

    def agent(self, name: str) -> AgentSpec:
        for a in self.spec.agents:
            if a.name == name:
                return a
        raise KeyError(f"no agent named {name!r}")

    def period_of(self, name: str) -> int:
        """Agent ``name``'s controller period in macro steps (``[[agents]] period``; cosim.multirate)."""
        return self.agent(name).period

    def phase_of(self, name: str) -> int:
        """The first macro step of agent ``name``'s controller (``[[agents]] phase``; cosim.multirate)."""
        return self.agent(name).phase

    @property
    def multirate(self) -> bool:
        """Whether some agent's controller does not act at every macro step."""
        return any(a.period != 1 for a in self.spec.agents)

    def log_every(self) -> int:
        """The recording decimation k: record steps 0, k, 2k, ... and the last step."""
        log = self.spec.log
        if log.every is not None:
            return log.every
        if log.interval is not None:
            return max(1, round(log.interval * NS_PER_S / self.h_ns))
        return max(1, -(-self.steps // log.max_records))

    def with_overrides(self, *, t_end: float | None = None, step: float | None = None) -> Scenario:
        """The same scenario with another horizon and/or macro step (CLI --t-end / --step)."""
        data = self.spec.model_dump()
        if t_end is not None:
            data["run"]["t_end"] = t_end
        if step is not None:
            data["run"]["step"] = step
        spec = ScenarioModel.model_validate(data)
        from cosim.multirate import rate_problems

        problems = _time_problems(spec.run) or rate_problems(spec)  # the horizon also fits every period
        if problems:  # --t-end / --step give the same named error as the file would
            where = str(self.path) if self.path is not None else "<scenario>"
            raise ScenarioError([f"{where}: {msg} (with the overrides --t-end/--step)" for msg in problems])
        return Scenario(spec, self.source_text, self.path)

    def model_matrices(self, agent: str | None = None) -> dict[str, np.ndarray]:
        """A, B, C, D of the scenario's ``[model]`` (C defaults to the identity: state feedback)."""
        m = self.spec.model
        A = np.asarray(m.A, dtype=float)
        B = np.asarray(m.B, dtype=float)
        C = np.eye(A.shape[0]) if m.C is None else np.asarray(m.C, dtype=float)
        D = np.zeros((C.shape[0], B.shape[1])) if m.D is None else np.asarray(m.D, dtype=float)
        return {"A": A, "B": B, "C": C, "D": D}


def _loc(loc: tuple, data: dict) -> str:
    """``agents[3].x0`` style key path; agents are named by their name where it is known."""
    parts: list[str] = []
    node: Any = data
    for item in loc:
        if isinstance(item, int):
            label = str(item)
            if isinstance(node, list) and item < len(node) and isinstance(node[item], dict) and "name" in node[item]:
                label = f"{item} (name {node[item]['name']!r})"
            parts[-1] = f"{parts[-1]}[{label}]" if parts else f"[{label}]"
            node = node[item] if isinstance(node, list) and item < len(node) else None
        else:
            parts.append(str(item))
            node = node.get(item) if isinstance(node, dict) else None
    return ".".join(parts)


def _keys_only(loc: tuple) -> tuple:
    """The key path of a pydantic error without its union branch tags (``float``, ``literal['auto']``,
    ``function-after[...]``), which name no key of the file."""
    return tuple(x for x in loc if isinstance(x, int) or not (x in _TYPE_TAGS or "[" in x))


_TYPE_TAGS = {"float", "int", "str", "bool", "list", "dict", "tuple"}


def _drop_alternatives(problems: list[str]) -> list[str]:
    """``key: Input should be 'auto'`` says nothing when the same key has a more specific problem."""
    out = list(dict.fromkeys(problems))
    specific = {p.rsplit(": ", 1)[0] for p in out if "Input should be '" not in p}
    return [p for p in out if "Input should be '" not in p or p.rsplit(": ", 1)[0] not in specific]


def _shape(x: Any) -> tuple[int, ...]:
    return np.asarray(x, dtype=float).shape


def _time_problems(run: RunSpec) -> list[str]:
    """Time is integer nanoseconds (t_k = k h_ns): h must be at least 1 ns and t_end a whole number of steps."""
    for key in ("step", "t_end"):  # int64 nanoseconds hold about 292 years
        if getattr(run, key) * NS_PER_S >= 2**63:
            return [f"run.{key}: {getattr(run, key):g} s is too long (time is int64 nanoseconds: at most "
                    f"{(2**63 - 1) / NS_PER_S:.4g} s)"]
    h_ns = round(run.step * NS_PER_S)
    if h_ns == 0:
        return [f"run.step: {run.step:g} s rounds to 0 ns (time is counted in whole nanoseconds); "
                "give a step of at least 1e-9 s"]
    t_ns = round(run.t_end * NS_PER_S)
    if t_ns % h_ns:
        k = t_ns // h_ns
        near = [f"{v * h_ns / NS_PER_S:.9g}" for v in (k, k + 1) if v > 0]
        return [f"run.t_end: {run.t_end:.9g} s is not a whole number of macro steps of {h_ns / NS_PER_S:.9g} s "
                f"({t_ns} ns / {h_ns} ns = {t_ns / h_ns:.9g}); use t_end = {' or '.join(near)}"]
    return []


def _semantic_problems(spec: ScenarioModel) -> list[str]:
    """Checks across tables: time grid, matrix shapes, roles, graph names, law requirements, Assumption 1."""
    from controllers.errors import GraphError
    from controllers.graph import ContainmentGraph

    p: list[str] = _time_problems(spec.run)
    if spec.law.leader_feedback == "estimate" and spec.law.kind not in OBSERVER_LAWS:
        p.append(f"law.leader_feedback: 'estimate' needs an observer law (law.kind = {spec.law.kind!r} is state "
                 "feedback: its leaders feed back their state x_j); remove it or use 'state'")
    A, B = spec.model.A, spec.model.B
    try:
        n = _shape(A)[0]
        if _shape(A) != (n, n):
            p.append(f"model.A: must be square, got shape {_shape(A)}")
        if len(_shape(B)) != 2 or _shape(B)[0] != n:
            p.append(f"model.B: must have {n} rows (n of A), got shape {_shape(B)}")
        m = _shape(B)[1] if len(_shape(B)) == 2 else 1
    except ValueError as exc:
        return [f"model: ragged matrix ({exc})"]
    C = spec.model.C if spec.model.C is not None else np.eye(n).tolist()
    if _shape(C)[1:] != (n,):
        p.append(f"model.C: must have {n} columns, got shape {_shape(C)}")
    q = _shape(C)[0]
    if spec.model.D is not None and _shape(spec.model.D) != (q, m):
        p.append(f"model.D: must have shape ({q}, {m}), got {_shape(spec.model.D)}")
    kind = spec.law.kind
    if kind not in OBSERVER_LAWS and not np.array_equal(np.asarray(C, dtype=float), np.eye(n)):
        p.append(f"model.C: the state-feedback law {kind!r} measures the whole state: C must be the identity"
                 " (use law.kind = 'observer' or 'observer_adaptive' for output feedback)")
    if kind in OBSERVER_LAWS and spec.model.C is None:
        p.append(f"model.C: the output-feedback law {kind!r} needs the measurement matrix C")

    names = [a.name for a in spec.agents]
    dup = sorted({x for x in names if names.count(x) > 1})
    if dup:
        p.append(f"agents: duplicate names {dup}")
    for i, a in enumerate(spec.agents):
        where = f"agents[{i} (name {a.name!r})]"
        if len(a.x0) != n:
            p.append(f"{where}.x0: must have {n} entries (n of model.A), got {len(a.x0)}")
        if a.v0 is not None and len(a.v0) != n:
            p.append(f"{where}.v0: must have {n} entries, got {len(a.v0)}")
        if a.role == "leader":
            own_motion = a.plant.type == "fmu" and a.plant.inputs == []  # an autonomous FMU: no K_j, no w_j
            if own_motion:
                pass
            elif a.K is None:
                p.append(f"{where}.K: a leader needs its feedback gain K_j (shape ({m}, {n}))")
            elif _shape(a.K) != (m, n):
                p.append(f"{where}.K: must have shape ({m}, {n}), got {_shape(a.K)}")
            if not a.input and not own_motion:
                p.append(f"{where}.input: a leader needs a bounded input signal w_j(t) (nonzero, Assumption 2)")
            for k, term in enumerate(a.input):
                if abs(term.omega) * spec.run.step > np.pi:  # w_j is sampled at the macro steps
                    p.append(f"{where}.input[{k}].omega: {term.omega:g} rad/s is above the macro step's Nyquist "
                             f"frequency pi/h = {np.pi / spec.run.step:g} rad/s: the run would sample an aliased "
                             "signal")
                if term.amplitude is None:
                    continue
                amp = np.atleast_1d(np.asarray(term.amplitude, dtype=float))
                if amp.size not in (1, m):
                    p.append(f"{where}.input[{k}].amplitude: must be a number or {m} numbers, got {amp.size}")
        else:
            if a.K is not None:
                p.append(f"{where}.K: only leaders take a gain K_j (followers use the designed K)")
            if a.input:
                p.append(f"{where}.input: only leaders take an input signal")
        nom = a.plant.nominal
        if nom is not None and (_shape(nom.A) != _shape(A) or not np.allclose(nom.A, A)
                                or _shape(nom.B) != _shape(B) or not np.allclose(nom.B, B)):
            p.append(f"{where}.plant.nominal: differs from [model]; the paper's laws are designed for identical "
                     "agents, so one design (from [model]) serves all: make [model] the nominal model")
        for key in ("A", "B", "C", "D"):
            if getattr(a.plant, key) is not None and a.plant.type != "statespace":
                p.append(f"{where}.plant.{key}: only a statespace plant takes matrices (use plant.nominal for an FMU)")
    followers = [a.name for a in spec.agents if a.role == "follower"]
    leaders = [a.name for a in spec.agents if a.role == "leader"]
    if not followers:
        p.append("agents: no follower (role defaults to 'follower')")
    if not leaders:
        p.append("agents: no leader (give some agents role = 'leader')")
    for key in ("phi", "tau", "d0"):
        val = getattr(spec.law, key)
        if isinstance(val, dict):
            extra = sorted(set(val) - set(followers))
            missing = sorted(set(followers) - set(val))
            if extra:
                p.append(f"law.{key}: {extra} are not followers")
            if missing:
                p.append(f"law.{key}: no value for followers {missing}")
    d = spec.design
    for key, shape in (("P", (n, n)), ("K", (m, n)), ("Gamma", (n, n)), ("L", (n, q))):
        val = getattr(d, key)
        if val != "auto" and _shape(val) != shape:
            p.append(f"design.{key}: must have shape {shape}, got {_shape(val)}")
    known = set(names)
    edges = spec.graph.directed_edges()
    unknown = sorted({x for e in edges for x in e if x not in known})
    if unknown:
        p.append(f"graph: edges name unknown agents {unknown} (agents are {names})")
    elif followers and leaders and not dup:
        try:
            ContainmentGraph(followers, leaders, edges)
        except GraphError as exc:
            p += [f"graph: {msg}" for msg in getattr(exc, "problems", [str(exc)])]
    if spec.manipulators and not dup:
        from cosim.manipulators import manipulator_problems

        p += manipulator_problems(spec)
    if not _time_problems(spec.run):  # the time grid is valid: the agents' periods must fit it
        from cosim.multirate import rate_problems

        p += rate_problems(spec)
    return p


MAX_NESTING = 16  # arrays and inline tables in one value (a list of matrices needs 3)


def _too_deep(text: str) -> str | None:
    """``line N: KEY: ...`` if a value nests arrays/inline tables more than MAX_NESTING deep (tomllib would
    recurse until RecursionError). Strings and comments are skipped; table headers nest at most 2."""
    depth, key, quote = 0, "", ""
    for n, line in enumerate(text.splitlines(), 1):
        if depth == 0 and "=" in line:
            key = line.split("=", 1)[0].strip()
        escaped = False
        for ch in line:
            if quote:  # in a string: only its closing quote matters (a basic string escapes with a backslash)
                quote = "" if ch == quote and not escaped else quote
                escaped = quote == '"' and ch == "\\" and not escaped
            elif ch in "\"'":
                quote = ch
            elif ch == "#":
                break
            elif ch in "[{":
                depth += 1
                if depth > MAX_NESTING:
                    return f"line {n}: {key or 'value'}: arrays nested more than {MAX_NESTING} deep"
            elif ch in "]}":
                depth = max(0, depth - 1)
        quote = ""  # basic and literal strings end on their line (multi-line strings hold no brackets here)
    return None


def parse_scenario(text: str, path: Path | None = None) -> Scenario:
    """Validate scenario ``text``; raise ``ScenarioError`` listing every problem as ``file: key: reason``."""
    where = str(path) if path is not None else "<scenario>"
    deep = _too_deep(text)
    if deep:
        raise ScenarioError([f"{where}: {deep}"])
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError([f"{where}: not valid TOML: {exc}"]) from None
    try:
        spec = ScenarioModel.model_validate(data)
    except ValidationError as exc:
        problems = []
        for err in exc.errors():
            msg = err["msg"]
            if err["type"] == "extra_forbidden":
                msg = "unknown key (misspelled?)"
            elif err["type"] == "missing":
                msg = "required key is missing"
            problems.append(f"{where}: {_loc(_keys_only(err['loc']), data)}: {msg}")
        raise ScenarioError(_drop_alternatives(problems)) from None
    problems = [f"{where}: {msg}" for msg in _semantic_problems(spec)]
    if problems:
        raise ScenarioError(problems)
    scenario = Scenario(spec, text, path)
    plant_problems = _plant_problems(scenario)
    if plant_problems:
        raise ScenarioError([f"{where}: {msg}" for msg in plant_problems])
    return scenario


def _plant_problems(scenario: Scenario) -> list[str]:
    """FMU plants are checked against their model descriptions (names, causality, types) on load."""
    from cosim.plants.factory import check_plant_spec

    out: list[str] = []
    model = scenario.model_matrices()
    for i, a in enumerate(scenario.spec.agents):
        for msg in check_plant_spec(a.name, a.plant, model, np.asarray(a.x0, dtype=float), scenario.base_dir,
                                    leader=a.role == "leader"):
            out.append(f"agents[{i} (name {a.name!r})].plant: {msg}")
    return out


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file (see ``parse_scenario``)."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ScenarioError([f"{path}: cannot read the scenario file: {exc.strerror}"]) from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw.count(b"\n", 0, exc.start) + 1
        raise ScenarioError([f"{path}: line {line}: not UTF-8 text (byte {raw[exc.start]:#04x} at offset "
                             f"{exc.start}); TOML files are UTF-8"]) from None
    return parse_scenario(text, path)
