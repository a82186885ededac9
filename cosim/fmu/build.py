"""Build the project's own FMUs: the linear state-space FMU (C, system compiler) and the vendor FMU (pythonfmu).

``build_linear_fmu(n, p, q, fmi)`` generates, for the dimensions asked for, a ``linear_ss_config.h`` (the
dimensions, the instantiation token and the value references) and the ``modelDescription.xml`` from one
layout (so they always agree), compiles ``fmus/linear_ss/fmi{2,3}_linear_ss.c`` with the system C compiler
(``cc``, or ``$CC``) against the FMI headers that FMPy ships (found at build time inside the installed
``fmpy`` package), and packs ``binaries/<platform>/linear_ss.<ext>`` plus the description into an ``.fmu``.

``build_linear_fmu(n, p, q, 3, arrays=True)`` (``cosim fmu build --fmi 3 --arrays``) is the structural
variant: the UInt64 structural parameters ``n``, ``m``, ``r`` (states, inputs, outputs, as in the
Modelica Association's StateSpace reference FMU) size the arrays ``A[n,n]``, ``B[n,m]``, ``C[r,n]``,
``D[r,m]``, ``x0[n]``, ``u[m]``, ``y[r]``, ``x[n]`` (``<Dimension valueReference=...>``); the importer sets
them in Configuration Mode (the build's (n, p, q) are their start values, each up to ``ARRAYS_CAP``).

Builds are cached by a hash of (sources, dimensions, FMI version, compiler identity, platform, this
builder's format version) and only rebuilt when one of these changes. The default cache directory is
``fmus/build/`` of the checkout (git-ignored); ``$COSIM_FMU_CACHE`` overrides it. Writes are atomic
(temporary file + rename), so concurrent builders of the same FMU do not corrupt each other.

The FMUs declare both Co-Simulation (exact zero-order-hold step, matrix exponential in the FMU) and
Model Exchange (derivatives, directional derivatives), so the Model-Exchange path of ``FMUPlant`` and
``linearize`` can be exercised without a third-party tool.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Literal
from xml.sax.saxutils import quoteattr

from cosim.errors import CosimError

BUILDER_VERSION = "3"  # bump when the generated description or the compile flags change
MODEL_IDENTIFIER = "linear_ss"
ARRAYS_CAP = 16  # largest n, m, r the structural (--arrays) variant accepts
_REPO = Path(__file__).resolve().parents[2]
LINEAR_SS_SOURCES = _REPO / "fmus" / "linear_ss"
VENDOR_SOURCES = _REPO / "fmus" / "vendor"


class FMUBuildError(CosimError, RuntimeError):
    """Building an FMU failed; the message names the step (compiler, pythonfmu, sources) and the fix."""


class CompilerNotFoundError(FMUBuildError):
    """No C compiler (``cc`` or ``$CC``) to build the project's linear FMU with."""


def _umask_mode(mode: int = 0o666) -> int:
    """``mode`` under the process umask: what ``open()`` would give a new file (mkstemp gives 0600)."""
    mask = os.umask(0)
    os.umask(mask)
    return mode & ~mask


# ---------------------------------------------------------------------------------------------------------
# locations


def default_cache_dir() -> Path:
    """``$COSIM_FMU_CACHE`` if set, else ``fmus/build`` of the checkout, else ``~/.cache/cosim/fmus``."""
    env = os.environ.get("COSIM_FMU_CACHE")
    if env:
        return Path(env)
    repo_build = _REPO / "fmus" / "build"
    try:
        repo_build.mkdir(parents=True, exist_ok=True)
        if os.access(repo_build, os.W_OK):
            return repo_build
    except OSError:
        pass
    return Path.home() / ".cache" / "cosim" / "fmus"


