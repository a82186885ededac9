"""The interface of any FMU (FMI 2.0 / 3.0), and the name-based variable checks that plants use.

``fmu_info(path)`` returns an ``FMUInfo``: FMI version, kinds (CS / ME / SE), capabilities, and every
variable with its type, causality, variability, initial, start value and shape. ``format_info`` prints it
(``cosim fmu info FILE``), ``FMUInfo.to_dict`` gives JSON (``--json``).

Variables are always resolved by NAME (``find_variable``): FMUs may reuse a value reference across types
or alias several names to one value reference, so a value reference alone never identifies a variable.
"""

from __future__ import annotations

import difflib
import re
import zipfile
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from cosim.errors import CosimError

FLOAT_TYPES = ("Real", "Float64")  # what plant inputs, outputs and states must be


class FMUReadError(CosimError, ValueError):
    """The file is not a readable FMU (missing, not a zip, no/invalid modelDescription.xml)."""


def read_md(path: str | Path):
    """Read the model description of an FMU file (or extracted directory) without extracting binaries."""
    from fmpy import read_model_description

    p = Path(path)
    if not p.exists():
        raise FMUReadError(f"FMU file not found: {p}")
    try:
        md = read_model_description(str(p), validate=False)
    except Exception as e:  # fmpy raises plain Exception / zipfile / lxml errors
        raise FMUReadError(f"cannot read the model description of {p}: {type(e).__name__}: {e}") from e
    if md.fmiVersion.startswith("3"):
        _fmi3_fixups(p, md)
    return md


def _fmi3_fixups(p: Path, md) -> None:
    """FMPy 0.3 does not copy FMI 3's ``providesDirectionalDerivatives`` (plural) into its
    ``providesDirectionalDerivative`` field; read it from the XML so callers see one name."""
    import xml.etree.ElementTree as ET

    try:
        if p.is_dir():
            root = ET.parse(p / "modelDescription.xml").getroot()
        else:
            with zipfile.ZipFile(p) as zf:
                root = ET.fromstring(zf.read("modelDescription.xml"))
    except (OSError, KeyError, ET.ParseError, zipfile.BadZipFile):  # pragma: no cover - fmpy just read it
        return
    for tag, it in (("ModelExchange", md.modelExchange), ("CoSimulation", md.coSimulation)):
        el = root.find(tag)
        if el is not None and it is not None:
            it.providesDirectionalDerivative = el.get("providesDirectionalDerivatives") in ("true", "1")


def kinds(md) -> list[str]:
    """``["CS", "ME", "SE"]`` subset that the FMU declares."""
    out = []
    if md.coSimulation is not None:
        out.append("CS")
    if md.modelExchange is not None:
        out.append("ME")
    if getattr(md, "scheduledExecution", None) is not None:
        out.append("SE")
    return out


def element_count(var) -> int:
    """Number of scalar elements of a variable (product of its dimensions; 1 for a scalar)."""
    shape = getattr(var, "shape", None)
    if not shape:
        return 1
    n = 1
    for d in shape:
        n *= int(d)
    return n


def variables_by_name(md) -> dict[str, Any]:
    """Name (and FMI 3 alias name) -> model variable."""
    out: dict[str, Any] = {}
    for v in md.modelVariables:
        out[v.name] = v
        for a in getattr(v, "aliases", None) or []:
            out.setdefault(a.name, v)
    return out


def close_names(name: str, candidates: Iterable[str], n: int = 5) -> list[str]:
    """The candidates closest to ``name`` (difflib), plus the array base name of ``name[...]``."""
    cands = list(candidates)
    out = difflib.get_close_matches(name, cands, n=n, cutoff=0.5)
    base = re.sub(r"\[.*\]$", "", name)
    if base != name and base in cands and base not in out:
        out.insert(0, base)
    low = name.lower()
    for c in cands:  # case-only differences are the most common typo
        if c.lower() == low and c not in out:
            out.insert(0, c)
    return out[:n]


