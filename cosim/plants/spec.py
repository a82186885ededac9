"""The ``[agents.plant]`` table of a scenario: which backend simulates an agent, and how its variables map."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

Matrix = list[list[float]]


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
    agent's model instead. ``inputs``/``outputs``/``states`` map FMU variable names to u, y and the
    true-state channel, in order.
    """

    model_config = ConfigDict(extra="forbid")
    type: Literal["statespace", "fmu"] = "statespace"
    A: Matrix | None = None
    B: Matrix | None = None
    C: Matrix | None = None
    D: Matrix | None = None
    path: str | None = None
    builtin: Literal["linear_ss"] | None = None
    fmi: Literal[2, 3] = 2
    interface: Literal["auto", "cs", "me"] = "auto"
    inputs: list[str] | None = None
    outputs: list[str] | None = None
    states: list[str] | None = None
    parameters: dict[str, float | int | bool | str] = Field(default_factory=dict)
    start: dict[str, float | int | bool | str] = Field(default_factory=dict)
    nominal: NominalModel | None = None