def fmi_headers_dir() -> Path:
    """The directory with fmi2Functions.h / fmi3Functions.h that the installed FMPy ships."""
    import fmpy

    root = Path(fmpy.__file__).resolve().parent
    for cand in [root / "c-code", *sorted(root.rglob("fmi2Functions.h"))]:
        d = cand if cand.is_dir() else cand.parent
        if (d / "fmi2Functions.h").is_file() and (d / "fmi3Functions.h").is_file():
            return d
    raise FMUBuildError("the FMI headers (fmi2Functions.h, fmi3Functions.h) were not found in the fmpy package "
                        f"at {root}")


def binary_platform(fmi: int) -> str:
    """``binaries/<dir>`` for this machine: FMI 2 names (linux64, darwin64, win64), FMI 3 platform tuples."""
    import fmpy

    return fmpy.platform if fmi == 2 else fmpy.platform_tuple


def _shared_ext() -> str:
    import fmpy

    return fmpy.sharedLibraryExtension


def _compiler() -> list[str]:
    cc = os.environ.get("CC", "cc")
    exe = shutil.which(cc.split()[0])
    if exe is None:
        raise CompilerNotFoundError(f"no C compiler: {cc!r} is not on PATH; the project's linear FMU is compiled "
                                    "on first use (install gcc or clang, or set $CC)")
    return cc.split()


def _compiler_identity(cc: list[str]) -> str:
    try:
        out = subprocess.run([*cc, "--version"], capture_output=True, text=True, timeout=30).stdout
    except (OSError, subprocess.SubprocessError) as e:  # pragma: no cover - depends on the machine
        raise FMUBuildError(f"cannot run the C compiler {cc[0]!r}: {e}") from e
    return out.splitlines()[0] if out else cc[0]


# ---------------------------------------------------------------------------------------------------------
# layout: one place that fixes the variables, so header and description agree


@dataclass(frozen=True)
class LinearLayout:
    """Variables of the linear FMU. FMI 2: scalar value references (= 1-based index in ModelVariables);
    FMI 3: one array variable each, value references 0 (time) .. 9."""

    n: int
    p: int
    q: int

    # FMI 2 scalar blocks, in ModelVariables order: (prefix, rows, cols)
    def blocks2(self) -> list[tuple[str, int, int]]:
        n, p, q = self.n, self.p, self.q
        return [("A", n, n), ("B", n, p), ("C", q, n), ("D", q, p), ("x0", n, 0), ("u", p, 0), ("y", q, 0),
                ("x", n, 0), ("der(x)", n, 0)]

    def vr2(self) -> dict[str, int]:
        """First value reference of each FMI 2 block (row-major) and ``END``."""
        out, vr = {}, 1
        for name, r, c in self.blocks2():
            out[name] = vr
            vr += r * (c or 1)
        out["END"] = vr
        return out

    VR3 = {"time": 0, "A": 1, "B": 2, "C": 3, "D": 4, "x0": 5, "u": 6, "y": 7, "x": 8, "der(x)": 9,
           "n": 10, "m": 11, "r": 12}
    # structural variant: which structural parameter sizes each dimension of a block
    DIMS3 = {"A": ("n", "n"), "B": ("n", "m"), "C": ("r", "n"), "D": ("r", "m"), "x0": ("n",), "u": ("m",),
             "y": ("r",), "x": ("n",), "der(x)": ("n",)}

    # the names a plant maps
    def names(self, fmi: int) -> dict[str, list[str]]:
        if fmi == 3:
            return {"inputs": ["u"], "outputs": ["y"], "states": ["x"]}
        return {
            "inputs": [f"u[{i + 1}]" for i in range(self.p)],
            "outputs": [f"y[{i + 1}]" for i in range(self.q)],
            "states": [f"x[{i + 1}]" for i in range(self.n)],
        }

    def parameter_names(self, fmi: int) -> dict[str, list[str]]:
        """Names of the A, B, C, D, x0 parameters, row-major (FMI 3: the array names)."""
        if fmi == 3:
            return {k: [k] for k in ("A", "B", "C", "D", "x0")}
        out: dict[str, list[str]] = {}
        for name, r, c in self.blocks2()[:5]:
            if c:
                out[name] = [f"{name}[{i + 1},{j + 1}]" for i in range(r) for j in range(c)]
            else:
                out[name] = [f"{name}[{i + 1}]" for i in range(r)]
        return out