def find_variable(md, name: str):
    """The variable called ``name`` or None."""
    return variables_by_name(md).get(name)


_ELEMENT = re.compile(r"^(?P<base>.+)\[(?P<idx>\s*\d+\s*(?:,\s*\d+\s*)*)\]$")


class ElementError(CosimError, ValueError):
    """``a[i, j]`` names an array but the index does not fit its shape."""


def resolve(md, name: str) -> tuple[Any, list[int] | None] | None:
    """``(variable, flat element indices)`` for ``name``: a variable (indices None: all its elements), or
    one element ``a[i]`` / ``a[i,j]`` of an FMI 3 array variable ``a`` (1-based, as FMI 3 names elements;
    row-major flat index). None when neither exists; ``ElementError`` for an index outside the shape."""
    v = find_variable(md, name)
    if v is not None:
        return v, None
    m = _ELEMENT.match(name)
    if not m:
        return None
    v = find_variable(md, m.group("base"))
    if v is None or not getattr(v, "shape", None):
        return None
    idx = [int(x) for x in m.group("idx").split(",")]
    shape = [int(d) for d in v.shape]
    if len(idx) != len(shape) or any(i < 1 or i > d for i, d in zip(idx, shape, strict=True)):
        raise ElementError(f"{name!r}: {m.group('base')!r} has shape {tuple(shape)} (1-based indices "
                           f"{', '.join(f'1..{d}' for d in shape)})")
    flat = 0
    for i, d in zip(idx, shape, strict=True):
        flat = flat * d + (i - 1)
    return v, [flat]


def structural_parameters(md) -> list[Any]:
    """The FMI 3 structural parameters (causality ``structuralParameter``)."""
    return [v for v in md.modelVariables if v.causality == "structuralParameter"]


def apply_structural(md, values: Mapping[str, Any]) -> list[str]:
    """Set the array shapes of ``md`` from structural parameter ``values`` (name -> int) as the FMU will
    have them after Configuration Mode; return the problems (unknown name, not structural, not >= 1)."""
    probs: list[str] = []
    by_vr: dict[int, int] = {}
    for name, val in values.items():
        v = find_variable(md, name)
        if v is None:
            probs.append(missing_message("structural parameter", name, md))
            continue
        if v.causality != "structuralParameter":
            probs.append(f"{name!r} has causality {v.causality!r}; structural = {{...}} sets FMI 3 structural "
                         "parameters (causality 'structuralParameter', set in Configuration Mode); "
                         "use parameters = {...} for it")
            continue
        if isinstance(val, bool) or not isinstance(val, int) or val < 0:
            probs.append(f"structural parameter {name!r} must be an integer >= 0, got {val!r}")
            continue
        by_vr[int(v.valueReference)] = int(val)
        v.start = str(val)
    for v in md.modelVariables:
        dims = getattr(v, "dimensions", None) or []
        if not dims:
            continue
        shape = []
        for d in dims:
            if d.start is not None:
                shape.append(int(d.start))
            elif d.valueReference is not None and int(d.valueReference) in by_vr:
                shape.append(by_vr[int(d.valueReference)])
            else:
                var = getattr(d, "variable", None)
                shape.append(int(var.start) if var is not None and var.start is not None else 0)
        v.shape = tuple(shape)
    if md.fmiVersion.startswith("3") and by_vr:
        md.numberOfContinuousStates = sum(element_count(u.variable) for u in md.derivatives)
        md.numberOfEventIndicators = sum(element_count(u.variable) for u in md.eventIndicators)
    return probs


def missing_message(what: str, name: str, md) -> str:
    names = variables_by_name(md)
    close = close_names(name, names)
    hint = f"; close names: {', '.join(repr(c) for c in close)}" if close else ""
    return f"{what} {name!r} is not a variable of the FMU{hint}"


