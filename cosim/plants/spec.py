"""The ``[agents.plant]`` table of a scenario: which backend simulates an agent, and how its variables map.

``PlantSpec`` is a discriminated union on ``type``: one spec class per backend, each with only its own keys
(``statespace``, the default when ``type`` is omitted: :class:`StateSpacePlantSpec`; ``fmu``:
:class:`FMUPlantSpec`). What a backend does with its spec (check it, build the plant, describe it to a node)
is :mod:`cosim.plants.backend`; the registry of backends by name is :mod:`cosim.plants.registry`. A key of
another backend is a named error (:func:`plant_problem`), not "unknown key".
"""

from __future__ import annotations

import typing
from typing import Annotated, Any, ClassVar, Literal, TypeAlias

from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Discriminator,
    Field,
    Tag,
    TypeAdapter,
    ValidationInfo,
    field_validator,
)

MAX_ENTRY = 1e150  # largest |entry| of a matrix: its square still fits a float64


def _rectangular(rows: list[list[float]]) -> list[list[float]]:
    """A matrix is a list of rows of one length (a ragged one is a named error, not numpy's)."""
    lengths = sorted({len(r) for r in rows})
    if len(lengths) > 1:
        raise ValueError(f"ragged matrix: rows of different lengths {lengths}")
    if any(abs(x) > MAX_ENTRY for r in rows for x in r):  # products of such entries overflow float64
        raise ValueError(f"entries must be below {MAX_ENTRY:g} in magnitude")
    return rows


Matrix = Annotated[list[list[float]], AfterValidator(_rectangular)]


def _admits_bool(annotation: Any) -> bool:
    """True if a boolean may appear in a value of ``annotation`` (or a sub-model checks it itself)."""
    if annotation is bool or (isinstance(annotation, type) and issubclass(annotation, BaseModel)):
        return True
    return any(_admits_bool(a) for a in typing.get_args(annotation))


def reject_booleans(value: Any, annotation: Any) -> Any:
    """``value`` unchanged, unless it holds a boolean where ``annotation`` admits none (pydantic
    would read ``true`` as the number 1)."""
    if _admits_bool(annotation):
        return value
    stack = [value]
    while stack:
        v = stack.pop()
        if isinstance(v, bool):
            raise ValueError(f"{str(v).lower()} is a boolean, not a number")
        if isinstance(v, list):
            stack.extend(v)
        elif isinstance(v, dict):
            stack.extend(v.values())
    return value


# a start/parameter value: scalar, or an FMI 3 array (flat or nested list)
Value = bool | int | float | str | list[float] | list[list[float]]


class NominalModel(BaseModel):
    """The (A, B, C) used for control design when the simulated plant is something else (an FMU)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
    A: Matrix
    B: Matrix
    C: Matrix | None = None

    @field_validator("*", mode="before")
    @classmethod
    def _no_booleans(cls, v: Any, info: ValidationInfo) -> Any:
        return reject_booleans(v, cls.model_fields[str(info.field_name)].annotation)


class PlantSpecBase(BaseModel):
    """What every backend's spec has: its ``type`` and ``nominal`` (the (A, B, C) the design uses when the
    simulated plant is something else); the properties the runners ask of any plant spec."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
    type: str
    nominal: NominalModel | None = None
    #: what to say when this backend's table holds a key of another backend (key -> hint)
    foreign_key_hints: ClassVar[dict[str, str]] = {}

    @field_validator("*", mode="before")
    @classmethod
    def _no_booleans(cls, v: Any, info: ValidationInfo) -> Any:
        return reject_booleans(v, cls.model_fields[str(info.field_name)].annotation)

    def matrix_overrides(self) -> dict[str, list[list[float]]]:
        """The simulated plant's matrices given in this table (the rest come from ``[model]``)."""
        return {}

    @property
    def own_motion(self) -> bool:
        """The table declares a plant with no input (a leader FMU with ``inputs = []``: no K_j, no w_j)."""
        return False

    @property
    def isolated(self) -> bool:
        """In process, the plant runs in a child process of its own (``isolate = true``)."""
        return False

    @property
    def checks_nominal(self) -> bool:
        """Before a run, the plant is linearised and compared with the design's nominal model."""
        return False