def linear_fmu_names(n: int, p: int, q: int, fmi: int) -> dict[str, list[str]]:
    """Input, output and state variable names of the project's linear FMU (for plant mappings)."""
    return LinearLayout(n, p, q).names(fmi)


def _default_start(name: str, r: int, c: int) -> list[float]:
    if name == "C":
        return [1.0 if i == j else 0.0 for i in range(r) for j in range(c)]
    return [0.0] * (r * (c or 1))


def _config_header(lay: LinearLayout, token: str, arrays: bool = False) -> str:
    v2 = lay.vr2()
    key = {"A": "A", "B": "B", "C": "C", "D": "D", "x0": "X0", "u": "U", "y": "Y", "x": "X", "der(x)": "DX"}
    lines = [
        "/* generated by cosim/fmu/build.py -- do not edit */",
        "#ifndef LINEAR_SS_CONFIG_H",
        "#define LINEAR_SS_CONFIG_H",
        f"#define LSS_N {lay.n}",
        f"#define LSS_P {lay.p}",
        f"#define LSS_Q {lay.q}",
        f'#define LSS_TOKEN "{token}"',
        "/* FMI 2: first scalar value reference of each block (row-major) */",
    ]
    for name, k in key.items():
        lines.append(f"#define LSS_VR_{k} {v2[name]}u")
    lines.append(f"#define LSS_VR_END {v2['END']}u")
    lines.append("/* FMI 3: array value references */")
    lines.append(f"#define LSS3_VR_TIME {lay.VR3['time']}u")
    if arrays:
        lines.append("/* structural build: dimensions are the structural parameters n, m, r */")
        lines.append("#define LSS_STRUCTURAL 1")
        lines.append(f"#define LSS_CAP {ARRAYS_CAP}")
        for nm in ("n", "m", "r"):
            lines.append(f"#define LSS3_VR_S{nm.upper()} {lay.VR3[nm]}u")
    for name, k in key.items():
        lines.append(f"#define LSS3_VR_{k} {lay.VR3[name]}u")
    lines += ["#endif", ""]
    return "\n".join(lines)


def _fmt(v: float) -> str:
    return repr(float(v))


_DESCRIPTION = "x' = A x + B u, y = C x + D u (exact zero-order-hold step); built by cosim"


