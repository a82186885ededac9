"""What a plant backend provides: the ``Backend`` protocol, one implementation per ``[agents.plant].type``.

A backend owns one spec class (:data:`cosim.plants.spec.PLANT_SPECS`) and answers everything the runners
ask about a plant of its kind, so that no runner tests the ``type`` string:

* ``check(spec, ctx)``: every problem of the table at load time (reading model descriptions only);
* ``make(...)``: the :class:`cosim.plants.base.Plant`;
* ``describe(spec, matrices)``: the plant as the scheduler's CONFIG tells it to a plant node;
* ``step_map(spec, model, h)``: the zero-order-hold ``[Phi, Gamma]`` the runners share (None: the plant
  steps its own model);
* ``load_warnings(agent, spec, base_dir)``: warnings known before the run (the log carries them);
* ``project_fmu(spec, model)``: the project's FMU this plant builds (built once before nodes start), if any;
* ``runs_native_code``: it loads native code into the process that steps it (the in-process runner then
  flushes the log at every recorded step and arms ``faulthandler``);
* ``isolatable``: it can run in a child process of its own (``plant.isolate``,
  :class:`cosim.plants.isolated.IsolatedPlant`).

The implementations are :mod:`cosim.plants.statespace_backend` and :mod:`cosim.plants.fmu_backend`; the
registry by name is :mod:`cosim.plants.registry`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, Protocol

import numpy as np

from cosim.plants.base import Plant
from cosim.plants.model import Model
from cosim.plants.spec import PlantSpecBase

__all__ = ["Backend", "CheckContext"]


@dataclass(frozen=True)
class CheckContext:
    """What a backend's load-time check knows besides the spec: the agent, the scenario's ``[model]``, the
    agent's ``x0``, the scenario's folder, the law's u and y sizes ``p``, ``q``, and optionally the macro
    step ``h`` [s]; ``leader``: a leader may have a plant with no inputs."""

    agent: str
    model: Model
    x0: np.ndarray
    base_dir: Path
    p: int
    q: int
    h: float | None = None
    leader: bool = False


class Backend(Protocol):
    """One kind of plant (see the module docstring)."""

    @property
    def name(self) -> str: ...  # the scenario's plant.type

    @property
    def spec_class(self) -> type[PlantSpecBase]: ...

    @property
    def runs_native_code(self) -> bool: ...

    @property
    def isolatable(self) -> bool: ...

    def check(self, spec: Any, ctx: CheckContext) -> list[str]: ...

    def make(self, agent: str, spec: Any, model: Model, x0: np.ndarray, base_dir: Path, *,
             work_dir: Path | None, leader: bool, zoh: Mapping[int, np.ndarray] | None) -> Plant: ...

    def describe(self, spec: Any, matrices: Mapping[str, np.ndarray]) -> dict[str, Any]: ...

    def step_map(self, spec: Any, model: Model, h: float) -> np.ndarray | None: ...

    def load_warnings(self, agent: str, spec: Any, base_dir: Path) -> list[str]: ...

    def project_fmu(self, spec: Any, model: Model) -> tuple[int, int, int, Literal[2, 3]] | None: ...