# What each role needs -----------------------------------------------------------------------------------

ROLE_RULES = {
    # role: (allowed causalities, allowed variabilities, float only)
    "input": (("input",), ("continuous", "discrete"), True),
    "output": (("output",), ("continuous", "discrete"), True),
    "state": (("output", "local"), ("continuous", "discrete"), True),
    "parameter": (("parameter", "structuralParameter"), ("fixed", "tunable"), False),
}


def settable_before_init(var) -> bool:
    """Can a start value be set before/in initialisation? (inputs; non-constants with initial exact/approx)."""
    if var.causality == "input":
        return True
    if var.variability == "constant":
        return False
    if var.causality in ("parameter", "structuralParameter"):
        return True
    return var.initial in ("exact", "approx")


def check_role(md, role: str, name: str) -> list[str]:
    """Problems with using variable ``name`` (or an array element ``a[i]``) as a plant ``role`` (input,
    output, state, parameter)."""
    label = {"input": "input", "output": "output", "state": "state", "parameter": "parameter"}[role]
    try:
        found = resolve(md, name)
    except ElementError as e:
        return [f"{label} {e}"]
    if found is None:
        return [missing_message(label, name, md)]
    v = found[0]
    caus, varis, float_only = ROLE_RULES[role]
    probs = []
    if v.causality not in caus:
        probs.append(f"{label} {name!r} has causality {v.causality!r}; a plant {label} needs causality "
                     f"{' or '.join(repr(c) for c in caus)}")
    if v.variability not in varis:
        probs.append(f"{label} {name!r} has variability {v.variability!r}; a plant {label} needs variability "
                     f"{' or '.join(repr(c) for c in varis)}")
    if float_only and v.type not in FLOAT_TYPES:
        probs.append(f"{label} {name!r} has type {v.type}; a plant {label} must be Real (FMI 2) / Float64 (FMI 3)")
    return probs


def check_start(md, name: str, value: Any) -> list[str]:
    """Problems with setting ``name`` = ``value`` before initialisation (parameters and start values)."""
    v = find_variable(md, name)
    if v is None:
        return [missing_message("start value for", name, md)]
    probs = []
    if not settable_before_init(v):
        probs.append(f"{name!r} cannot be set before initialisation (causality {v.causality!r}, variability "
                     f"{v.variability!r}, initial {v.initial!r})")
    count = element_count(v)
    vals = _flatten(value)
    shape = tuple(int(d) for d in (getattr(v, "shape", None) or ()))
    given = _nested_shape(value)
    if len(given) > 1 and given != shape:  # a matrix given as rows: its shape must be the variable's
        probs.append(f"{name!r} has shape {shape} (row-major; sized by its structural parameters where it has "
                     f"some) but a {'x'.join(map(str, given))} matrix was given")
    elif len(vals) != count:
        probs.append(f"{name!r} has {count} element(s) but {len(vals)} value(s) were given")
    t = v.type
    for x in vals:
        if t in ("Real", "Float64", "Float32"):
            ok = isinstance(x, (int, float)) and not isinstance(x, bool)
        elif t == "Boolean":
            ok = isinstance(x, bool) or x in (0, 1)
        elif t == "String":
            ok = isinstance(x, str)
        elif t == "Binary" or t == "Clock":
            ok = False
        else:  # Integer, Enumeration, IntN/UIntN
            ok = isinstance(x, int) and not isinstance(x, bool) or (isinstance(x, float) and x.is_integer())
        if not ok:
            probs.append(f"{name!r} has type {t}; the value {x!r} does not fit")
            break
    return probs


def _nested_shape(value: Any) -> tuple[int, ...]:
    """Shape of a nested list (rows of equal length), () for a scalar; ragged lists give their top size."""
    if not isinstance(value, (list, tuple)):
        return ()
    if value and all(isinstance(r, (list, tuple)) for r in value):
        inner = {_nested_shape(r) for r in value}
        if len(inner) == 1:
            return (len(value), *inner.pop())
    return (len(value),)


