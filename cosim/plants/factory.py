"""Scenario ``[agents.plant]`` table -> a ``Plant``, and the load-time checks of that table.

``make_plant(agent, spec, model, x0, base_dir)``: the plant of the spec's backend (:mod:`cosim.plants.registry`:
``statespace`` -> :mod:`cosim.plants.statespace_backend`, ``fmu`` -> :mod:`cosim.plants.fmu_backend`), in a
child process of its own when the spec says ``isolate`` (:class:`cosim.plants.isolated.IsolatedPlant`).

``check_plant_spec`` returns every problem at once: the checks every backend shares (a usable ``[model]``, a
consistent ``nominal``), then the backend's own (for an FMU: broken path, unreadable FMU, unsupported
interface, missing names with the close names, wrong causality/type/variability, sizes that do not match the
law's u and y, a missing mapping), without loading any binary.

``nominal_model(spec, model)``: the (A, B, C) for control design (:mod:`cosim.plants.model`).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np

from cosim.plants.backend import CheckContext
from cosim.plants.base import Plant
from cosim.plants.fmu_backend import x0_start_values as _x0_start
from cosim.plants.fmu_files import autonomous, fmu_file, resolve_fmu_path
from cosim.plants.fmu_files import vendor_fmu as _vendor_fmu
from cosim.plants.isolated import IsolatedPlant
from cosim.plants.model import Model, as_matrix, effective_model, nominal_model
from cosim.plants.registry import backend_of
from cosim.plants.spec import PlantSpecBase

# the names the runners import from here (the helpers live with their backend)
__all__ = ["Model", "_vendor_fmu", "_x0_start", "autonomous", "check_plant_spec", "effective_model", "fmu_file",
           "make_plant", "nominal_model", "resolve_fmu_path"]


def make_plant(agent: str, spec: PlantSpecBase, model: Model, x0: np.ndarray, base_dir: Path,
               *, work_dir: Path | None = None, leader: bool = False,
               zoh: Mapping[int, np.ndarray] | None = None) -> Plant:
    """The plant of ``agent`` (see the module docstring). Raises ``PlantError`` naming the agent.
    ``leader``: a leader may have an autonomous FMU (no inputs). ``zoh``: a state-space plant's step maps
    ``{h_ns: [Phi, Gamma]}`` (:meth:`StateSpacePlant.step_map`; an FMU steps its own model)."""
    x0 = np.asarray(x0, dtype=float).ravel()
    backend = backend_of(spec)
    if backend.isolatable and spec.isolated:
        return IsolatedPlant(agent, spec, model, x0, base_dir, leader=leader)
    return backend.make(agent, spec, model, x0, base_dir, work_dir=work_dir, leader=leader, zoh=zoh)


# ---------------------------------------------------------------------------------------------------------
# load-time validation


def check_plant_spec(agent: str, spec: PlantSpecBase, model: Model, x0: np.ndarray, base_dir: Path,
                     *, h: float | None = None, leader: bool = False) -> list[str]:
    """Every problem with an agent's plant table (empty: fine). Reads FMU model descriptions only.

    ``h`` (optional, seconds): also check that an FMU can take this macro step.
    """
    x0 = np.asarray(x0, dtype=float).ravel()
    try:
        mA, mB = as_matrix(model["A"]), as_matrix(model["B"])
        mC = as_matrix(model["C"]) if model.get("C") is not None else None
    except (KeyError, ValueError, TypeError) as e:
        return [f"the scenario's [model] is not usable: {e}"]
    p_law = mB.shape[1]
    q_law = mC.shape[0] if mC is not None else mA.shape[0]
    ctx = CheckContext(agent, model, x0, Path(base_dir), p_law, q_law, h=h, leader=leader)
    return _nominal_problems(spec, model, mB.shape[0], p_law, q_law) + backend_of(spec).check(spec, ctx)


def _nominal_problems(spec: PlantSpecBase, model: Model, n_law: int, p_law: int, q_law: int) -> list[str]:
    """``nominal``: consistent shapes, and the law's (n, p, q)."""
    if spec.nominal is None:
        return []
    try:
        A, B, C = nominal_model(spec, model)
        if A.shape != (A.shape[0], A.shape[0]) or B.shape[0] != A.shape[0] or C.shape[1] != A.shape[0]:
            return [f"nominal: inconsistent shapes A {A.shape}, B {B.shape}, C {C.shape}"]
        if (A.shape[0], B.shape[1], C.shape[0]) != (n_law, p_law, q_law):
            return [f"nominal: (n, p, q) = {(A.shape[0], B.shape[1], C.shape[0])} differs from the "
                    f"law's {(n_law, p_law, q_law)} (the scenario's [model])"]
    except (ValueError, TypeError) as e:
        return [f"nominal: not a matrix: {e}"]
    return []
