"""The ``[agents.plant]`` table of a scenario: which backend simulates an agent, and how its variables map."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

Matrix = list[list[float]]
# a start/parameter value: scalar, or an FMI 3 array (flat or nested list)
Value = bool | int | float | str | list[float] | list[list[float]]


class NominalModel(BaseModel):
    """The (A, B, C) used for control design when the simulated plant is something else (an FMU)."""

    model_config = ConfigDict(extra="forbid")
    A: Matrix
    B: Matrix
    C: Matrix | None = None


class PlantSpec(BaseModel):
    """One agent's plant.

    ``statespace`` (default): x' = A x + B u, y = C x + D u; matrices not given here come from ``[model]``.
    ``fmu``: a Co-Simulation or Model-Exchange FMU (FMI 2.0/3.0) stepped by FMPy. ``path`` is relative to
    the scenario file; ``builtin = "linear_ss"`` builds (cached) the project's own linear FMU for the
    agent's model instead (FMI version ``fmi``); ``source`` names a pythonfmu model script (relative to the
    scenario) that is built on demand into a cached FMU (third-party exporter, see ``fmus/vendor/``).
    ``inputs``/``outputs``/``states`` map FMU variable names to u, y and the true-state channel, in order
    (an FMI 3 array variable contributes all its elements). ``parameters`` and ``start`` are set by name
    before initialisation (FMI 3 arrays as lists). ``apply_x0``: set the agent's ``x0`` as the start values
    of the ``states`` variables (they must be settable). ``nominal``: the (A, B, C) for control design when
    the FMU is the "true" plant. Model Exchange: ``solver`` (FMPy's ``cvode`` or ``euler``),
    ``tolerance`` (relative, CVode), ``me_step`` (Euler step; must divide the macro step).
    """

    model_config = ConfigDict(extra="forbid")
    type: Literal["statespace", "fmu"] = "statespace"
    A: Matrix | None = None
    B: Matrix | None = None
    C: Matrix | None = None
    D: Matrix | None = None
    path: str | None = None
    builtin: Literal["linear_ss"] | None = None
    source: str | None = None
    fmi: Literal[2, 3] = 2
    interface: Literal["auto", "cs", "me"] = "auto"
    inputs: list[str] | None = None
    outputs: list[str] | None = None
    states: list[str] | None = None
    parameters: dict[str, Value] = Field(default_factory=dict)
    start: dict[str, Value] = Field(default_factory=dict)
    apply_x0: bool = True
    nominal: NominalModel | None = None
    solver: Literal["cvode", "euler"] = "cvode"
    tolerance: float | None = Field(default=None, gt=0)
    me_step: float | None = Field(default=None, gt=0)
