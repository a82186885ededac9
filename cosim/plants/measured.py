"""A leader that measures its own state: the plant's output is its state ``x_j`` (``y_j = x_j``).

Under the observer laws a leader feeds back its state when the scenario says ``law.leader_feedback =
"state"`` (``u_j = K_j x_j + w_j``, the paper's Section 6 example): it is not part of the containment
protocol and knows its state. The wrapped plant hands that state to the leader's controller as its
measurement, through the ordinary output path, so every runner (in process, the distributed plant
node's ``y`` message, replay, ``cosim protocol check``) carries it without a special case; the log's
``/agent/<leader>/y`` is then the state. The controller's observer uses ``C x_j``
(:class:`controllers.laws.StateObserverLeaderLaw`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from cosim.errors import PlantError

__all__ = ["StateOutputPlant"]


class StateOutputPlant:
    """The Plant API around ``plant`` with ``get_outputs() = plant.get_state()`` (n outputs)."""

    def __init__(self, plant: Any) -> None:
        if not plant.n_states:
            raise PlantError(f"agent {plant.name!r}: law.leader_feedback = 'state' needs the leader's state, and its "
                             "plant exposes none (an FMU: map its states with plant.states = [...]); or set "
                             "law.leader_feedback = 'estimate'", agent=plant.name)
        self.plant = plant
        self.name = plant.name
        self.n_inputs, self.n_states = plant.n_inputs, plant.n_states
        self.n_outputs = plant.n_states
        # bound methods of the wrapped plant: no extra call per step on the in-process fast path
        self.reset, self.set_inputs, self.step, self.close = plant.reset, plant.set_inputs, plant.step, plant.close
        self.get_state = plant.get_state
        fast = getattr(plant, "state_values", None)
        if fast is not None:
            self.state_values = self.output_values = fast

    def get_outputs(self) -> np.ndarray:
        return np.array(self.plant.get_state(), dtype=float)

    def __getattr__(self, name: str) -> Any:  # anything else a backend offers (warnings, ...)
        return getattr(self.__dict__["plant"], name)

    def __repr__(self) -> str:
        return f"StateOutputPlant({self.plant!r})"
