"""The building blocks every table of a scenario shares: the strict model base, the graph table, and the error a
malformed scenario raises. A module of its own so that the scenario (:mod:`cosim.scenario`) and the tables it
is made of (:mod:`cosim.manipulators.spec`, :mod:`cosim.plants.spec`) import it, not each other."""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationInfo, field_validator

from cosim.errors import CosimError
from cosim.plants.spec import reject_booleans

__all__ = ["GraphSpec", "ScenarioError", "StrictModel"]


class ScenarioError(CosimError, ValueError):
    """A scenario is malformed; ``problems`` lists every ``<file>: <key>: <reason>``."""

    def __init__(self, problems: list[str]) -> None:
        self.problems = problems
        super().__init__("invalid scenario:\n  " + "\n  ".join(problems))


class StrictModel(BaseModel):
    """A scenario table: unknown keys, NaN, infinities and booleans-for-numbers are refused."""

    # NaN and infinities are refused wherever a number is read (x0, gains, kappa, c1, c2, matrices)
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    @field_validator("*", mode="before")
    @classmethod
    def _no_booleans(cls, v: Any, info: ValidationInfo) -> Any:
        """``true`` is not the number 1 (pydantic would take it as one)."""
        return reject_booleans(v, cls.model_fields[str(info.field_name)].annotation)


class GraphSpec(StrictModel):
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
