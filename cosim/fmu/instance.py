"""One instance of one FMU (FMI 2.0 / 3.0; Co-Simulation or Model Exchange) -- the FMI choke point.

``FMUInstance`` owns everything FMPy gives us at the lowest level (the loaded shared library and its raw
ctypes functions) and adds what we need to trust FMUs from other tools:

* **own copy per owner.** Each instance extracts the FMU into its own temporary directory and loads that
  copy of the shared library. The dynamic loader identifies a library by its file (device, inode), so two
  agents that use the same ``.fmu`` get two independent libraries: an FMU that keeps global state per
  loaded library cannot leak state between agents. FMUs that run Python (pythonfmu) share the host
  interpreter; their model module is re-imported per instance (removed from ``sys.modules`` first), so
  module globals are per agent too.
* **one choke point.** Every FMI function is called through ``call(fname, *args)``, which checks the
  status and raises ``PlantError`` naming the owner (the agent), the FMI function, the status and the
  FMU's last log messages. ``fmi*Instantiate`` returning NULL is reported the same way.
* **names, not value references.** Variables are resolved by name through the model description
  (``cosim.fmu.info.find_variable``); value references are taken from the resolved variable, with its
  own type, so reused/aliased value references are harmless.
* **what we cannot do is refused:** FMI 1.0, Scheduled-Execution-only FMUs, a missing binary for this
  platform, an interface the FMU does not declare.

The instance lifecycle: construct (extract, load, instantiate) -> ``initialize(values)`` (values set
before initialisation, then enter/exit initialisation, for ME the initial event iteration and continuous
time mode) -> use -> ``reset()`` (FMI reset, or re-instantiation if the FMU cannot reset) -> ``free()``.
After an error the instance is broken: only ``free()`` may follow.
"""

from __future__ import annotations

import atexit
import ctypes
import logging
import os
import shutil
import sys
import tempfile
from collections import deque
from collections.abc import Mapping
from ctypes import POINTER, byref, c_bool, c_char_p, c_double, c_int, c_uint, c_void_p
from pathlib import Path
from typing import Any, Literal

from cosim.errors import PlantError
from cosim.fmu.info import FMUReadError, element_count, find_variable, flatten, kinds, read_md

log = logging.getLogger("cosim.fmu")

_LABELS = ["OK", "Warning", "Discard", "Error", "Fatal", "Pending"]
OK, WARNING, DISCARD, ERROR, FATAL, PENDING = range(6)

Interface = Literal["auto", "cs", "me"]

MAX_EVENT_ITERATIONS = 100  # calls of fmi*NewDiscreteStates / UpdateDiscreteStates per event


def status_label(st: int) -> str:
    return _LABELS[st] if 0 <= st < len(_LABELS) else f"illegal status {st}"


# pythonfmu's export library (pythonfmu 0.6.x-0.7.0, the binary inside every FMU it builds) keeps the
# interpreter bridge in a namespace-scope ``std::shared_ptr<PyState>`` and releases it twice when the
# process exits: once by the C++ static destructor (run by exit()'s atexit handlers), then again by its
# ``__attribute__((destructor)) onLibraryUnload`` (run later by the dynamic loader), which assigns nullptr
# to the already destroyed shared_ptr and so decrements a counter inside the freed control block. That
# write into freed heap memory corrupts malloc's free lists, and the next allocation aborts
# ("corrupted double-linked list"; seen when the Zenoh runtime allocates in its own exit-time destructor).
# The library exports the function its destructor calls, ``finalizePythonInterpreter`` (pyState = nullptr):
# calling it while the process is alive releases the pointer once, so both exit-time releases see null.
_PYTHONFMU_LIBRARIES: list[ctypes.CDLL] = []


def release_pythonfmu_state(dll: ctypes.CDLL) -> None:
    """Release a pythonfmu export library's global interpreter state now (instances keep their own
    reference); a library without ``finalizePythonInterpreter`` is left alone. Idempotent."""
    fn = getattr(dll, "finalizePythonInterpreter", None)
    if fn is not None:
        fn.restype = None
        fn.argtypes = []
        fn()