class StateSpacePlantSpec(PlantSpecBase):
    """``type = "statespace"`` (the default): x' = A x + B u, y = C x + D u; matrices not given here come from
    ``[model]``."""

    type: Literal["statespace"] = "statespace"
    A: Matrix | None = None
    B: Matrix | None = None
    C: Matrix | None = None
    D: Matrix | None = None

    def matrix_overrides(self) -> dict[str, list[list[float]]]:
        return {k: v for k, v in (("A", self.A), ("B", self.B), ("C", self.C), ("D", self.D)) if v is not None}


class FMUPlantSpec(PlantSpecBase):
    """``type = "fmu"``: a Co-Simulation or Model-Exchange FMU (FMI 2.0/3.0) stepped by FMPy.

    ``path`` is relative to the scenario file; ``builtin = "linear_ss"`` builds (cached) the project's own
    linear FMU for the agent's model instead (FMI version ``fmi``); ``source`` names a pythonfmu model script
    (relative to the scenario) that is built on demand into a cached FMU (third-party exporter, see
    ``fmus/vendor/``). ``builtin = "linear_ss_arrays"`` builds (cached) the project's FMI 3
    structural-parameter FMU (``cosim fmu build --fmi 3 --arrays``) and uses it like any vendor FMU: the
    scenario gives its ``structural``, ``parameters`` and mapping.
    ``inputs``/``outputs``/``states`` map FMU variable names to u, y and the true-state channel, in order
    (an FMI 3 array variable contributes all its elements). ``parameters`` and ``start`` are set by name
    before initialisation (FMI 3 arrays as lists). ``apply_x0``: set the agent's ``x0`` as the start values
    of the ``states`` variables (they must be settable). ``nominal``: the (A, B, C) for control design when
    the FMU is the "true" plant. Model Exchange: ``solver`` (FMPy's ``cvode`` or ``euler``),
    ``tolerance`` (relative, CVode), ``me_step`` (Euler step; must divide the macro step).
    FMI 3: ``structural`` sets structural parameters in Configuration Mode (arrays are sized by them);
    ``inputs``/``outputs``/``states`` may name whole arrays (``"u"``) or elements (``"u[1]"``, 1-based);
    ``x0_at = "event"`` sets x0 in Event Mode after initialisation instead of as start values. After
    initialisation the state read from ``states`` must equal x0, in every ``apply_x0`` mode (without
    ``states``: the output must be C x0), else a named error. ``nominal_check``: the FMU's linearisation at
    its initial point against the design's nominal model, compared basis-free (``nominal_tolerance``).
    ``event_iteration_limit`` / ``on_event_iteration_limit``: the bound of every event iteration and what
    happens after it. ``gamma_window``: the window of an autonomous leader FMU's gamma estimate.
    ``internal_step`` overrides a false ``fixedInternalStepSize``. ``isolate``: in process, the FMU runs in
    a child process. A leader's plant may be an FMU with no inputs (``inputs = []``): its own motion.
    """

    type: Literal["fmu"] = "fmu"
    foreign_key_hints: ClassVar[dict[str, str]] = {k: "the design's model of an FMU is plant.nominal" for k in "ABCD"}
    path: str | None = None
    builtin: Literal["linear_ss", "linear_ss_arrays"] | None = None
    source: str | None = None
    fmi: Literal[2, 3] = 2
    interface: Literal["auto", "cs", "me"] = "auto"
    inputs: list[str] | None = None
    outputs: list[str] | None = None
    states: list[str] | None = None
    parameters: dict[str, Value] = Field(default_factory=dict)
    start: dict[str, Value] = Field(default_factory=dict)
    apply_x0: bool = True
    solver: Literal["cvode", "euler"] = "cvode"
    tolerance: float | None = Field(default=None, gt=0)
    me_step: float | None = Field(default=None, gt=0)
    # FMI 3 structural parameters (set in Configuration Mode before anything else; array shapes follow)
    structural: dict[str, int] = Field(default_factory=dict)
    # where x0 goes: "start" (start values before initialisation) or "event" (set in Event Mode right
    # after initialisation, for FMI 3 FMUs that take their state only there)
    x0_at: Literal["start", "event"] = "start"
    # the FMU linearised at its initial point vs the nominal model the design uses (before the run)
    nominal_check: Literal["refuse", "warn", "off"] = "refuse"
    # the largest relative difference of the basis-free criteria (cosim.plants.nominal): catches a wrong
    # model (a 1e4 N/m spring declared as 1, a wrong pole, an input bias) and lets a mildly nonlinear plant
    # through (vendor_swap: 8.8 % in the Markov parameters at its initial point)
    nominal_tolerance: float = Field(default=0.1, gt=0)
    # overrides a false fixedInternalStepSize of a Co-Simulation FMU (seconds)
    internal_step: float | None = Field(default=None, gt=0)
    # in process: run this FMU plant in a child process (a native crash then cannot take the run down)
    isolate: bool = False
    # every FMI event iteration is bounded: after this many calls with newDiscreteStatesNeeded still set,
    # a named error -- or "proceed" (FMUs known to misreport it) with a warning
    event_iteration_limit: int = Field(default=100, ge=1)
    on_event_iteration_limit: Literal["error", "proceed"] = "error"
    # autonomous leader FMU: gamma_j is estimated over [0, gamma_window] s, whatever the run's t_end
    gamma_window: float = Field(default=50.0, gt=0)

    @property
    def own_motion(self) -> bool:
        return self.inputs == []

    @property
    def isolated(self) -> bool:
        return self.isolate

    @property
    def checks_nominal(self) -> bool:
        # the project's linear FMU is the model itself: nothing to compare
        return self.builtin != "linear_ss" and self.nominal_check != "off"


