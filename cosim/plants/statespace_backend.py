"""The ``statespace`` backend (the default): a :class:`cosim.plants.statespace.StateSpacePlant` with the table's
A, B, C, D where given, else ``[model]``'s; pure Python and numpy, so nothing to isolate and no native code."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

import numpy as np

from cosim.plants.backend import CheckContext
from cosim.plants.base import Plant, PlantError
from cosim.plants.model import Model, effective_model
from cosim.plants.spec import StateSpacePlantSpec
from cosim.plants.statespace import StateSpacePlant, zoh_discretize

__all__ = ["StateSpaceBackend"]


class StateSpaceBackend:
    """x' = A x + B u, y = C x + D u, stepped exactly under zero-order hold."""

    name = "statespace"
    spec_class = StateSpacePlantSpec
    runs_native_code = False
    isolatable = False

    def check(self, spec: StateSpacePlantSpec, ctx: CheckContext) -> list[str]:
        """The simulated matrices' shapes, against each other, ``x0`` and the law's u and y sizes."""
        try:
            m = effective_model(spec, ctx.model)
        except (ValueError, TypeError) as e:
            return [f"matrices: {e}"]
        probs: list[str] = []
        A, B, C, D = m["A"], m["B"], m["C"], m["D"]
        n = A.shape[0]
        if A.shape != (n, n):
            probs.append(f"A: must be square, got {A.shape}")
        if B.shape[0] != n:
            probs.append(f"B: must have {n} rows, got {B.shape}")
        if C.shape[1] != n:
            probs.append(f"C: must have {n} columns, got {C.shape}")
        if D.shape != (C.shape[0], B.shape[1]):
            probs.append(f"D: must have shape {(C.shape[0], B.shape[1])}, got {D.shape}")
        if ctx.x0.size != n:
            probs.append(f"x0 has {ctx.x0.size} entries, the plant has {n} states")
        if B.shape[1] != ctx.p or C.shape[0] != ctx.q:
            probs.append(f"the plant's (p, q) = {(B.shape[1], C.shape[0])} do not match the law's "
                         f"u and y sizes {(ctx.p, ctx.q)}")
        return probs

    def make(self, agent: str, spec: StateSpacePlantSpec, model: Model, x0: np.ndarray, base_dir: Path, *,
             work_dir: Path | None = None, leader: bool = False,
             zoh: Mapping[int, np.ndarray] | None = None) -> Plant:
        m = effective_model(spec, model)
        n = m["A"].shape[0]
        if x0.size != n:
            raise PlantError(f"agent {agent!r}: x0 has {x0.size} entries, the plant has {n} states")
        return StateSpacePlant(agent, m["A"], m["B"], m["C"], m["D"], x0, zoh=zoh)

    def describe(self, spec: StateSpacePlantSpec, matrices: Mapping[str, np.ndarray]) -> dict[str, Any]:
        """The matrices the node simulates (a leader measuring its state has C = I, D = 0 there)."""
        return {k: np.asarray(matrices[k], dtype=float).tolist() for k in ("A", "B", "C", "D")}

    def step_map(self, spec: StateSpacePlantSpec, model: Model, h: float) -> np.ndarray | None:
        """``[Phi, Gamma]`` of the macro step ``h`` (``x_{k+1} = Phi x_k + Gamma u_k``)."""
        m = effective_model(spec, model)
        return np.hstack(zoh_discretize(m["A"], m["B"], h))

    def load_warnings(self, agent: str, spec: StateSpacePlantSpec, base_dir: Path) -> list[str]:
        return []

    def project_fmu(self, spec: StateSpacePlantSpec, model: Model) -> tuple[int, int, int, Literal[2, 3]] | None:
        return None