def _model_description2(lay: LinearLayout, token: str) -> str:
    caps = ('canNotUseMemoryManagementFunctions="true" canGetAndSetFMUstate="true" '
            'canSerializeFMUstate="true" providesDirectionalDerivative="true"')
    out = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<fmiModelDescription fmiVersion="2.0" modelName="{MODEL_IDENTIFIER}" guid="{token}" '
        f'description={quoteattr(_DESCRIPTION)} generationTool="cosim.fmu.build {BUILDER_VERSION}" '
        f'variableNamingConvention="structured" numberOfEventIndicators="0">',
        f'  <ModelExchange modelIdentifier="{MODEL_IDENTIFIER}" {caps}/>',
        f'  <CoSimulation modelIdentifier="{MODEL_IDENTIFIER}" canHandleVariableCommunicationStepSize="true" {caps}/>',
        "  <LogCategories>",
        '    <Category name="logStatusError" description="errors"/>',
        "  </LogCategories>",
        '  <DefaultExperiment startTime="0.0" stopTime="10.0" stepSize="0.001"/>',
        "  <ModelVariables>",
    ]
    index = 0
    idx: dict[str, list[int]] = {}
    for name, r, c in lay.blocks2():
        idx[name] = []
        elems = [(i, j) for i in range(r) for j in range(c)] if c else [(i, None) for i in range(r)]
        starts = _default_start(name, r, c)
        for k, (i, j) in enumerate(elems):
            index += 1
            idx[name].append(index)
            if name == "der(x)":
                vname = f"der(x[{i + 1}])"
            elif j is None:
                vname = f"{name}[{i + 1}]"
            else:
                vname = f"{name}[{i + 1},{j + 1}]"
            if name in ("A", "B", "C", "D", "x0"):
                attrs = 'causality="parameter" variability="fixed" initial="exact"'
                real = f'<Real start="{_fmt(starts[k])}"/>'
            elif name == "u":
                attrs = 'causality="input" variability="continuous"'
                real = '<Real start="0.0"/>'
            elif name == "y":
                attrs = 'causality="output" variability="continuous" initial="calculated"'
                real = "<Real/>"
            elif name == "x":
                attrs = 'causality="local" variability="continuous" initial="calculated"'
                real = "<Real/>"
            else:
                attrs = 'causality="local" variability="continuous" initial="calculated"'
                real = f'<Real derivative="{idx["x"][i]}"/>'
            out.append(f'    <ScalarVariable name="{vname}" valueReference="{index}" {attrs}>{real}</ScalarVariable>')
    out.append("  </ModelVariables>")
    out.append("  <ModelStructure>")
    out.append("    <Outputs>")
    out += [f'      <Unknown index="{i}"/>' for i in idx["y"]]
    out.append("    </Outputs>")
    out.append("    <Derivatives>")
    out += [f'      <Unknown index="{i}"/>' for i in idx["der(x)"]]
    out.append("    </Derivatives>")
    out.append("    <InitialUnknowns>")
    out += [f'      <Unknown index="{i}"/>' for i in sorted(idx["y"] + idx["x"] + idx["der(x)"])]
    out.append("    </InitialUnknowns>")
    out.append("  </ModelStructure>")
    out.append("</fmiModelDescription>")
    assert index + 1 == lay.vr2()["END"]
    return "\n".join(out) + "\n"