#: the spec class of every backend, by its ``type`` (the order of the union and of its error message)
PLANT_SPECS: dict[str, type[PlantSpecBase]] = {"statespace": StateSpacePlantSpec, "fmu": FMUPlantSpec}
_TYPE_KEY_ERROR = "plant_type"


def _backend_tag(value: Any) -> str | None:
    """The union's discriminator: ``type``, ``"statespace"`` when the table omits it."""
    if isinstance(value, dict):
        tag = value.get("type", "statespace")
        return tag if isinstance(tag, str) and tag in PLANT_SPECS else None
    return getattr(value, "type", None) if isinstance(value, PlantSpecBase) else None


PlantSpec: TypeAlias = Annotated[
    Annotated[StateSpacePlantSpec, Tag("statespace")] | Annotated[FMUPlantSpec, Tag("fmu")],
    Discriminator(_backend_tag, custom_error_type=_TYPE_KEY_ERROR,
                  custom_error_message="Input should be " + " or ".join(f"'{t}'" for t in PLANT_SPECS))]
_ADAPTER: TypeAdapter[PlantSpec] = TypeAdapter(PlantSpec)


def parse_plant_spec(data: Any) -> PlantSpec:
    """A plant table (a dict, as in the scenario) validated into its backend's spec."""
    return _ADAPTER.validate_python(data)


def parse_plant_spec_json(text: str) -> PlantSpec:
    """:func:`parse_plant_spec` of a JSON text (``spec.model_dump_json()``)."""
    return _ADAPTER.validate_json(text)


def plant_problem(loc: tuple, kind: str, value: Any, msg: str) -> tuple[tuple, str]:
    """A pydantic error of a scenario as the scenario reports it: the union's backend tag dropped from the key
    path (``agents.0.plant.fmu.path`` is ``agents.0.plant.path``), a key of another backend named as such, and
    an unknown ``type`` reported on ``type``. Errors outside a plant table come back unchanged."""
    at = next((i for i, x in enumerate(loc) if x == "plant"), None)
    if at is None:
        return loc, msg
    if kind == _TYPE_KEY_ERROR:
        return (loc + ("type",), msg) if isinstance(value, dict) else (loc, "a plant is a table of keys")
    if at + 1 >= len(loc) or loc[at + 1] not in PLANT_SPECS:
        return loc, msg
    tag, rest = loc[at + 1], loc[at + 2:]
    loc = loc[:at + 1] + rest
    if kind == "extra_forbidden" and len(rest) == 1:
        owners = [t for t, cls in PLANT_SPECS.items() if t != tag and rest[0] in cls.model_fields]
        if owners:
            hint = PLANT_SPECS[tag].foreign_key_hints.get(rest[0])
            return loc, (f"only a plant with type = {' or '.join(repr(t) for t in owners)} takes {rest[0]}; this "
                         f"plant has type = {tag!r}" + (f" ({hint})" if hint else ""))
    return loc, msg