def _flatten(value: Any) -> list[Any]:
    if isinstance(value, (list, tuple)):
        out: list[Any] = []
        for x in value:
            out += _flatten(x)
        return out
    try:
        import numpy as np

        if isinstance(value, np.ndarray):
            return value.ravel().tolist()
    except ImportError:  # pragma: no cover
        pass
    return [value]


flatten = _flatten


# The printed / JSON interface ---------------------------------------------------------------------------


@dataclass
class VariableInfo:
    name: str
    type: str
    causality: str | None
    variability: str | None
    initial: str | None
    start: str | None
    value_reference: int
    shape: list[int] = field(default_factory=list)
    unit: str | None = None
    description: str | None = None
    dimensions: list[str] = field(default_factory=list)  # per dimension: a number, or the structural parameter


@dataclass
class FMUInfo:
    path: str
    fmi_version: str
    model_name: str
    generation_tool: str | None
    kinds: list[str]
    guid: str | None
    continuous_states: int
    event_indicators: int
    capabilities: dict[str, dict[str, Any]]
    default_experiment: dict[str, Any] | None
    platforms: list[str]
    variables: list[VariableInfo]
    quirks: list[str] = field(default_factory=list)  # each: what the FMU declares, and what `cosim run` does

    @property
    def structural_parameters(self) -> list[VariableInfo]:
        return self.by_causality("structuralParameter")

    def by_causality(self, causality: str) -> list[VariableInfo]:
        return [v for v in self.variables if v.causality == causality]

    @property
    def inputs(self) -> list[VariableInfo]:
        return self.by_causality("input")

    @property
    def outputs(self) -> list[VariableInfo]:
        return self.by_causality("output")

    @property
    def parameters(self) -> list[VariableInfo]:
        return [v for v in self.variables if v.causality in ("parameter", "structuralParameter", "calculatedParameter")]

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


_CAPS = ("modelIdentifier", "needsExecutionTool", "canBeInstantiatedOnlyOncePerProcess", "canGetAndSetFMUstate",
         "canSerializeFMUstate", "providesDirectionalDerivative", "providesDirectionalDerivatives",
         "canHandleVariableCommunicationStepSize", "fixedInternalStepSize", "maxOutputDerivativeOrder",
         "canInterpolateInputs", "mightReturnEarlyFromDoStep", "hasEventMode", "needsCompletedIntegratorStep",
         "providesAdjointDerivatives")


def _caps(it) -> dict[str, Any]:
    out = {}
    for k in _CAPS:
        if hasattr(it, k):
            v = getattr(it, k)
            if v not in (None, False, 0) or k == "canHandleVariableCommunicationStepSize":
                out[k] = v
    return out


