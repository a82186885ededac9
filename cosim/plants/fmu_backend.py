"""The ``fmu`` backend: a Co-Simulation or Model-Exchange FMU (FMI 2.0/3.0) stepped by FMPy
(:class:`cosim.plants.fmu.FMUPlant`, imported when a plant is made: it loads FMPy).

* ``builtin = "linear_ss"``: the project's linear FMU (``cosim.fmu.build``, cached) for the model's dimensions,
  FMI ``spec.fmi``; its A, B, C, D, x0 parameters are set from the model and ``x0``. The mapping is the FMU's
  own (u, y, x), so a scenario needs no names.
* ``path = "..."``: any FMU; ``path`` is relative to ``base_dir`` (the scenario's folder).
  ``source = "....py"``: a pythonfmu script, built on demand (cached) into an FMU.
  ``builtin = "linear_ss_arrays"``: the project's FMI 3 structural-parameter FMU, used like a vendor FMU.
  ``inputs``/``outputs`` (required) and ``states`` (optional) map the FMU's variables to u, y, x;
  ``parameters``/``start`` are set before initialisation; with ``apply_x0`` (default) the agent's ``x0``
  becomes the start values of the ``states`` variables.

The load-time checks are :mod:`cosim.plants.fmu_checks`.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

import numpy as np

from cosim.plants.backend import CheckContext
from cosim.plants.base import Plant, PlantError
from cosim.plants.fmu_checks import check_fmu_spec
from cosim.plants.fmu_files import arrays_fmu, autonomous, fmu_file, resolve_fmu_path, vendor_fmu
from cosim.plants.model import Model, effective_model, nominal_model
from cosim.plants.spec import FMUPlantSpec

__all__ = ["FMUBackend", "x0_start_values"]


def _linear_parameters(m: dict[str, np.ndarray], x0: np.ndarray, fmi: int) -> dict[str, Any]:
    from cosim.fmu.build import LinearLayout

    n, p = m["B"].shape
    q = m["C"].shape[0]
    names = LinearLayout(n, p, q).parameter_names(fmi)
    values = {"A": m["A"], "B": m["B"], "C": m["C"], "D": m["D"], "x0": np.asarray(x0, dtype=float)}
    out: dict[str, Any] = {}
    for key, arr in values.items():
        flat = np.asarray(arr, dtype=float).ravel()
        if fmi == 3:
            out[key] = flat.tolist()
        else:
            out.update({nm: float(v) for nm, v in zip(names[key], flat, strict=True)})
    return out


def x0_start_values(states: list[str], x0: np.ndarray, path: Path, agent: str,
              structural: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """x0 split over the state variables (FMI 3 arrays take a slice each; mapped elements ``x[i]`` of an
    array set that array, its other elements keeping their start values)."""
    from cosim.fmu.info import apply_structural, element_count, flatten, read_md, resolve

    md = read_md(path)
    if structural:
        apply_structural(md, structural)
    out: dict[str, Any] = {}
    k = 0
    for nm in states:
        var, elem = resolve(md, nm) or (None, None)
        if var is not None and elem is not None:  # an element of an array
            (e,) = elem
            cur = out.get(var.name)
            if cur is None:
                starts = flatten(str(var.start).split()) if var.start is not None else []
                cur = [float(x) for x in starts] if len(starts) == element_count(var) else [0.0] * element_count(var)
            cur[e] = float(x0[k]) if k < x0.size else float("nan")
            out[var.name] = cur
            k += 1
            continue
        cnt = element_count(var) if var is not None else 1
        vals = x0[k:k + cnt].tolist()
        k += cnt
        out[nm] = vals[0] if (cnt == 1 and not (var is not None and var.shape)) else vals
    if k != x0.size:
        raise PlantError(f"agent {agent!r}: x0 has {x0.size} entries but the state variables {states} have {k}")
    return out


class FMUBackend:
    """FMUs stepped by FMPy (see the module docstring)."""

    name = "fmu"
    spec_class = FMUPlantSpec
    runs_native_code = True  # the FMU's shared library (or pythonfmu's) is loaded into the stepping process
    isolatable = True

    def check(self, spec: FMUPlantSpec, ctx: CheckContext) -> list[str]:
        return check_fmu_spec(spec, ctx)

    def make(self, agent: str, spec: FMUPlantSpec, model: Model, x0: np.ndarray, base_dir: Path, *,
             work_dir: Path | None = None, leader: bool = False,
             zoh: Mapping[int, np.ndarray] | None = None) -> Plant:
        extra = dict(interface=spec.interface, solver=spec.solver, tolerance=spec.tolerance, me_step=spec.me_step,
                     work_dir=work_dir)
        if spec.builtin == "linear_ss":
            return self._linear_ss(agent, spec, model, x0, extra)
        if spec.builtin == "linear_ss_arrays":
            path = arrays_fmu(agent)
        elif spec.source is not None:
            path = vendor_fmu(agent, spec, base_dir)
        elif spec.path is not None:
            path = resolve_fmu_path(spec, base_dir)
        else:
            raise PlantError(f"agent {agent!r}: a plant with type = 'fmu' needs path, source or builtin")
        return self._vendor(agent, spec, model, x0, path, leader, extra)

    @staticmethod
    def _linear_ss(agent: str, spec: FMUPlantSpec, model: Model, x0: np.ndarray, extra: dict[str, Any]) -> Plant:
        """The project's linear FMU for the model's dimensions, its parameters set from the model and x0."""
        from cosim.fmu.build import FMUBuildError, LinearLayout, build_linear_fmu
        from cosim.plants.fmu import FMUPlant

        m = effective_model(spec, model)
        n, p = m["B"].shape
        q = m["C"].shape[0]
        if x0.size != n:
            raise PlantError(f"agent {agent!r}: x0 has {x0.size} entries, the model has {n} states")
        try:
            path = build_linear_fmu(n, p, q, spec.fmi)
        except FMUBuildError as e:
            raise PlantError(f"agent {agent!r}: cannot build the linear_ss FMU: {e}") from None
        names = LinearLayout(n, p, q).names(spec.fmi)
        params = _linear_parameters(m, x0, spec.fmi)
        params.update(spec.parameters)
        return FMUPlant(agent, path, spec.inputs or names["inputs"], spec.outputs or names["outputs"],
                        spec.states or names["states"], parameters=params, start=spec.start,
                        x0_check=x0, **extra)

    @staticmethod
    def _vendor(agent: str, spec: FMUPlantSpec, model: Model, x0: np.ndarray, path: Path, leader: bool,
                extra: dict[str, Any]) -> Plant:
        """Any FMU file, mapped by the table's names; x0 applied (start values or Event Mode) or refused."""
        from cosim.fmu.info import read_md
        from cosim.plants.fmu import FMUPlant

        free = autonomous(spec, read_md(path), leader)
        if (not spec.inputs and not free) or not spec.outputs:
            raise PlantError(f"agent {agent!r}: the FMU plant {path.name} needs inputs = [...] and outputs = [...] "
                             "(the FMU variables mapped to u and y)")
        start = dict(spec.start)
        event_values: dict[str, Any] = {}
        if spec.apply_x0 and spec.states:
            values = x0_start_values(spec.states, x0, path, agent, spec.structural)
            if spec.x0_at == "event":
                event_values = values
            else:
                start = {**values, **start}
        # x0 is always applied or refused: the mapped state read back (every apply_x0 mode), else y(0) = C x0
        y0 = None if spec.states else nominal_model(spec, model)[2] @ x0
        return FMUPlant(agent, path, spec.inputs or [], spec.outputs, spec.states, parameters=spec.parameters,
                        start=start, structural=spec.structural, event_values=event_values, x0_check=x0,
                        internal_step=spec.internal_step, allow_no_inputs=free, y0_check=y0, warn_internal_step=False,
                        event_iteration_limit=spec.event_iteration_limit,
                        proceed_on_event_limit=spec.on_event_iteration_limit == "proceed", **extra)

    def describe(self, spec: FMUPlantSpec, matrices: Mapping[str, np.ndarray]) -> dict[str, Any]:
        """Its own file (a third-party plant node is told what the project's node would run)."""
        return {"builtin": spec.builtin, "path": spec.path, "source": spec.source, "fmi": spec.fmi}

    def step_map(self, spec: FMUPlantSpec, model: Model, h: float) -> np.ndarray | None:
        return None  # an FMU steps its own model

    def load_warnings(self, agent: str, spec: FMUPlantSpec, base_dir: Path) -> list[str]:
        """``plant.internal_step`` overriding the FMU's declared fixedInternalStepSize (the project's
        linear FMU declares none)."""
        if spec.internal_step is None or spec.builtin == "linear_ss":
            return []
        from cosim.fmu.info import read_md
        from cosim.plants.fmu import internal_step_warning

        w = internal_step_warning(agent, read_md(fmu_file(agent, spec, base_dir)), spec.internal_step,
                                  spec.interface)
        return [w] if w else []

    def project_fmu(self, spec: FMUPlantSpec, model: Model) -> tuple[int, int, int, Literal[2, 3]] | None:
        """(n, p, q, fmi) of the project's linear FMU (``builtin = "linear_ss"``)."""
        if spec.builtin != "linear_ss":
            return None
        m = effective_model(spec, model)
        return m["B"].shape[0], m["B"].shape[1], m["C"].shape[0], spec.fmi
