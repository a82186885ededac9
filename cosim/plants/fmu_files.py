"""The file of an FMU plant: a path relative to the scenario, a pythonfmu script built on demand, or one of the
project's FMUs (built once, cached); and whether a leader's FMU moves on its own (no input mapped)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from cosim.plants.base import PlantError
from cosim.plants.spec import FMUPlantSpec, PlantSpecBase

__all__ = ["arrays_fmu", "autonomous", "fmu_file", "fmu_spec", "resolve_fmu_path", "vendor_fmu"]


def resolve_fmu_path(spec: FMUPlantSpec, base_dir: Path) -> Path:
    """Absolute path of ``spec.path`` (relative paths are relative to the scenario's folder)."""
    p = Path(str(spec.path)).expanduser()
    return p if p.is_absolute() else Path(base_dir) / p


def vendor_fmu(agent: str, spec: FMUPlantSpec, base_dir: Path) -> Path:
    """The FMU built (cached) from the pythonfmu script ``spec.source``."""
    from cosim.fmu.build import FMUBuildError, build_vendor_fmu

    script = Path(str(spec.source)).expanduser()
    script = script if script.is_absolute() else Path(base_dir) / script
    try:
        return build_vendor_fmu(script)
    except FMUBuildError as e:
        raise PlantError(f"agent {agent!r}: cannot build the FMU from {spec.source!r}: {e}") from None


def arrays_fmu(agent: str) -> Path:
    """The project's FMI 3 structural-parameter FMU (built once, cached), used as a vendor FMU."""
    from cosim.fmu.build import FMUBuildError, build_linear_fmu

    try:
        return build_linear_fmu(2, 1, 1, 3, arrays=True)
    except FMUBuildError as e:
        raise PlantError(f"agent {agent!r}: cannot build the linear_ss_arrays FMU: {e}") from None


def fmu_file(agent: str, spec: FMUPlantSpec, base_dir: Path) -> Path:
    """The .fmu file of an FMU plant (built on demand for ``builtin``/``source``)."""
    if spec.builtin == "linear_ss_arrays":
        return arrays_fmu(agent)
    if spec.source is not None:
        return vendor_fmu(agent, spec, base_dir)
    return resolve_fmu_path(spec, base_dir)


def autonomous(spec: Any, md: Any, leader: bool) -> bool:
    """A leader FMU with no input mapped (``inputs = []``, or none given and the FMU has no inputs)."""
    if not leader or not isinstance(spec, FMUPlantSpec):
        return False
    if spec.inputs is not None:
        return len(spec.inputs) == 0
    return md is not None and not any(v.causality == "input" for v in md.modelVariables)


def fmu_spec(agent: str, spec: PlantSpecBase) -> FMUPlantSpec:
    """``spec`` as an FMU plant's, for the steps that only an FMU has (its linearisation, an autonomous leader's
    run); a ``PlantError`` naming the agent for another backend's."""
    if not isinstance(spec, FMUPlantSpec):
        raise PlantError(f"agent {agent!r}: the plant has type = {spec.type!r}, not 'fmu'", agent=agent)
    return spec