def fmu_info(path: str | Path) -> FMUInfo:
    """The interface of an FMU. Raises ``FMUReadError`` for a missing or unreadable file."""
    md = read_md(path)
    caps: dict[str, dict[str, Any]] = {}
    if md.coSimulation is not None:
        caps["CS"] = _caps(md.coSimulation)
    if md.modelExchange is not None:
        caps["ME"] = _caps(md.modelExchange)
    if getattr(md, "scheduledExecution", None) is not None:
        caps["SE"] = _caps(md.scheduledExecution)
    de = md.defaultExperiment
    dexp = None
    if de is not None:
        dexp = {k: getattr(de, k) for k in ("startTime", "stopTime", "tolerance", "stepSize")
                if getattr(de, k) is not None}
    try:
        from fmpy import supported_platforms

        platforms = list(supported_platforms(str(path)))
    except (OSError, zipfile.BadZipFile):  # the FMU's file list cannot be read: no platform is known
        platforms = []
    variables = []
    by_vr = {int(v.valueReference): v for v in md.modelVariables if v.causality == "structuralParameter"}
    for v in md.modelVariables:
        dims = []
        for d in getattr(v, "dimensions", None) or []:
            if d.start is not None:
                dims.append(str(d.start))
            else:
                sp = by_vr.get(int(d.valueReference)) if d.valueReference is not None else None
                dims.append(sp.name if sp is not None else f"vr {d.valueReference}")
        variables.append(VariableInfo(
            name=v.name, type=v.type, causality=v.causality, variability=v.variability, initial=v.initial,
            start=v.start, value_reference=int(v.valueReference), shape=list(v.shape or []),
            unit=getattr(v, "unit", None) or (getattr(v.declaredType, "unit", None) if v.declaredType else None),
            description=v.description, dimensions=dims))
    return FMUInfo(path=str(path), fmi_version=md.fmiVersion, model_name=md.modelName,
                   generation_tool=md.generationTool, kinds=kinds(md), guid=md.guid,
                   continuous_states=md.numberOfContinuousStates, event_indicators=md.numberOfEventIndicators,
                   capabilities=caps, default_experiment=dexp, platforms=platforms, variables=variables,
                   quirks=fmu_quirks(md, Path(path), platforms))


def fmu_quirks(md, path: Path, platforms: list[str]) -> list[str]:
    """What an FMU declares that changes how it can be run, each with what ``cosim run`` does about it."""
    out: list[str] = []
    ks = kinds(md)
    fmi = int(md.fmiVersion.split(".")[0]) if md.fmiVersion[:1].isdigit() else 0
    if "SE" in ks and not ({"CS", "ME"} & set(ks)):
        out.append("only Scheduled Execution: `cosim run` refuses it (a plant needs Co-Simulation or Model "
                   "Exchange)")
    binaries, has_sources = _binary_dirs(path)
    try:
        import fmpy

        here = fmpy.platform if fmi == 2 else fmpy.platform_tuple
    except (ImportError, AttributeError):  # pragma: no cover - fmpy is a dependency
        here = None
    if here and binaries is not None and here not in binaries and not has_sources:
        out.append(f"no binary for this platform (binaries/{here}; the FMU has "
                   f"{', '.join(sorted(binaries)) or 'none'}): `cosim run` refuses it (export it for this platform "
                   "or as a source FMU)")
    idents = set()
    for k, it in (("CS", md.coSimulation), ("ME", md.modelExchange)):
        if it is None:
            continue
        ident = getattr(it, "modelIdentifier", None)
        if ident and path.suffix == ".fmu" and ident != path.stem and ident not in idents:
            idents.add(ident)
            out.append(f"{k}: modelIdentifier {ident!r} differs from the file name {path.name!r}: `cosim run` loads "
                       f"binaries/<platform>/{ident} (the file name does not matter)")
        if getattr(it, "needsExecutionTool", False):
            out.append(f"{k}: needsExecutionTool = true: the exporting tool must be installed (and licensed) "
                       "here; `cosim run` loads the FMU as usual and reports the FMU's own messages if "
                       "instantiation fails")
        if getattr(it, "canBeInstantiatedOnlyOncePerProcess", False):
            out.append(f"{k}: canBeInstantiatedOnlyOncePerProcess = true: `cosim run` refuses a second agent "
                       "with this FMU in one process (use --mode distributed, one agent per process)")
    cs = md.coSimulation
    if cs is not None:
        if not getattr(cs, "canHandleVariableCommunicationStepSize", True):
            out.append("CS: canHandleVariableCommunicationStepSize = false: `cosim run` steps it with the one "
                       "macro step h and refuses any change of h")
        fixed = getattr(cs, "fixedInternalStepSize", None)
        if fixed:
            out.append(f"CS: fixedInternalStepSize = {float(fixed):g} s: `cosim run` refuses a macro step h that "
                       f"is not a multiple of it (with h < {float(fixed):g} s the outputs would be stale between "
                       "internal steps); if the declaration is false, plant.internal_step = <the real step> "
                       "overrides it (with a warning in the log)")
    if (path.is_file() and _is_pythonfmu(path)):
        out.append("pythonfmu export: runs Python inside the loading process; `cosim run` in process refuses "
                   "FMUs of two pythonfmu versions side by side (they clash); --mode distributed runs each "
                   "in its own process")
    return out


