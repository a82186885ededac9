"""One ``[[manipulators]]`` table of a scenario (docs/MANIPULATORS.md): its kind, its target, its window and the
parameters of its kind (which parameters each kind needs is the kind's, :mod:`cosim.manipulators.base`)."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import Field, model_validator

from cosim.specbase import GraphSpec, StrictModel

__all__ = ["ManipulatorSpec"]


class ManipulatorSpec(StrictModel):
    """One ``[[manipulators]]`` table (docs/MANIPULATORS.md)."""

    kind: Literal["delay", "loss", "dropout", "switching", "saturation", "quantization", "noise", "fault", "rate"]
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
    period: int | None = Field(None, ge=1, description="rate: the controller period over the window [macro steps]")
    phase: int | None = Field(None, ge=0, description="rate: the first step of that period [macro steps]")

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
