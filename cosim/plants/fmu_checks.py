"""Load-time checks of an FMU plant's table (the ``fmu`` backend's ``check``), reading model descriptions only.

Every problem at once: the FMU's source (exactly one of path, source, builtin), a broken path or an unreadable
FMU, an unsupported interface, structural parameters, where x0 goes, missing names with the FMU's names, wrong
causality/type/variability, sizes that do not match the law's u and y and x0, states that cannot take x0, and
an internal step that does not divide the macro step.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from cosim.plants.backend import CheckContext
from cosim.plants.base import PlantError
from cosim.plants.fmu_files import arrays_fmu, autonomous, resolve_fmu_path, vendor_fmu
from cosim.plants.model import effective_model
from cosim.plants.spec import FMUPlantSpec

__all__ = ["check_fmu_spec"]


def check_fmu_spec(spec: FMUPlantSpec, ctx: CheckContext) -> list[str]:
    """Every problem of an FMU plant's table (empty: fine); see the module docstring."""
    sources = [k for k in ("path", "builtin", "source") if getattr(spec, k) is not None]
    if len(sources) != 1:
        return ["a plant with type = 'fmu' needs exactly one of path = '....fmu', source = '....py' "
                f"(pythonfmu) or builtin = 'linear_ss' (got {', '.join(sources) or 'none'})"]
    if spec.builtin == "linear_ss":
        m = effective_model(spec, ctx.model)
        if ctx.x0.size != m["A"].shape[0]:
            return [f"x0 has {ctx.x0.size} entries, the model has {m['A'].shape[0]} states"]
        return []
    path, problem = _fmu_path(spec, ctx)
    if path is None:
        return [problem]
    from cosim.fmu.info import FMUReadError, read_md
    from cosim.fmu.instance import choose_kind

    try:
        md = read_md(path)
    except FMUReadError as e:
        return [f"path: {e}"]
    try:
        kind = choose_kind(md, spec.interface, ctx.agent)
    except PlantError as e:
        # the cause: nothing else about this FMU matters (its variables' types follow from it)
        return [str(e).split(": ", 1)[-1]]
    probs = _modes(spec, md, kind)
    free = autonomous(spec, md, ctx.leader)
    probs += _mapping(spec, md, ctx, free)
    probs += _states(spec, md, ctx)
    probs += _steps(spec, md, kind, ctx.h)
    return probs


def _fmu_path(spec: FMUPlantSpec, ctx: CheckContext) -> tuple[Path | None, str]:
    """The FMU file to read (built for ``source``/``linear_ss_arrays``), or None and the problem."""
    if spec.builtin == "linear_ss_arrays":
        try:
            return arrays_fmu(ctx.agent), ""
        except PlantError as e:
            return None, f"builtin: {e}"
    if spec.source is not None:
        script = Path(spec.source).expanduser()
        script = script if script.is_absolute() else Path(ctx.base_dir) / script
        if not script.is_file():
            return None, f"source: pythonfmu script not found: {script} (relative to {ctx.base_dir})"
        try:
            return vendor_fmu(ctx.agent, spec, ctx.base_dir), ""
        except PlantError as e:
            return None, f"source: {e}"
    path = resolve_fmu_path(spec, ctx.base_dir)
    if not path.exists():
        return None, f"path: FMU file not found: {path} (relative paths are relative to {ctx.base_dir})"
    return path, ""


def _modes(spec: FMUPlantSpec, md: Any, kind: str) -> list[str]:
    """Structural parameters (FMI 3) and where x0 goes (``x0_at = "event"`` needs Event Mode)."""
    probs: list[str] = []
    if spec.structural:
        from cosim.fmu.info import apply_structural

        probs += [f"structural: {m}" for m in apply_structural(md, spec.structural)]
    if spec.x0_at == "event" and not md.fmiVersion.startswith("3"):
        probs.append("x0_at: 'event' (x0 set in Event Mode after initialisation) needs an FMI 3 FMU")
    elif spec.x0_at == "event" and kind == "CS" and not getattr(md.coSimulation, "hasEventMode", False):
        probs.append("x0_at: 'event' needs Event Mode, which this Co-Simulation FMU does not declare "
                     "(hasEventMode = false); give x0 as its start values or parameters instead")
    return probs