def _binary_dirs(path: Path) -> tuple[set[str] | None, bool]:
    """The ``binaries/<platform>`` folders that hold a file, and whether there are ``sources/`` (None: not a zip)."""
    import zipfile

    try:
        with zipfile.ZipFile(path) as zf:
            names = zf.namelist()
    except (OSError, zipfile.BadZipFile):
        return None, False
    dirs = {n.split("/")[1] for n in names if n.startswith("binaries/") and len(n.split("/")) > 2 and n.split("/")[2]}
    return dirs, any(n.startswith("sources/") for n in names)


def _is_pythonfmu(path: Path) -> bool:
    import zipfile

    try:
        with zipfile.ZipFile(path) as zf:
            return "resources/slavemodule.txt" in zf.namelist()
    except (OSError, zipfile.BadZipFile):
        return False


def format_info(info: FMUInfo, all_variables: bool = False) -> str:
    """Human-readable interface (inputs, outputs, parameters; all variables with ``all_variables``)."""
    names = {"CS": "Co-Simulation", "ME": "Model Exchange", "SE": "Scheduled Execution"}
    lines = [
        f"FMU            {info.path}",
        f"FMI version    {info.fmi_version}",
        f"model          {info.model_name}",
        f"kinds          {', '.join(names[k] + f' ({k})' for k in info.kinds) or 'none'}",
        f"generated by   {info.generation_tool or '-'}",
        f"platforms      {', '.join(info.platforms) or '-'}",
        f"states         {info.continuous_states} continuous, {info.event_indicators} event indicators",
    ]
    for k, c in info.capabilities.items():
        flags = ", ".join(f"{a}={b}" for a, b in c.items() if a != "modelIdentifier")
        lines.append(f"{k:<15}{flags}")
    if info.default_experiment:
        lines.append("default exp.   " + ", ".join(f"{a}={b}" for a, b in info.default_experiment.items()))

    def table(title: str, vs: list[VariableInfo]) -> None:
        lines.append("")
        lines.append(f"{title} ({len(vs)})")
        if not vs:
            return
        w = max(12, *(len(v.name) for v in vs))
        lines.append(f"  {'name':<{w}}  {'type':<8} {'causality':<12} {'variability':<11} {'initial':<10} "
                     f"{'shape':<7} start")
        for v in vs:
            shape = "x".join(map(str, v.shape)) if v.shape else "-"
            if v.dimensions and any(not d.isdigit() for d in v.dimensions):
                shape = f"[{','.join(v.dimensions)}]={shape}"
            lines.append(f"  {v.name:<{w}}  {v.type:<8} {v.causality or '-':<12} {v.variability or '-':<11} "
                         f"{v.initial or '-':<10} {shape:<7} {v.start if v.start is not None else '-'}")

    if info.structural_parameters:
        lines.append("structural     " + ", ".join(f"{v.name} = {v.start}" for v in info.structural_parameters)
                     + " (set in Configuration Mode: scenario plant.structural = { ... })")
    table("inputs", info.inputs)
    table("outputs", info.outputs)
    table("parameters", info.parameters)
    if all_variables:
        rest = [v for v in info.variables if v.causality not in
                ("input", "output", "parameter", "structuralParameter", "calculatedParameter")]
        table("other variables", rest)
    if info.quirks:
        lines.append("")
        lines.append(f"quirks ({len(info.quirks)})")
        lines += [f"  - {q}" for q in info.quirks]
    return "\n".join(lines)