def _model_description3(lay: LinearLayout, token: str, arrays: bool = False) -> str:
    caps = 'canGetAndSetFMUState="true" canSerializeFMUState="true" providesDirectionalDerivatives="true"'
    vr = lay.VR3
    out = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<fmiModelDescription fmiVersion="3.0" modelName="{MODEL_IDENTIFIER}" instantiationToken="{token}" '
        f'description={quoteattr(_DESCRIPTION)} generationTool="cosim.fmu.build {BUILDER_VERSION}" '
        f'variableNamingConvention="structured">',
        f'  <ModelExchange modelIdentifier="{MODEL_IDENTIFIER}" {caps}/>',
        f'  <CoSimulation modelIdentifier="{MODEL_IDENTIFIER}" canHandleVariableCommunicationStepSize="true" '
        f'hasEventMode="true" {caps}/>',
        "  <LogCategories>",
        '    <Category name="logStatusError" description="errors"/>',
        "  </LogCategories>",
        '  <DefaultExperiment startTime="0.0" stopTime="10.0" stepSize="0.001"/>',
        "  <ModelVariables>",
        f'    <Float64 name="time" valueReference="{vr["time"]}" causality="independent" variability="continuous"/>',
    ]

    def dims(*ds: int) -> str:
        return "".join(f'<Dimension start="{d}"/>' for d in ds)

    if arrays:
        for nm, val, what in (("n", lay.n, "number of states"), ("m", lay.p, "number of inputs"),
                              ("r", lay.q, "number of outputs")):
            out.append(f'    <UInt64 name="{nm}" valueReference="{vr[nm]}" causality="structuralParameter" '
                       f'variability="fixed" start="{val}" description="{what}"/>')
    block_name = ""

    def dims_of(name: str, *ds: int) -> str:
        if not arrays:
            return dims(*ds)
        return "".join(f'<Dimension valueReference="{vr[s]}"/>' for s in lay.DIMS3[block_name])

    for name, r, c in lay.blocks2():
        block_name = name
        shape = (r, c) if c else (r,)
        if name in ("A", "B", "C", "D", "x0"):
            start = " ".join(_fmt(v) for v in _default_start(name, r, c))
            out.append(f'    <Float64 name="{name}" valueReference="{vr[name]}" causality="parameter" '
                       f'variability="fixed" start="{start}">{dims_of(name, *shape)}</Float64>')
        elif name == "u":
            start = " ".join("0.0" for _ in range(r))
            out.append(f'    <Float64 name="u" valueReference="{vr["u"]}" causality="input" '
                       f'variability="continuous" start="{start}">{dims_of(name, *shape)}</Float64>')
        elif name == "y":
            out.append(f'    <Float64 name="y" valueReference="{vr["y"]}" causality="output" '
                       f'variability="continuous" initial="calculated">{dims_of(name, *shape)}</Float64>')
        elif name == "x":
            out.append(f'    <Float64 name="x" valueReference="{vr["x"]}" causality="local" '
                       f'variability="continuous" initial="calculated">{dims_of(name, *shape)}</Float64>')
        else:
            out.append(f'    <Float64 name="der(x)" valueReference="{vr["der(x)"]}" causality="local" '
                       f'variability="continuous" initial="calculated" derivative="{vr["x"]}">'
                       f'{dims_of(name, *shape)}</Float64>')
    out += [
        "  </ModelVariables>",
        "  <ModelStructure>",
        f'    <Output valueReference="{vr["y"]}"/>',
        f'    <ContinuousStateDerivative valueReference="{vr["der(x)"]}"/>',
        f'    <InitialUnknown valueReference="{vr["y"]}"/>',
        f'    <InitialUnknown valueReference="{vr["x"]}"/>',
        f'    <InitialUnknown valueReference="{vr["der(x)"]}"/>',
        "  </ModelStructure>",
        "</fmiModelDescription>",
    ]
    return "\n".join(out) + "\n"


# ---------------------------------------------------------------------------------------------------------
# build


def _sources(fmi: int) -> list[Path]:
    src = [LINEAR_SS_SOURCES / "linear_ss_core.h", LINEAR_SS_SOURCES / f"fmi{fmi}_linear_ss.c"]
    missing = [str(p) for p in src if not p.is_file()]
    if missing:
        raise FMUBuildError(f"linear_ss sources missing: {', '.join(missing)} (expected in fmus/linear_ss/)")
    return src


def linear_build_key(n: int, p: int, q: int, fmi: int) -> str:
    """Hash of everything the binary and the description depend on."""
    h = hashlib.sha256()
    for path in _sources(fmi):
        h.update(path.name.encode())
        h.update(path.read_bytes())
    hdr = fmi_headers_dir()
    for name in (f"fmi{fmi}Functions.h", f"fmi{fmi}FunctionTypes.h",
                 "fmi2TypesPlatform.h" if fmi == 2 else "fmi3PlatformTypes.h"):
        h.update((hdr / name).read_bytes())
    cc = _compiler()
    parts = [BUILDER_VERSION, str(n), str(p), str(q), str(fmi), " ".join(cc), _compiler_identity(cc),
             binary_platform(fmi), sys.platform]
    h.update("\0".join(parts).encode())
    return h.hexdigest()


def _token(key: str) -> str:
    k = key[:32]
    return "{" + f"{k[:8]}-{k[8:12]}-{k[12:16]}-{k[16:20]}-{k[20:32]}" + "}"


_KEY_FILE = "resources/cosim_build_key.txt"


def _fmu_key(path: Path) -> str | None:
    try:
        with zipfile.ZipFile(path) as zf:
            return zf.read(_KEY_FILE).decode().strip()
    except (OSError, KeyError, zipfile.BadZipFile):
        return None


