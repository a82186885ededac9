"""Scenario ``[agents.plant]`` table -> a ``Plant``, and the load-time checks of that table.

``make_plant(agent, spec, model, x0, base_dir)``:

* ``type = "statespace"``: ``StateSpacePlant`` with the spec's A, B, C, D where given, else ``[model]``'s.
* ``type = "fmu", builtin = "linear_ss"``: the project's linear FMU (``cosim.fmu.build``, cached) for the
  model's dimensions, FMI ``spec.fmi``; its A, B, C, D, x0 parameters are set from the model and ``x0``.
  The mapping is the FMU's own (u, y, x), so a scenario needs no names.
* ``type = "fmu", path = "..."``: any FMU; ``path`` is relative to ``base_dir`` (the scenario's folder).
  ``type = "fmu", source = "....py"``: a pythonfmu script, built on demand (cached) into an FMU.
  ``inputs``/``outputs`` (required) and ``states`` (optional) map the FMU's variables to u, y, x;
  ``parameters``/``start`` are set before initialisation; with ``apply_x0`` (default) the agent's ``x0``
  becomes the start values of the ``states`` variables.

``check_plant_spec`` returns every problem at once (broken path, unreadable FMU, unsupported interface,
missing names with the close names, wrong causality/type/variability, sizes that do not match the law's u
and y, a missing mapping), without loading any binary.

``nominal_model(spec, model)``: the (A, B, C) for control design -- ``spec.nominal`` when given (the FMU
is then the "true" plant), else the statespace overrides, else ``[model]``.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from cosim.plants.base import Plant, PlantError
from cosim.plants.spec import PlantSpec
from cosim.plants.statespace import StateSpacePlant

Model = Mapping[str, Any]


def _mat(x: Any) -> np.ndarray | None:
    return None if x is None else np.atleast_2d(np.asarray(x, dtype=float))


def effective_model(spec: PlantSpec, model: Model) -> dict[str, np.ndarray]:
    """A, B, C, D of the simulated linear plant: the spec's matrices where given, else ``[model]``'s."""
    A = _mat(spec.A) if spec.A is not None else _mat(model["A"])
    B = _mat(spec.B) if spec.B is not None else _mat(model["B"])
    if spec.C is not None:
        C = _mat(spec.C)
    elif model.get("C") is not None:
        C = _mat(model["C"])
    else:
        C = np.eye(A.shape[0])
    if spec.D is not None:
        D = _mat(spec.D)
    elif model.get("D") is not None:
        D = _mat(model["D"])
    else:
        D = np.zeros((C.shape[0], B.shape[1]))
    return {"A": A, "B": B, "C": C, "D": D}


def nominal_model(spec: PlantSpec, model: Model) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A, B, C) used to design this agent's control."""
    if spec.nominal is not None:
        A = _mat(spec.nominal.A)
        B = _mat(spec.nominal.B)
        C = _mat(spec.nominal.C) if spec.nominal.C is not None else effective_model(spec, model)["C"]
        return A, B, C
    m = effective_model(spec, model)
    return m["A"], m["B"], m["C"]


def resolve_fmu_path(spec: PlantSpec, base_dir: Path) -> Path:
    """Absolute path of ``spec.path`` (relative paths are relative to the scenario's folder)."""
    p = Path(spec.path).expanduser()
    return p if p.is_absolute() else Path(base_dir) / p


def _vendor_fmu(agent: str, spec: PlantSpec, base_dir: Path) -> Path:
    from cosim.fmu.build import FMUBuildError, build_vendor_fmu

    script = Path(spec.source).expanduser()
    script = script if script.is_absolute() else Path(base_dir) / script
    try:
        return build_vendor_fmu(script)
    except FMUBuildError as e:
        raise PlantError(f"agent {agent!r}: cannot build the FMU from {spec.source!r}: {e}") from None


def fmu_file(agent: str, spec: PlantSpec, base_dir: Path) -> Path:
    """The .fmu file of an FMU plant (built on demand for ``builtin``/``source``)."""
    if spec.builtin == "linear_ss_arrays":
        return _arrays_fmu(agent)
    if spec.source is not None:
        return _vendor_fmu(agent, spec, base_dir)
    return resolve_fmu_path(spec, base_dir)


