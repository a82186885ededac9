"""The matrices of an agent's plant: the simulated linear plant and the nominal model its control is designed for.

``effective_model(spec, model)``: the A, B, C, D of the simulated linear plant, the spec's matrices where given
(a state-space plant's overrides), else ``[model]``'s. ``nominal_model(spec, model)``: the (A, B, C) for
control design -- ``spec.nominal`` when given (the simulated plant is then the "true" plant), else the
state-space overrides, else ``[model]``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from cosim.plants.spec import PlantSpecBase

Model = Mapping[str, Any]

__all__ = ["Model", "as_matrix", "effective_model", "nominal_model"]


def as_matrix(x: Any) -> np.ndarray:
    """``x`` as a 2-D float array (a scalar or a vector is one row)."""
    return np.atleast_2d(np.asarray(x, dtype=float))


def effective_model(spec: PlantSpecBase, model: Model) -> dict[str, np.ndarray]:
    """A, B, C, D of the simulated linear plant: the spec's matrices where given, else ``[model]``'s."""
    given = spec.matrix_overrides()
    A = as_matrix(given["A"] if "A" in given else model["A"])
    B = as_matrix(given["B"] if "B" in given else model["B"])
    if "C" in given:
        C = as_matrix(given["C"])
    elif model.get("C") is not None:
        C = as_matrix(model["C"])
    else:
        C = np.eye(A.shape[0])
    if "D" in given:
        D = as_matrix(given["D"])
    elif model.get("D") is not None:
        D = as_matrix(model["D"])
    else:
        D = np.zeros((C.shape[0], B.shape[1]))
    return {"A": A, "B": B, "C": C, "D": D}


def nominal_model(spec: PlantSpecBase, model: Model) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A, B, C) used to design this agent's control."""
    if spec.nominal is not None:
        A = as_matrix(spec.nominal.A)
        B = as_matrix(spec.nominal.B)
        C = as_matrix(spec.nominal.C) if spec.nominal.C is not None else effective_model(spec, model)["C"]
        return A, B, C
    m = effective_model(spec, model)
    return m["A"], m["B"], m["C"]