def _compile(sources_c: Path, gen_dir: Path, out_lib: Path) -> None:
    cc = _compiler()
    if sys.platform.startswith("win"):  # pragma: no cover
        raise FMUBuildError("building the linear FMU on Windows is not supported (use a Linux or macOS host)")
    shared = ["-dynamiclib"] if sys.platform == "darwin" else ["-shared"]
    cmd = [*cc, *shared, "-fPIC", "-O2", "-std=c99", "-Wall", "-Wextra", "-fvisibility=hidden",
           "-I", str(gen_dir), "-I", str(LINEAR_SS_SOURCES), "-I", str(fmi_headers_dir()),
           "-o", str(out_lib), str(sources_c), "-lm"]
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        raise FMUBuildError(f"compiling {sources_c.name} failed (exit {res.returncode}):\n{res.stderr.strip()}\n"
                            f"command: {' '.join(cmd)}")


def build_linear_fmu(n: int, p: int, q: int, fmi: Literal[2, 3] = 2, out: Path | None = None,
                     *, force: bool = False, arrays: bool = False) -> Path:
    """Build (or reuse from the cache) the linear state-space FMU for n states, p inputs and q outputs.

    Parameters
    ----------
    n, p, q : dimensions (each >= 1).
    fmi : 2 or 3.
    out : where to put the .fmu; default ``<cache>/linear_ss_n{n}p{p}q{q}_fmi{fmi}_<hash>.fmu``. An
        existing ``out`` built from the same inputs (key stored in the FMU) is reused.
    force : rebuild even when a matching FMU exists.
    arrays : FMI 3 only: the structural variant (module docstring); (n, p, q) are the start values of the
        structural parameters n, m, r.

    Returns the path of the .fmu. Raises ``FMUBuildError`` (naming the compiler command and its output) on
    failure and ``ValueError`` for bad dimensions.
    """
    for k, v in (("n", n), ("p", p), ("q", q)):
        if not isinstance(v, int) or isinstance(v, bool) or v < 1:
            raise ValueError(f"build_linear_fmu: {k} must be an integer >= 1, got {v!r}")
    if fmi not in (2, 3):
        raise ValueError(f"build_linear_fmu: fmi must be 2 or 3, got {fmi!r}")
    if arrays and fmi != 3:
        raise ValueError("build_linear_fmu: arrays (structural parameters) need fmi = 3")
    if arrays and max(n, p, q) > ARRAYS_CAP:
        raise ValueError(f"build_linear_fmu: the arrays variant takes n, p, q up to {ARRAYS_CAP}")
    key = linear_build_key(n, p, q, fmi) + ("-arrays" if arrays else "")
    if out is None:
        cache = default_cache_dir()
        cache.mkdir(parents=True, exist_ok=True)
        tag = "_arrays" if arrays else ""
        out = cache / f"linear_ss{tag}_n{n}p{p}q{q}_fmi{fmi}_{key[:12]}.fmu"
    out = Path(out)
    if not force and out.is_file() and _fmu_key(out) == key:
        return out
    out.parent.mkdir(parents=True, exist_ok=True)

    lay = LinearLayout(n, p, q)
    token = _token(key)
    # a first run stops here for a few seconds: say why (once per build; later runs use the cache)
    print(f"cosim: compiling the linear FMU (n={n}, p={p}, q={q}, FMI {fmi}) with {' '.join(_compiler())} "
          f"into {out}", file=sys.stderr, flush=True)
    with tempfile.TemporaryDirectory(prefix="cosim_fmu_build_") as tmp:
        tmpd = Path(tmp)
        (tmpd / "linear_ss_config.h").write_text(_config_header(lay, token, arrays))
        lib = tmpd / (MODEL_IDENTIFIER + _shared_ext())
        _compile(LINEAR_SS_SOURCES / f"fmi{fmi}_linear_ss.c", tmpd, lib)
        md = _model_description2(lay, token) if fmi == 2 else _model_description3(lay, token, arrays)
        fd, part = tempfile.mkstemp(prefix=out.name + ".", suffix=".part", dir=out.parent)
        os.close(fd)
        try:
            with zipfile.ZipFile(part, "w", compression=zipfile.ZIP_DEFLATED) as zf:
                zf.writestr("modelDescription.xml", md)
                zf.write(lib, f"binaries/{binary_platform(fmi)}/{lib.name}")
                zf.writestr(_KEY_FILE, key + "\n")
                # the sources this binary was built from, for traceability (not a source FMU: no buildDescription)
                zf.writestr("documentation/linear_ss_config.h", (tmpd / "linear_ss_config.h").read_text())
                for src in _sources(fmi):
                    zf.write(src, f"documentation/{src.name}")
            os.chmod(part, _umask_mode())
            os.replace(part, out)
        finally:
            if os.path.exists(part):
                os.unlink(part)
    return out