def _arrays_fmu(agent: str) -> Path:
    """The project's FMI 3 structural-parameter FMU (built once, cached), used as a vendor FMU."""
    from cosim.fmu.build import FMUBuildError, build_linear_fmu

    try:
        return build_linear_fmu(2, 1, 1, 3, arrays=True)
    except FMUBuildError as e:
        raise PlantError(f"agent {agent!r}: cannot build the linear_ss_arrays FMU: {e}") from None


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
            out.update({nm: float(v) for nm, v in zip(names[key], flat)})
    return out


def autonomous(spec: PlantSpec, md, leader: bool) -> bool:
    """A leader FMU with no input mapped (``inputs = []``, or none given and the FMU has no inputs)."""
    if not leader or spec.type != "fmu":
        return False
    if spec.inputs is not None:
        return len(spec.inputs) == 0
    return md is not None and not any(v.causality == "input" for v in md.modelVariables)


def make_plant(agent: str, spec: PlantSpec, model: Model, x0: np.ndarray, base_dir: Path,
               *, work_dir: Path | None = None, leader: bool = False,
               zoh: Mapping[int, np.ndarray] | None = None) -> Plant:
    """The plant of ``agent`` (see the module docstring). Raises ``PlantError`` naming the agent.
    ``leader``: a leader may have an autonomous FMU (no inputs). ``zoh``: a state-space plant's step maps
    ``{h_ns: [Phi, Gamma]}`` (:meth:`StateSpacePlant.step_map`; an FMU steps its own model)."""
    x0 = np.asarray(x0, dtype=float).ravel()
    if spec.type == "fmu" and spec.isolate:
        from cosim.plants.isolated import IsolatedPlant

        return IsolatedPlant(agent, spec, model, x0, base_dir, leader=leader)
    if spec.type == "statespace":
        m = effective_model(spec, model)
        n = m["A"].shape[0]
        if x0.size != n:
            raise PlantError(f"agent {agent!r}: x0 has {x0.size} entries, the plant has {n} states")
        return StateSpacePlant(agent, m["A"], m["B"], m["C"], m["D"], x0, zoh=zoh)

    from cosim.plants.fmu import FMUPlant

    extra = dict(interface=spec.interface, solver=spec.solver, tolerance=spec.tolerance, me_step=spec.me_step,
                 work_dir=work_dir)
    if spec.builtin == "linear_ss":
        from cosim.fmu.build import FMUBuildError, LinearLayout, build_linear_fmu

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

    if spec.builtin == "linear_ss_arrays":
        path = _arrays_fmu(agent)
    elif spec.source is not None:
        path = _vendor_fmu(agent, spec, base_dir)
    elif spec.path is not None:
        path = resolve_fmu_path(spec, base_dir)
    else:
        raise PlantError(f"agent {agent!r}: a plant with type = 'fmu' needs path, source or builtin")
    from cosim.fmu.info import read_md

    free = autonomous(spec, read_md(path), leader)
    if (not spec.inputs and not free) or not spec.outputs:
        raise PlantError(f"agent {agent!r}: the FMU plant {path.name} needs inputs = [...] and outputs = [...] "
                         "(the FMU variables mapped to u and y)")
    start = dict(spec.start)
    event_values: dict[str, Any] = {}
    if spec.apply_x0 and spec.states:
        values = _x0_start(spec.states, x0, path, agent, spec.structural)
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