def _listing(md: Any, causality: str) -> str:
    vs = [v.name for v in md.modelVariables if v.causality == causality]
    return ", ".join(vs[:12]) + (" ..." if len(vs) > 12 else "") if vs else "none"


def _all_exist(md: Any, names: list[str] | None) -> bool:
    from cosim.fmu.info import ElementError, resolve

    try:
        return bool(names) and all(resolve(md, nm) is not None for nm in names or ())
    except ElementError:
        return False


def _mapping(spec: FMUPlantSpec, md: Any, ctx: CheckContext, free: bool) -> list[str]:
    """The inputs/outputs/states mapping: given, naming the FMU's variables, and of the law's sizes."""
    from cosim.plants.fmu import check_mapping, mapped_size

    probs: list[str] = []
    if not spec.inputs and not free:
        hint = " (a leader whose FMU has its own motion takes inputs = [])" if ctx.leader else ""
        probs.append(f"inputs: missing mapping: name the FMU inputs for u (p = {ctx.p}); the FMU's inputs are: "
                     f"{_listing(md, 'input')}{hint}")
    if not spec.outputs:
        probs.append(f"outputs: missing mapping: name the FMU outputs for y (q = {ctx.q}); the FMU's outputs "
                     f"are: {_listing(md, 'output')}")
    values = {**spec.parameters, **spec.start}
    probs += check_mapping(md, spec.inputs, spec.outputs, spec.states, values)
    if not free and _all_exist(md, spec.inputs) and mapped_size(md, spec.inputs) != ctx.p:
        probs.append(f"inputs: {spec.inputs} give {mapped_size(md, spec.inputs)} value(s) but the law's u has "
                     f"p = {ctx.p}")
    if _all_exist(md, spec.outputs) and mapped_size(md, spec.outputs) != ctx.q:
        probs.append(f"outputs: {spec.outputs} give {mapped_size(md, spec.outputs)} value(s) but the law's y has "
                     f"q = {ctx.q}")
    return probs


def _states(spec: FMUPlantSpec, md: Any, ctx: CheckContext) -> list[str]:
    """The mapped states: as many values as x0, and settable before initialisation when x0 goes there."""
    if spec.states is None or not _all_exist(md, spec.states):
        return []
    from cosim.fmu.info import resolve, settable_before_init
    from cosim.plants.fmu import mapped_size

    ns = mapped_size(md, spec.states)
    if ns != ctx.x0.size:
        return [f"states: {spec.states} give {ns} value(s) but x0 has {ctx.x0.size}"]
    probs: list[str] = []
    if spec.apply_x0 and spec.x0_at == "start":
        for nm in spec.states:
            found = resolve(md, nm)
            v = found[0] if found is not None else None
            if nm not in spec.start and v is not None and not settable_before_init(v):
                probs.append(f"states: x0 cannot be applied: {nm!r} is not settable before initialisation "
                             f"(causality {v.causality!r}, initial {v.initial!r}); set the FMU's own initial-"
                             "state parameters in parameters/start and apply_x0 = false (or x0_at = 'event' "
                             "for an FMI 3 FMU that takes its state in Event Mode)")
    return probs


def _divides(h: float, step: float) -> bool:
    ratio = h / step
    return not (round(ratio) < 1 or abs(ratio - round(ratio)) > 1e-9 * max(1.0, ratio))


def _steps(spec: FMUPlantSpec, md: Any, kind: str, h: float | None) -> list[str]:
    """A fixed internal step (Co-Simulation) or Euler step (Model Exchange) must divide the macro step ``h``."""
    if h is None:
        return []
    if kind == "CS":
        it = md.coSimulation
        fixed = spec.internal_step if spec.internal_step is not None else getattr(it, "fixedInternalStepSize", None)
        if fixed and not _divides(h, float(fixed)):
            return [f"the FMU integrates with a fixed internal step of {float(fixed):g} s, which does not "
                    f"divide the macro step h = {h:g} s (if the FMU's fixedInternalStepSize is false, "
                    "give its real step as plant.internal_step = ...)"]
    if kind == "ME" and spec.solver == "euler" and spec.me_step and not _divides(h, spec.me_step):
        return [f"me_step = {spec.me_step:g} s does not divide the macro step h = {h:g} s"]
    return []