# ---------------------------------------------------------------------------------------------------------
# vendor FMU (third-party exporter: pythonfmu)

VENDOR_SCRIPT = VENDOR_SOURCES / "vendor_plant.py"


def build_vendor_fmu(script: Path | None = None, out: Path | None = None, *, force: bool = False) -> Path:
    """Build (cached) a Co-Simulation FMU from a pythonfmu model script (default ``fmus/vendor/vendor_plant.py``).

    Equivalent to ``python -m pythonfmu build -f fmus/vendor/vendor_plant.py -d <dir>``; cached by a hash
    of the script and the pythonfmu version. The FMU needs the host's Python at run time (pythonfmu
    embeds the interpreter it finds in the loading process), so it works inside ``FMUPlant``.
    """
    try:
        import pythonfmu
        from pythonfmu.builder import FmuBuilder
    except ImportError as e:
        raise FMUBuildError("the vendor FMU needs pythonfmu: pip install 'cosim[vendor]' (or pythonfmu)") from e
    script = Path(script) if script is not None else VENDOR_SCRIPT
    if not script.is_file():
        raise FMUBuildError(f"pythonfmu model script not found: {script}")
    h = hashlib.sha256()
    h.update(script.read_bytes())
    h.update(f"pythonfmu {pythonfmu.__version__} {BUILDER_VERSION} {sys.version_info[:2]}".encode())
    key = h.hexdigest()
    if out is None:
        cache = default_cache_dir()
        cache.mkdir(parents=True, exist_ok=True)
        out = cache / f"{script.stem}_{key[:12]}.fmu"
    out = Path(out)
    if not force and out.is_file() and _fmu_key(out) == key:
        return out
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="cosim_vendor_build_") as tmp:
        # build from a private copy so the source tree gets no __pycache__ and sys.modules no stale module
        src = Path(tmp) / "src" / script.name
        src.parent.mkdir()
        shutil.copy2(script, src)
        try:
            built = Path(FmuBuilder.build_FMU(src, dest=Path(tmp) / "out"))
        except Exception as e:  # pythonfmu raises plain exceptions
            raise FMUBuildError(f"pythonfmu could not build {script}: {type(e).__name__}: {e}") from e
        finally:
            sys.modules.pop(src.stem, None)
            if str(src.parent) in sys.path:
                sys.path.remove(str(src.parent))
        fd, part = tempfile.mkstemp(prefix=out.name + ".", suffix=".part", dir=out.parent)
        os.close(fd)
        try:
            shutil.copyfile(built, part)
            with zipfile.ZipFile(part, "a") as zf:
                zf.writestr(_KEY_FILE, key + "\n")
            os.chmod(part, _umask_mode())
            os.replace(part, out)
        finally:
            if os.path.exists(part):
                os.unlink(part)
    return out