def _release_all_pythonfmu_state() -> None:
    for dll in _PYTHONFMU_LIBRARIES:
        release_pythonfmu_state(dll)


atexit.register(_release_all_pythonfmu_state)  # instances never freed: still release before exit


def choose_kind(md, interface: Interface, owner: str) -> str:
    """``"CS"`` or ``"ME"`` for the requested interface, or PlantError saying why the FMU cannot be used."""
    ks = kinds(md)
    if md.fmiVersion == "1.0":
        raise PlantError(f"agent {owner!r}: FMI 1.0 FMUs are not supported (need FMI 2.0 or 3.0)")
    if interface == "cs":
        if "CS" not in ks:
            raise PlantError(f"agent {owner!r}: interface = 'cs' but the FMU declares no Co-Simulation "
                             f"interface (it has: {', '.join(ks) or 'none'})")
        return "CS"
    if interface == "me":
        if "ME" not in ks:
            raise PlantError(f"agent {owner!r}: interface = 'me' but the FMU declares no Model Exchange "
                             f"interface (it has: {', '.join(ks) or 'none'})")
        return "ME"
    if "CS" in ks:
        return "CS"
    if "ME" in ks:
        return "ME"
    if "SE" in ks:
        raise PlantError(f"agent {owner!r}: the FMU supports only Scheduled Execution, which cosim cannot "
                         "drive (a plant needs Co-Simulation or Model Exchange)")
    raise PlantError(f"agent {owner!r}: the FMU declares neither Co-Simulation nor Model Exchange")


_EXTRACT_PREFIX = "cosim_fmu_"  # + <pid>_<owner>_: the extraction folder of one instance
_SWEPT: set[str] = set()


def sweep_stale_extractions(work_dir: str | Path | None = None) -> list[Path]:
    """Remove the extraction folders of processes that are gone (a native crash in an FMU kills the process
    before ``free()`` can delete its copy): ``cosim_fmu_<pid>_*`` in ``work_dir`` (default: the system
    temp dir) whose pid no longer runs. Once per folder and process; returns what was removed."""
    import re

    where = Path(work_dir) if work_dir is not None else Path(tempfile.gettempdir())
    if str(where) in _SWEPT:
        return []
    _SWEPT.add(str(where))
    removed = []
    try:
        entries = list(where.iterdir())
    except OSError:
        return []
    for p in entries:
        m = re.match(rf"{_EXTRACT_PREFIX}(\d+)_", p.name)
        if m is None or not p.is_dir() or int(m.group(1)) == os.getpid():
            continue
        try:
            os.kill(int(m.group(1)), 0)
            continue  # still running (or another user's): not ours to remove
        except ProcessLookupError:
            pass
        except OSError:
            continue
        shutil.rmtree(p, ignore_errors=True)
        removed.append(p)
    return removed


_ONCE_PER_PROCESS: dict[str, str] = {}  # guid -> owner, for canBeInstantiatedOnlyOncePerProcess FMUs
# exporter runtime of the Python FMUs loaded in this process: package -> (version, first owner); kept for
# the life of the process (a Python FMU's module is never unloaded)
_PYTHON_RUNTIMES: dict[str, tuple[str, str]] = {}