def _x0_start(states: list[str], x0: np.ndarray, path: Path, agent: str,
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
        found = resolve(md, nm)
        if found is not None and found[1] is not None:  # an element of an array
            v, (e,) = found
            cur = out.get(v.name)
            if cur is None:
                starts = flatten(str(v.start).split()) if v.start is not None else []
                cur = [float(x) for x in starts] if len(starts) == element_count(v) else [0.0] * element_count(v)
            cur[e] = float(x0[k]) if k < x0.size else float("nan")
            out[v.name] = cur
            k += 1
            continue
        v = found[0] if found is not None else None
        cnt = element_count(v) if v is not None else 1
        vals = x0[k:k + cnt].tolist()
        k += cnt
        out[nm] = vals[0] if (cnt == 1 and not (v is not None and v.shape)) else vals
    if k != x0.size:
        raise PlantError(f"agent {agent!r}: x0 has {x0.size} entries but the state variables {states} have {k}")
    return out


# ---------------------------------------------------------------------------------------------------------
# load-time validation


def check_plant_spec(agent: str, spec: PlantSpec, model: Model, x0: np.ndarray, base_dir: Path,
                     *, h: float | None = None, leader: bool = False) -> list[str]:
    """Every problem with an agent's plant table (empty: fine). Reads FMU model descriptions only.

    ``h`` (optional, seconds): also check that an FMU can take this macro step.
    """
    probs: list[str] = []
    x0 = np.asarray(x0, dtype=float).ravel()
    try:
        mA, mB, mC = _mat(model["A"]), _mat(model["B"]), _mat(model.get("C")) if model.get("C") is not None else None
    except (KeyError, ValueError, TypeError) as e:
        return [f"the scenario's [model] is not usable: {e}"]
    n_law, p_law = mB.shape
    q_law = mC.shape[0] if mC is not None else mA.shape[0]

    # nominal model consistency
    if spec.nominal is not None:
        try:
            A, B, C = nominal_model(spec, model)
            if A.shape != (A.shape[0], A.shape[0]) or B.shape[0] != A.shape[0] or C.shape[1] != A.shape[0]:
                probs.append(f"nominal: inconsistent shapes A {A.shape}, B {B.shape}, C {C.shape}")
            elif (A.shape[0], B.shape[1], C.shape[0]) != (n_law, p_law, q_law):
                probs.append(f"nominal: (n, p, q) = {(A.shape[0], B.shape[1], C.shape[0])} differs from the "
                             f"law's {(n_law, p_law, q_law)} (the scenario's [model])")
        except (ValueError, TypeError) as e:
            probs.append(f"nominal: not a matrix: {e}")

    if spec.type == "statespace":
        for key in ("path", "builtin", "source", "inputs", "outputs", "states"):
            if getattr(spec, key) is not None:
                probs.append(f"{key}: only a plant with type = 'fmu' takes {key}")
        try:
            m = effective_model(spec, model)
        except (ValueError, TypeError) as e:
            return probs + [f"matrices: {e}"]
        n = m["A"].shape[0]
        if m["A"].shape != (n, n):
            probs.append(f"A: must be square, got {m['A'].shape}")
        if m["B"].shape[0] != n:
            probs.append(f"B: must have {n} rows, got {m['B'].shape}")
        if m["C"].shape[1] != n:
            probs.append(f"C: must have {n} columns, got {m['C'].shape}")
        if m["D"].shape != (m["C"].shape[0], m["B"].shape[1]):
            probs.append(f"D: must have shape {(m['C'].shape[0], m['B'].shape[1])}, got {m['D'].shape}")
        if x0.size != n:
            probs.append(f"x0 has {x0.size} entries, the plant has {n} states")
        if m["B"].shape[1] != p_law or m["C"].shape[0] != q_law:
            probs.append(f"the plant's (p, q) = {(m['B'].shape[1], m['C'].shape[0])} do not match the law's "
                         f"u and y sizes {(p_law, q_law)}")
        return probs

    # ---- FMU plants ----
    sources = [k for k in ("path", "builtin", "source") if getattr(spec, k) is not None]
    if len(sources) != 1:
        probs.append("a plant with type = 'fmu' needs exactly one of path = '....fmu', source = '....py' "
                     f"(pythonfmu) or builtin = 'linear_ss' (got {', '.join(sources) or 'none'})")
        return probs
    if spec.builtin == "linear_ss":
        m = effective_model(spec, model)
        if x0.size != m["A"].shape[0]:
            probs.append(f"x0 has {x0.size} entries, the model has {m['A'].shape[0]} states")
        return probs

    if spec.builtin == "linear_ss_arrays":
        try:
            path = _arrays_fmu(agent)
        except PlantError as e:
            return probs + [f"builtin: {e}"]
    elif spec.source is not None:
        script = Path(spec.source).expanduser()
        script = script if script.is_absolute() else Path(base_dir) / script
        if not script.is_file():
            return probs + [f"source: pythonfmu script not found: {script} (relative to {base_dir})"]
        try:
            path = _vendor_fmu(agent, spec, base_dir)
        except PlantError as e:
            return probs + [f"source: {e}"]
    else:
        path = resolve_fmu_path(spec, base_dir)
        if not path.exists():
            return probs + [f"path: FMU file not found: {path} (relative paths are relative to {base_dir})"]

    from cosim.fmu.info import FMUReadError, read_md
    from cosim.fmu.instance import choose_kind
    from cosim.plants.fmu import check_mapping, mapped_size

    try:
        md = read_md(path)
    except FMUReadError as e:
        return probs + [f"path: {e}"]
    try:
        kind = choose_kind(md, spec.interface, agent)
    except PlantError as e:
        # the cause: nothing else about this FMU matters (its variables' types follow from it)
        return probs + [str(e).split(": ", 1)[-1]]
    if spec.structural:
        from cosim.fmu.info import apply_structural

        probs += [f"structural: {m}" for m in apply_structural(md, spec.structural)]
    if spec.x0_at == "event" and not md.fmiVersion.startswith("3"):
        probs.append("x0_at: 'event' (x0 set in Event Mode after initialisation) needs an FMI 3 FMU")
    elif spec.x0_at == "event" and kind == "CS" and not getattr(md.coSimulation, "hasEventMode", False):
        probs.append("x0_at: 'event' needs Event Mode, which this Co-Simulation FMU does not declare "
                     "(hasEventMode = false); give x0 as its start values or parameters instead")
    free = autonomous(spec, md, leader)

    def listing(causality: str) -> str:
        vs = [v.name for v in md.modelVariables if v.causality == causality]
        return ", ".join(vs[:12]) + (" ..." if len(vs) > 12 else "") if vs else "none"

    if not spec.inputs and not free:
        hint = " (a leader whose FMU has its own motion takes inputs = [])" if leader else ""
        probs.append(f"inputs: missing mapping: name the FMU inputs for u (p = {p_law}); the FMU's inputs are: "
                     f"{listing('input')}{hint}")
    if not spec.outputs:
        probs.append(f"outputs: missing mapping: name the FMU outputs for y (q = {q_law}); the FMU's outputs "
                     f"are: {listing('output')}")
    values = {**spec.parameters, **spec.start}
    probs += check_mapping(md, spec.inputs, spec.outputs, spec.states, values)

    def all_exist(names):
        from cosim.fmu.info import ElementError, resolve

        try:
            return names and all(resolve(md, nm) is not None for nm in names)
        except ElementError:
            return False

    if not free and all_exist(spec.inputs) and mapped_size(md, spec.inputs) != p_law:
        probs.append(f"inputs: {spec.inputs} give {mapped_size(md, spec.inputs)} value(s) but the law's u has "
                     f"p = {p_law}")
    if all_exist(spec.outputs) and mapped_size(md, spec.outputs) != q_law:
        probs.append(f"outputs: {spec.outputs} give {mapped_size(md, spec.outputs)} value(s) but the law's y has "
                     f"q = {q_law}")
    if spec.states is not None and all_exist(spec.states):
        ns = mapped_size(md, spec.states)
        if ns != x0.size:
            probs.append(f"states: {spec.states} give {ns} value(s) but x0 has {x0.size}")
        elif spec.apply_x0 and spec.x0_at == "start":
            from cosim.fmu.info import resolve, settable_before_init

            for nm in spec.states:
                v = resolve(md, nm)[0]
                if nm not in spec.start and not settable_before_init(v):
                    probs.append(f"states: x0 cannot be applied: {nm!r} is not settable before initialisation "
                                 f"(causality {v.causality!r}, initial {v.initial!r}); set the FMU's own initial-"
                                 "state parameters in parameters/start and apply_x0 = false (or x0_at = 'event' "
                                 "for an FMI 3 FMU that takes its state in Event Mode)")
    if kind == "CS" and h is not None:
        it = md.coSimulation
        fixed = spec.internal_step if spec.internal_step is not None else getattr(it, "fixedInternalStepSize", None)
        if fixed:
            ratio = h / float(fixed)
            if round(ratio) < 1 or abs(ratio - round(ratio)) > 1e-9 * max(1.0, ratio):
                probs.append(f"the FMU integrates with a fixed internal step of {float(fixed):g} s, which does not "
                             f"divide the macro step h = {h:g} s (if the FMU's fixedInternalStepSize is false, "
                             "give its real step as plant.internal_step = ...)")
    if kind == "ME" and spec.solver == "euler" and spec.me_step and h is not None:
        ratio = h / spec.me_step
        if round(ratio) < 1 or abs(ratio - round(ratio)) > 1e-9 * max(1.0, ratio):
            probs.append(f"me_step = {spec.me_step:g} s does not divide the macro step h = {h:g} s")
    return probs
