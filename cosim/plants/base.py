"""The one Plant interface that every backend (state-space, FMU) implements.

Lifecycle, enforced by the runners:
  1. construct (resolves names, instantiates once), 2. ``reset()`` to the initial state at t = 0,
  3. per macro step k: ``get_outputs()`` -> y(t_k); ``set_inputs(u_k)``; ``step(t_k, h)``,
  4. ``close()``. A plant that raised is broken: only ``close()`` may follow.
Time is integer nanoseconds; the step holds the inputs constant over [t, t + h] (zero-order hold).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from cosim.errors import PlantError, PlantTerminated  # defined with the root exception (no plants <-> fmu cycle)

__all__ = ["Plant", "PlantError", "PlantTerminated"]


@runtime_checkable
class Plant(Protocol):
    name: str
    n_inputs: int
    n_outputs: int
    n_states: int  # 0 when the true state is not observable (an opaque FMU)

    def reset(self) -> None: ...

    def set_inputs(self, u: np.ndarray) -> None: ...

    def get_outputs(self) -> np.ndarray: ...

    def get_state(self) -> np.ndarray | None: ...

    def step(self, t_ns: int, h_ns: int) -> None: ...

    def close(self) -> None: ...