class FMUInstance:
    """One FMU instance with its own extracted copy. See the module docstring."""

    def __init__(self, path: str | Path, owner: str, interface: Interface = "auto",
                 work_dir: str | Path | None = None, md=None, event_mode: bool = False) -> None:
        self.owner = str(owner)
        self.event_mode = bool(event_mode)  # FMI 3 CS: instantiate with eventModeUsed (Event Mode after init)
        # every event iteration is bounded (some exporters never clear newDiscreteStatesNeeded)
        self.max_event_iterations = MAX_EVENT_ITERATIONS
        self.proceed_on_event_limit = False
        self.notes: list[str] = []  # warnings for the run's result and log (the proceed option)
        self.path = Path(path)
        self.c: int | None = None
        self.broken: str | None = None
        self.initialized = False
        self.messages: deque[str] = deque(maxlen=50)
        self._dir: Path | None = None
        self._lib: Any = None  # FMPy's FMU2Slave/FMU2Model/FMU3Slave/FMU3Model once loaded
        self._fatal = False
        self._once_key: str | None = None
        try:
            self.md = md if md is not None else read_md(self.path)
        except FMUReadError as e:
            raise PlantError(f"agent {self.owner!r}: {e}") from None
        self.fmi = int(self.md.fmiVersion.split(".")[0])
        self.kind = choose_kind(self.md, interface, self.owner)
        self.it = self.md.coSimulation if self.kind == "CS" else self.md.modelExchange
        if getattr(self.it, "canBeInstantiatedOnlyOncePerProcess", False):
            key = str(self.md.guid)
            other = _ONCE_PER_PROCESS.get(key)
            if other is not None:
                raise PlantError(f"agent {self.owner!r}: the FMU {self.path.name} can be instantiated only once "
                                 f"per process and agent {other!r} already uses it; run these agents in separate "
                                 "processes (distributed runtime) or use another FMU")
            _ONCE_PER_PROCESS[key] = self.owner
            self._once_key = key
        try:
            self._load(work_dir)
            self._instantiate()
        except BaseException:
            self.free()
            raise

    # ---- loading ----------------------------------------------------------------------------------------

    def _load(self, work_dir: str | Path | None) -> None:
        import fmpy
        from fmpy import fmi2, fmi3

        safe = "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in self.owner)[:40]
        if work_dir is not None:
            Path(work_dir).mkdir(parents=True, exist_ok=True)
        sweep_stale_extractions(work_dir)
        folder = self._dir = Path(tempfile.mkdtemp(prefix=f"{_EXTRACT_PREFIX}{os.getpid()}_{safe}_", dir=work_dir))
        try:
            fmpy.extract(str(self.path), str(folder))
        except Exception as e:  # noqa: BLE001 - any failure to unpack is this FMU's, named with its cause
            raise PlantError(f"agent {self.owner!r}: cannot extract {self.path}: {type(e).__name__}: {e}") from None
        ident = self.it.modelIdentifier
        plat = fmpy.platform if self.fmi == 2 else fmpy.platform_tuple
        lib = folder / "binaries" / plat / (ident + fmpy.sharedLibraryExtension)
        if not lib.is_file():
            have = sorted(p.name for p in (folder / "binaries").glob("*")) if (folder / "binaries").is_dir() else []
            raise PlantError(f"agent {self.owner!r}: the FMU {self.path.name} has no binary for this platform "
                             f"(binaries/{plat}/{lib.name}); it has: {', '.join(have) or 'no binaries'}")
        cls = {(2, "CS"): fmi2.FMU2Slave, (2, "ME"): fmi2.FMU2Model,
               (3, "CS"): fmi3.FMU3Slave, (3, "ME"): fmi3.FMU3Model}[(self.fmi, self.kind)]
        self._python_fmu = (folder / "resources" / "slavemodule.txt").is_file()
        runtime = self._python_runtime() if self._python_fmu else None
        if runtime is not None:
            self._check_python_runtime(*runtime)
        cwd = os.getcwd()
        try:
            self._lib = cls(guid=self.md.guid, unzipDirectory=str(folder), modelIdentifier=ident,
                            instanceName=self.owner)
        except AttributeError as e:  # a required FMI function is not exported
            raise PlantError(f"agent {self.owner!r}: the FMU's binary lacks an FMI {self.fmi} function: {e}") from None
        except Exception as e:  # noqa: BLE001 - FMPy's loader raises what ctypes and dlopen raise: named here
            raise PlantError(f"agent {self.owner!r}: cannot load the FMU's binary {lib.name}: {e}") from None
        finally:
            os.chdir(cwd)  # FMPy changes into the binaries folder and does not come back when loading fails
        self.fn: dict[str, Any] = self._lib._functions
        if self._python_fmu:
            _PYTHONFMU_LIBRARIES.append(self._lib.dll)
        if runtime is not None:
            _PYTHON_RUNTIMES.setdefault(runtime[0], (runtime[1], self.owner))

    def _extracted(self) -> Path:
        """The folder of this instance's extracted copy (PlantError once the instance is freed)."""
        if self._dir is None:
            raise PlantError(f"agent {self.owner!r}: the FMU instance was freed (its extracted copy is gone)")
        return self._dir

    def _python_runtime(self) -> tuple[str, str] | None:
        """(package, version) of the exporter runtime a Python FMU ships in resources/ (pythonfmu, pythonfmu3)."""
        import re

        for pkg in ("pythonfmu", "pythonfmu3"):
            vfile = self._extracted() / "resources" / pkg / "_version.py"
            if vfile.is_file():
                m = re.search(r"__version__\s*=\s*['\"]([^'\"]+)['\"]", vfile.read_text(errors="replace"))
                return pkg, (m.group(1) if m else "unknown")
        return None

    def _check_python_runtime(self, pkg: str, version: str) -> None:
        """Python FMUs import their exporter's runtime package by name into the one interpreter of the
        process: two versions of it cannot coexist (the first one imported serves both, and breaks the
        other). Refuse the second version, naming both and the fix."""
        have = _PYTHON_RUNTIMES.get(pkg)
        if have is None:
            mod = sys.modules.get(pkg)
            loaded = getattr(mod, "__version__", None) if mod is not None else None
            if loaded is not None:
                have = (str(loaded), f"this process (the installed {pkg} package)")
        if have is not None and have[0] != version:
            owner = have[1] if " " in have[1] else f"agent {have[1]!r}'s FMU"
            raise PlantError(f"agent {self.owner!r}: the FMU {self.path.name} was exported by {pkg} {version}, but "
                             f"{pkg} {have[0]} is already loaded by {owner}: Python FMUs of different {pkg} "
                             f"versions break each other in one process. Run them in separate processes: "
                             f"--mode distributed (with group_size = 1) or plant.isolate = true for this agent "
                             f"(or re-export the FMUs with one {pkg} version)")

    def _log_message(self, status: int, category: bytes | None, message: bytes | None) -> None:
        msg = (message or b"").decode("utf-8", "replace")
        cat = (category or b"").decode("utf-8", "replace")
        text = f"[{status_label(status)}] {cat + ': ' if cat else ''}{msg}"
        self.messages.append(text)
        (log.warning if status >= WARNING else log.debug)("agent %r FMU: %s", self.owner, text)

    def _instantiate(self) -> None:
        from fmpy import calloc, free

        name = self.owner.encode()
        guid = str(self.md.guid).encode()
        if self._python_fmu:
            # the host interpreter is shared: give this instance a fresh import of the model module
            modname = (self._extracted() / "resources" / "slavemodule.txt").read_text().strip()
            sys.modules.pop(modname, None)
        if self.fmi == 2:
            from fmpy.fmi2 import (
                fmi2CallbackAllocateMemoryTYPE,
                fmi2CallbackFreeMemoryTYPE,
                fmi2CallbackFunctions,
                fmi2CallbackLoggerTYPE,
            )

            def logger(env, inst, status, category, message):  # noqa: ARG001 - ctypes signature
                self._log_message(status, category, message)

            cb = fmi2CallbackFunctions()
            cb.logger = fmi2CallbackLoggerTYPE(logger)
            cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
            cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
            try:
                from fmpy.logging import addLoggerProxy

                addLoggerProxy(byref(cb))
            except (ImportError, OSError, AttributeError) as e:  # pragma: no cover - the proxy only formats
                log.debug("FMPy's logger proxy is not available (%s): messages unformatted", e)  # printf-style
            self._callbacks = cb
            uri = (self._extracted() / "resources").as_uri().encode()
            kind = 1 if self.kind == "CS" else 0
            # loggingOn until initialisation is done: many FMUs (pythonfmu among them) say why they fail
            # only with logging on; quiet_after_init() turns it off for stepping
            self.c = self._instantiate_call("fmi2Instantiate", name, kind, guid, uri, byref(cb), 0, 1)
        else:
            from fmpy.fmi3 import fmi3IntermediateUpdateCallback, fmi3LogMessageCallback

            def log3(env, status, category, message):  # noqa: ARG001
                self._log_message(status, category, message)

            self._log3 = fmi3LogMessageCallback(log3)
            res = (str(self._extracted() / "resources") + "/").encode()
            if self.kind == "CS":
                self._iu = fmi3IntermediateUpdateCallback()
                self._req = (c_uint * 0)()
                self.c = self._instantiate_call("fmi3InstantiateCoSimulation", name, guid, res, c_bool(False),
                                                c_bool(True), c_bool(self.event_mode), c_bool(False), self._req, 0,
                                                None, self._log3, self._iu)
            else:
                self.c = self._instantiate_call("fmi3InstantiateModelExchange", name, guid, res, c_bool(False),
                                                c_bool(True), None, self._log3)

    def _instantiate_call(self, fname: str, *args) -> int:
        before = len(self.messages)
        try:
            c = self.fn[fname](*args)
        except Exception as e:  # noqa: BLE001 - whatever the binding raises is this FMI call's failure, named
            raise PlantError(f"agent {self.owner!r}: {fname} raised {type(e).__name__}: {e}", agent=self.owner,
                             function=fname) from None
        if not c:
            raise PlantError(f"agent {self.owner!r}: {fname} failed (returned NULL){self._fmu_says(before)}",
                             agent=self.owner, function=fname, status="NULL")
        return c

    # ---- the choke point --------------------------------------------------------------------------------

    def _fmu_says(self, before: int) -> str:
        new = list(self.messages)[before:] if len(self.messages) > before else list(self.messages)[-3:]
        new = new[-3:]
        return f"; the FMU says: {' | '.join(new)}" if new else ""

    def call(self, fname: str, *args, allow_discard: bool = False, even_if_broken: bool = False) -> int:
        """Call FMI function ``fname``; return its status, raise PlantError for Error/Fatal/Pending (and
        Discard unless ``allow_discard``). Functions without a status (fmi*FreeInstance) return 0."""
        if self.broken is not None and not even_if_broken:
            raise PlantError(f"agent {self.owner!r}: {fname} called on a broken FMU instance ({self.broken})")
        before = len(self.messages)
        try:
            st = self.fn[fname](*args)
        except KeyError:
            raise PlantError(f"agent {self.owner!r}: the FMU does not export {fname}", agent=self.owner,
                             function=fname) from None
        except Exception as e:  # noqa: BLE001 - whatever the binding raises is this FMI call's failure, named
            self.broken = f"{fname} raised {type(e).__name__}"
            raise PlantError(f"agent {self.owner!r}: {fname} raised {type(e).__name__}: {e}", agent=self.owner,
                             function=fname) from None
        if st is None or st <= WARNING or (st == DISCARD and allow_discard):
            return st or 0
        self.fail(fname, st, before)
        return st  # pragma: no cover

    def fail(self, fname: str, st: int, before: int | None = None, detail: str = "") -> None:
        """Mark the instance broken and raise the PlantError for ``fname`` returning ``st``."""
        if st == FATAL:
            self._fatal = True
        self.broken = f"{fname} returned {status_label(st)}"
        says = self._fmu_says(before if before is not None else len(self.messages))
        raise PlantError(f"agent {self.owner!r}: {fname} returned {status_label(st)} (status {st})"
                         f"{': ' + detail if detail else ''}{says}", agent=self.owner, function=fname,
                         status=status_label(st))

    # ---- typed access by name ---------------------------------------------------------------------------

    def var(self, name: str):
        v = find_variable(self.md, name)
        if v is None:
            from cosim.fmu.info import missing_message

            raise PlantError(f"agent {self.owner!r}: {missing_message('variable', name, self.md)}")
        return v

    def _setter(self, vtype: str) -> tuple[str, Any]:
        if self.fmi == 2:
            return {"Real": ("fmi2SetReal", c_double), "Integer": ("fmi2SetInteger", c_int),
                    "Enumeration": ("fmi2SetInteger", c_int), "Boolean": ("fmi2SetBoolean", c_int),
                    "String": ("fmi2SetString", c_char_p)}[vtype]
        t3 = {"Float64": c_double, "Float32": ctypes.c_float, "Int8": ctypes.c_int8, "UInt8": ctypes.c_uint8,
              "Int16": ctypes.c_int16, "UInt16": ctypes.c_uint16, "Int32": ctypes.c_int32,
              "UInt32": ctypes.c_uint32, "Int64": ctypes.c_int64, "UInt64": ctypes.c_uint64,
              "Boolean": c_bool, "String": c_char_p, "Enumeration": ctypes.c_int64}
        return ("fmi3SetInt64" if vtype == "Enumeration" else f"fmi3Set{vtype}"), t3[vtype]

    def set_value(self, name: str, value: Any) -> None:
        """Set a variable (scalar, or a whole FMI 3 array given flat or nested) by name, with its own type."""
        v = self.var(name)
        vals = flatten(value)
        n = element_count(v)
        if len(vals) != n:
            raise PlantError(f"agent {self.owner!r}: {name!r} has {n} element(s), got {len(vals)} value(s)")
        try:
            fname, ct = self._setter(v.type)
        except KeyError:
            raise PlantError(f"agent {self.owner!r}: cannot set {name!r} of type {v.type}") from None
        if ct is c_char_p:
            vals = [str(x).encode() for x in vals]
        elif ct in (c_double, ctypes.c_float):
            vals = [float(x) for x in vals]
        elif ct in (c_bool,):
            vals = [bool(x) for x in vals]
        else:
            vals = [int(x) for x in vals]
        vr = (c_uint * 1)(int(v.valueReference))
        arr = (ct * n)(*vals)
        if self.fmi == 2:
            if n != 1:  # pragma: no cover - FMI 2 has no arrays
                raise PlantError(f"agent {self.owner!r}: {name!r} is not scalar")
            self.call(fname, self.c, vr, 1, arr)
        else:
            self.call(fname, self.c, vr, 1, arr, n)

    def get_float(self, names: list[str]) -> list[float]:
        """Read Real/Float64 variables by name (slow path: for tools, not for stepping)."""
        vars_ = [self.var(n) for n in names]
        vr = (c_uint * len(vars_))(*[int(v.valueReference) for v in vars_])
        count = sum(element_count(v) for v in vars_)
        buf = (c_double * count)()
        if self.fmi == 2:
            self.call("fmi2GetReal", self.c, vr, len(vars_), buf)
        else:
            self.call("fmi3GetFloat64", self.c, vr, len(vars_), buf, count)
        return list(buf)

    # ---- initialisation, reset, free --------------------------------------------------------------------

    def initialize(self, values: Mapping[str, Any] | None = None, tolerance: float | None = None,
                   start_time: float = 0.0, *, structural: Mapping[str, Any] | None = None,
                   event_values: Mapping[str, Any] | None = None) -> None:
        """Set ``structural`` parameters in Configuration Mode (FMI 3), then ``values`` (parameters, start
        values) before initialisation, then initialise. ``event_values`` (FMI 3) are set in Event Mode right
        after initialisation (FMUs that take their state there). For ME, run the initial event iteration
        and enter continuous-time mode; for CS instantiated with ``event_mode``, enter Step Mode."""
        values = dict(values or {})
        if structural:
            if self.fmi != 3:
                raise PlantError(f"agent {self.owner!r}: structural parameters need an FMI 3 FMU")
            self.call("fmi3EnterConfigurationMode", self.c)
            for k, v in structural.items():
                self.set_value(k, v)
            self.call("fmi3ExitConfigurationMode", self.c)
        tol_def = tolerance is not None
        tol = float(tolerance) if tolerance is not None else 0.0
        if self.fmi == 2:
            self.call("fmi2SetupExperiment", self.c, int(tol_def), tol, float(start_time), 0, 0.0)
            for k, v in values.items():
                self.set_value(k, v)
            self.call("fmi2EnterInitializationMode", self.c)
            self.call("fmi2ExitInitializationMode", self.c)
        else:
            for k, v in values.items():
                self.set_value(k, v)
            self.call("fmi3EnterInitializationMode", self.c, c_bool(tol_def), tol, float(start_time),
                      c_bool(False), 0.0)
            self.call("fmi3ExitInitializationMode", self.c)
        self.initialized = True
        self._quiet_after_init()
        if event_values:
            if self.fmi != 3 or not (self.kind == "ME" or self.event_mode):
                raise PlantError(f"agent {self.owner!r}: values in Event Mode need an FMI 3 Model Exchange FMU or "
                                 "a Co-Simulation FMU instantiated with eventModeUsed")
            for k, v in event_values.items():
                self.set_value(k, v)
        if self.kind == "CS" and self.event_mode:
            terminate, _ = self.event_iteration(float(start_time))
            if terminate:
                self.broken = "fmi3UpdateDiscreteStates requested termination"
                raise PlantError(f"agent {self.owner!r}: the FMU requested termination in its initial Event Mode"
                                 f"{self._fmu_says(0)}")
            self.call("fmi3EnterStepMode", self.c)
        self.next_event_time: float | None = None
        if self.kind == "ME":
            terminate, self.next_event_time = self.event_iteration(float(start_time))
            if terminate:
                fname = "fmi2NewDiscreteStates" if self.fmi == 2 else "fmi3UpdateDiscreteStates"
                self.broken = f"{fname} requested termination"
                raise PlantError(f"agent {self.owner!r}: the FMU requested termination during the initial event "
                                 f"iteration ({fname} returned terminateSimulation = true){self._fmu_says(0)}")
            self.call(f"fmi{self.fmi}EnterContinuousTimeMode", self.c)

    def _quiet_after_init(self) -> None:
        """Debug logging off once initialised (the instance was created with loggingOn so that its failures
        say why). Python FMUs keep it: they report a step's Python exception only with logging on."""
        if self._python_fmu:
            return
        try:
            self.call(f"fmi{self.fmi}SetDebugLogging", self.c, 0 if self.fmi == 2 else c_bool(False), 0, None,
                      allow_discard=True)
        except PlantError as e:  # an FMU that cannot change its logging still runs; say so
            log.debug("%s", e)
            self.broken = None

    def event_iteration(self, t: float | None = None) -> tuple[bool, float | None]:
        """Iterate discrete states until converged (ME event mode, FMI 3 CS Event Mode). Returns (terminate,
        next event time). Bounded: after ``max_event_iterations`` calls with newDiscreteStatesNeeded still
        set, a PlantError names the cause -- or, with ``proceed_on_event_limit`` (FMUs known to misreport
        it), a warning in ``notes`` and the run goes on with the discrete states as they are."""
        limit = self.max_event_iterations
        if self.fmi == 2:
            from fmpy.fmi2 import fmi2EventInfo

            ev = fmi2EventInfo()
            ev.newDiscreteStatesNeeded = 1
            n = 0
            while ev.newDiscreteStatesNeeded and not ev.terminateSimulation:
                if n >= limit:
                    self._event_limit("fmi2NewDiscreteStates", t)
                    break
                self.call("fmi2NewDiscreteStates", self.c, byref(ev))
                n += 1
            return bool(ev.terminateSimulation), (ev.nextEventTime if ev.nextEventTimeDefined else None)
        need, term, nom, val, ntd = (c_bool(True), c_bool(False), c_bool(False), c_bool(False), c_bool(False))
        nt = c_double(0.0)
        n = 0
        while need.value and not term.value:
            if n >= limit:
                self._event_limit("fmi3UpdateDiscreteStates", t)
                break
            self.call("fmi3UpdateDiscreteStates", self.c, byref(need), byref(term), byref(nom), byref(val),
                      byref(ntd), byref(nt))
            n += 1
        return bool(term.value), (nt.value if ntd.value else None)

    def _event_limit(self, fname: str, t: float | None) -> None:
        at = f"{t:.9g} s" if t is not None else "initialisation"
        what = (f"agent {self.owner!r}: FMU never cleared newDiscreteStatesNeeded after {self.max_event_iterations} "
                f"iterations at t = {at} ({fname})")
        if self.proceed_on_event_limit:
            note = what + "; plant.on_event_iteration_limit = 'proceed': going on with the discrete states as they are"
            if note not in self.notes:
                self.notes.append(note)
                log.warning("%s", note)
            return
        self.broken = f"{fname} never converged"
        raise PlantError(what + "; if the FMU is known to misreport it, plant.on_event_iteration_limit = 'proceed' "
                         "goes on after the limit" + self._fmu_says(0), agent=self.owner, function=fname)

    def reset(self) -> None:
        """Back to the instantiated state (call ``initialize`` next): FMI reset, or re-instantiation."""
        if self.broken is not None and self._fatal:
            raise PlantError(f"agent {self.owner!r}: cannot reset after a fatal FMU error ({self.broken})")
        try:
            if self.broken is not None:
                raise PlantError(self.broken)
            self.call(f"fmi{self.fmi}Reset", self.c)
        except PlantError:
            # the FMU cannot reset (or is in error): throw the instance away and make a new one
            self.broken = None
            self._free_instance()
            self._instantiate()
        self.initialized = False

    def _free_instance(self) -> None:
        if self.c is None:
            return
        c, self.c = self.c, None
        if self._fatal:
            return  # FMI: after fmiFatal no function may be called, not even freeInstance
        try:
            if self.initialized and self.broken is None:
                self.call(f"fmi{self.fmi}Terminate", c)
        except PlantError as e:  # closing: report, do not raise
            log.warning("%s", e)
        try:
            self.call(f"fmi{self.fmi}FreeInstance", c, even_if_broken=True)
        except PlantError as e:  # pragma: no cover
            log.warning("%s", e)
        self.initialized = False

    def free(self) -> None:
        """Terminate and free the instance, unload the library, delete the extracted copy. Idempotent."""
        try:
            self._free_instance()
        finally:
            if self._lib is not None and self._python_fmu_loaded():
                release_pythonfmu_state(self._lib.dll)
            if self._lib is not None and not self._python_fmu_loaded():
                try:
                    self._lib.freeLibrary()
                except OSError as e:  # pragma: no cover - teardown: the copy is deleted below anyway
                    log.debug("agent %r: unloading the FMU's library failed: %s", self.owner, e)
            self._lib = None
            if self._dir is not None:
                shutil.rmtree(self._dir, ignore_errors=True)
                self._dir = None
            if self._once_key is not None:
                _ONCE_PER_PROCESS.pop(self._once_key, None)
                self._once_key = None
            self.broken = self.broken or "freed"  # any later call is a PlantError, never a call on a freed pointer

    def _python_fmu_loaded(self) -> bool:
        # a pythonfmu binary embeds the host interpreter; unloading it while Python objects it created may
        # still be referenced is unsafe, so it stays mapped until the process exits (a few hundred kB)
        return bool(getattr(self, "_python_fmu", False))

    def __del__(self) -> None:  # pragma: no cover - best effort
        try:
            self.free()
        except Exception:  # noqa: BLE001 - teardown at garbage collection: nothing may raise from __del__
            pass


def c_array(ct, values) -> Any:
    """A ctypes array of ``ct`` filled with ``values``."""
    vals = list(values)
    return (ct * len(vals))(*vals)


__all__ = ["FMUInstance", "choose_kind", "status_label", "c_array", "OK", "WARNING", "DISCARD", "ERROR",
           "FATAL", "PENDING", "POINTER", "c_void_p"]
