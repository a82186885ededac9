"""``FMUPlant``: any FMI 2.0 / 3.0 FMU as an agent's plant (Co-Simulation, or Model Exchange + FMPy's solver).

One ``FMUPlant`` per agent; the FMU is extracted into the agent's own directory and its library loaded
from there (``cosim.fmu.instance.FMUInstance``), instantiated once, initialised with the parameters and
start values, and reused: ``reset()`` uses the FMI reset (or re-instantiates when the FMU cannot reset).

Mapping (by NAME, checked against the model description before anything is loaded):
``inputs`` -> u (in order), ``outputs`` -> y (in order), optional ``states`` -> the true-state channel.
Each name is a Real (FMI 2) / Float64 (FMI 3) variable; an FMI 3 array variable contributes all its
elements (row-major). Inputs need causality ``input``; outputs ``output``; states ``output`` or ``local``.

Stepping, ``step(t_ns, h_ns)`` with the inputs held over [t, t + h]:

* **Co-Simulation**: one ``fmi2DoStep`` / ``fmi3DoStep``. Refused with a clear message: a change of
  the step size when ``canHandleVariableCommunicationStepSize`` is false, an FMI 3 ``fixedInternalStepSize``
  that does not divide h. ``fmi2DoStep`` returning Discard with ``fmi2Terminated``, or ``fmi3DoStep``
  returning ``terminateSimulation`` or ``earlyReturn`` -> PlantError ("requested termination").
* **Model Exchange**: integrated by FMPy's own solvers (``fmpy.sundials.CVodeSolver``, BDF with the FMU's
  nominals and ``tolerance``, default 1e-8; or ``fmpy.simulation.ForwardEuler`` with a fixed ``me_step``
  that must divide h), the same classes ``fmpy.simulate_fmu`` uses, driven step by step here: the solver
  is re-initialised at every communication point (the held input jumps there), state/step/time events are
  handled with the FMI event iteration, exactly as ``fmpy.simulation.simulateME`` does.

Hot path: the input/output value references and value buffers are preallocated ctypes arrays (numpy views
on the same memory); each step is one raw ``fmi*SetReal/Float64``, one ``fmi*DoStep``, one ``fmi*GetReal``
-- each through the single choke point ``FMUInstance.call`` that checks the status. Non-finite outputs
(or states) raise PlantError naming the agent and the variable.
"""

from __future__ import annotations

import math
from ctypes import byref, c_bool, c_double, c_int, c_uint
from pathlib import Path
from typing import Any, Literal, Mapping, Sequence

import numpy as np

from cosim.fmu.info import FMUReadError, check_role, check_start, element_count, read_md
from cosim.fmu.instance import DISCARD, FMUInstance, choose_kind
from cosim.plants.base import PlantError

Solver = Literal["cvode", "euler"]


def check_mapping(md, inputs: Sequence[str] | None, outputs: Sequence[str] | None,
                  states: Sequence[str] | None = None, values: Mapping[str, Any] | None = None) -> list[str]:
    """All problems with a plant mapping against a model description (empty list: fine)."""
    probs: list[str] = []
    for role, names in (("input", inputs), ("output", outputs), ("state", states)):
        for nm in names or []:
            probs += check_role(md, role, nm)
    for nm, val in (values or {}).items():
        probs += check_start(md, nm, val)
    return probs


def mapped_size(md, names: Sequence[str] | None) -> int:
    """Number of scalar elements the (existing) variables ``names`` contribute."""
    total = 0
    for nm in names or []:
        from cosim.fmu.info import find_variable

        v = find_variable(md, nm)
        total += element_count(v) if v is not None else 1
    return total


class _Channel:
    """Preallocated value references + value buffer for a group of Real/Float64 variables."""

    def __init__(self, md, names: Sequence[str]) -> None:
        from cosim.fmu.info import find_variable

        vars_ = [find_variable(md, n) for n in names]
        self.nvr = len(vars_)
        self.count = sum(element_count(v) for v in vars_)
        self.vr = (c_uint * max(self.nvr, 1))(*[int(v.valueReference) for v in vars_])
        self.buf = (c_double * max(self.count, 1))()
        self.view = np.ctypeslib.as_array(self.buf)[: self.count]
        self.names: list[str] = []
        for n, v in zip(names, vars_):
            k = element_count(v)
            self.names += [n] if (k == 1 and not v.shape) else [f"{n}[{i + 1}]" for i in range(k)]


class _NoInput:
    """FMPy's solvers call ``input.apply(t)``; our inputs are set by ``set_inputs`` (held over the step)."""

    def apply(self, *args, **kwargs) -> None:  # noqa: D401
        return None


class FMUPlant:
    """An FMU as the plant of agent ``name``. See the module docstring.

    Parameters
    ----------
    name : the agent (named in every error).
    path : the .fmu file.
    inputs, outputs : variable names mapped to u and y (in order).
    states : optional variable names of the true state (for the log); for ME FMUs without ``states`` the
        continuous states are used.
    parameters, start : values set before initialisation (by name, with the variable's own type; FMI 3
        arrays as flat or nested lists).
    interface : ``"auto"`` (CS if declared, else ME), ``"cs"`` or ``"me"``.
    solver, tolerance, me_step : Model Exchange integration (see module docstring).
    work_dir : where the agent's private copy of the FMU is extracted (default: system temp dir).
    """

    def __init__(self, name: str, path: str | Path, inputs: Sequence[str], outputs: Sequence[str],
                 states: Sequence[str] | None = None, parameters: Mapping[str, Any] | None = None,
                 start: Mapping[str, Any] | None = None, interface: Literal["auto", "cs", "me"] = "auto",
                 solver: Solver = "cvode", tolerance: float | None = None, me_step: float | None = None,
                 work_dir: str | Path | None = None) -> None:
        self.name = str(name)
        self.path = Path(path)
        self._inst: FMUInstance | None = None
        try:
            md = read_md(self.path)
        except FMUReadError as e:
            raise PlantError(f"agent {self.name!r}: {e}") from None
        self._values = {**dict(parameters or {}), **dict(start or {})}
        probs = check_mapping(md, inputs, outputs, states, self._values)
        if not inputs:
            probs.append("no inputs mapped (the plant needs at least one input for u)")
        if not outputs:
            probs.append("no outputs mapped (the plant needs at least one output for y)")
        if probs:
            raise PlantError(f"agent {self.name!r}: the FMU {self.path.name} does not fit the plant mapping:\n  - "
                             + "\n  - ".join(probs))
        self.kind = choose_kind(md, interface, self.name)
        self.fmi = int(md.fmiVersion.split(".")[0])
        self.solver = solver
        self.tolerance = tolerance
        self.me_step = me_step
        self._u = _Channel(md, inputs)
        self._y = _Channel(md, outputs)
        self._x = _Channel(md, states) if states else None
        self.n_inputs = self._u.count
        self.n_outputs = self._y.count
        if self._x is not None:
            self.n_states = self._x.count
        elif self.kind == "ME":
            self.n_states = int(md.numberOfContinuousStates)
        else:
            self.n_states = 0
        self._inst = FMUInstance(self.path, self.name, interface=self.kind.lower(), work_dir=work_dir, md=md)
        self.md = md
        self._h_first: int | None = None
        self._h_ok: int | None = None
        self._t_ns = 0
        try:
            self._initialize()
        except BaseException:
            self.close()
            raise

    # ---- setup ----------------------------------------------------------------------------------------

    def _initialize(self) -> None:
        inst = self._inst
        tol = None
        if self.kind == "ME":
            tol = self.tolerance if self.tolerance is not None else 1e-8
        inst.initialize(self._values, tolerance=tol)
        c = inst.c
        f = self.fmi
        u, y = self._u, self._y
        if f == 2:
            self._set = ("fmi2SetReal", c, u.vr, u.nvr, u.buf)
            self._get = ("fmi2GetReal", c, y.vr, y.nvr, y.buf)
            if self._x is not None:
                self._getx = ("fmi2GetReal", c, self._x.vr, self._x.nvr, self._x.buf)
        else:
            self._set = ("fmi3SetFloat64", c, u.vr, u.nvr, u.buf, u.count)
            self._get = ("fmi3GetFloat64", c, y.vr, y.nvr, y.buf, y.count)
            if self._x is not None:
                self._getx = ("fmi3GetFloat64", c, self._x.vr, self._x.nvr, self._x.buf, self._x.count)
        if self.kind == "CS":
            if f == 3:
                self._ev, self._term, self._early = c_bool(False), c_bool(False), c_bool(False)
                self._last = c_double(0.0)
                self._refs = (byref(self._ev), byref(self._term), byref(self._early), byref(self._last))
                self._true = c_bool(True)
        else:
            self._me = _MEStepper(self)
        self._t_ns = 0
        self._fresh = True

    # ---- Plant protocol -------------------------------------------------------------------------------

    def reset(self) -> None:
        """To the initial state at t = 0 (no-op right after construction)."""
        if self._inst is None:
            raise PlantError(f"agent {self.name!r}: reset() after close()")
        if self._fresh:
            return
        self._inst.reset()
        self._initialize()

    def set_inputs(self, u: np.ndarray) -> None:
        try:
            self._u.view[:] = u
        except ValueError:
            raise PlantError(f"agent {self.name!r}: set_inputs got {np.shape(u)} values for the "
                             f"{self.n_inputs} input(s) {self._u.names}") from None
        self._inst.call(*self._set)

    def get_outputs(self) -> np.ndarray:
        self._inst.call(*self._get)
        y = self._y
        if not math.isfinite(sum(y.buf)):
            self._nonfinite(y, "output")
        return y.view.copy()

    def get_state(self) -> np.ndarray | None:
        if self._x is not None:
            self._inst.call(*self._getx)
            if not math.isfinite(sum(self._x.buf)):
                self._nonfinite(self._x, "state")
            return self._x.view.copy()
        if self.kind == "ME":
            return self._me.get_x()
        return None

    def step(self, t_ns: int, h_ns: int) -> None:
        if t_ns != self._t_ns:
            raise PlantError(f"agent {self.name!r}: step from t = {t_ns} ns but the plant is at t = {self._t_ns} ns "
                             "(steps must be contiguous; call reset() to start again)")
        if h_ns != self._h_ok:
            self.check_step(h_ns)
        self._fresh = False
        t = t_ns * 1e-9
        h = h_ns * 1e-9
        inst = self._inst
        if self.kind == "CS":
            if self.fmi == 2:
                st = inst.call("fmi2DoStep", inst.c, t, h, 1, allow_discard=True)
                if st == DISCARD:
                    self._discarded2(t, h)
            else:
                inst.call("fmi3DoStep", inst.c, t, h, self._true, *self._refs)
                if self._term.value or self._early.value:
                    self._early3(t, h)
        else:
            self._me.advance(t, (t_ns + h_ns) * 1e-9)
        self._t_ns = t_ns + h_ns

    def close(self) -> None:
        if self._inst is not None:
            inst, self._inst = self._inst, None
            inst.free()

    def __enter__(self) -> "FMUPlant":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ---- capability checks -----------------------------------------------------------------------------

    def check_step(self, h_ns: int) -> None:
        """Refuse a macro step the FMU cannot take (see module docstring). Called on every new h."""
        if h_ns <= 0:
            raise PlantError(f"agent {self.name!r}: the macro step must be > 0 (got {h_ns} ns)")
        h = h_ns * 1e-9
        it = self._inst.it if self._inst is not None else None
        if self.kind == "CS" and it is not None:
            if self._h_first is None:
                self._h_first = h_ns
            elif h_ns != self._h_first and not getattr(it, "canHandleVariableCommunicationStepSize", True):
                raise PlantError(f"agent {self.name!r}: the FMU cannot handle a variable communication step size "
                                 f"(canHandleVariableCommunicationStepSize = false): it was stepped with "
                                 f"h = {self._h_first * 1e-9:g} s and now h = {h:g} s")
            fixed = getattr(it, "fixedInternalStepSize", None)
            if fixed:
                fixed = float(fixed)
                ratio = h / fixed
                if round(ratio) < 1 or abs(ratio - round(ratio)) > 1e-9 * max(1.0, ratio):
                    raise PlantError(f"agent {self.name!r}: the FMU integrates with a fixed internal step of "
                                     f"{fixed:g} s (fixedInternalStepSize), which does not divide the macro step "
                                     f"h = {h:g} s; choose h as a multiple of {fixed:g} s")
        if self.kind == "ME" and self.solver == "euler" and self.me_step:
            ratio = h / self.me_step
            if round(ratio) < 1 or abs(ratio - round(ratio)) > 1e-9 * max(1.0, ratio):
                raise PlantError(f"agent {self.name!r}: the Euler step me_step = {self.me_step:g} s does not divide "
                                 f"the macro step h = {h:g} s")
        self._h_ok = h_ns

    # ---- failures ----------------------------------------------------------------------------------------

    def _nonfinite(self, ch: _Channel, what: str) -> None:
        bad = [(ch.names[i], v) for i, v in enumerate(ch.view) if not math.isfinite(v)]
        if not bad:
            return  # the sum overflowed but every value is finite
        self._inst.broken = f"non-finite {what}"
        names = ", ".join(f"{n} = {v}" for n, v in bad)
        raise PlantError(f"agent {self.name!r}: non-finite {what} at t = {self._t_ns * 1e-9:.9g} s: {names} "
                         f"(the FMU {self.path.name} diverged or failed silently)")

    def _discarded2(self, t: float, h: float) -> None:
        inst = self._inst
        term = c_int(0)
        st = inst.call("fmi2GetBooleanStatus", inst.c, 3, byref(term), allow_discard=True)  # fmi2Terminated
        last = c_double(float("nan"))
        st2 = inst.call("fmi2GetRealStatus", inst.c, 2, byref(last), allow_discard=True)  # fmi2LastSuccessfulTime
        at = f" at t = {last.value:.9g} s" if st2 == 0 else ""
        inst.broken = "fmi2DoStep returned Discard"
        if st == 0 and term.value:
            raise PlantError(f"agent {self.name!r}: the FMU requested termination{at} (fmi2DoStep returned "
                             f"Discard and fmi2Terminated = true) during the step [{t:.9g}, {t + h:.9g}] s"
                             f"{inst._fmu_says(0)}")
        raise PlantError(f"agent {self.name!r}: fmi2DoStep returned Discard: the FMU could not complete the step "
                         f"[{t:.9g}, {t + h:.9g}] s{at}{inst._fmu_says(0)}")

    def _early3(self, t: float, h: float) -> None:
        inst = self._inst
        inst.broken = "fmi3DoStep stopped early"
        if self._term.value:
            raise PlantError(f"agent {self.name!r}: the FMU requested termination at t = {self._last.value:.9g} s "
                             f"(fmi3DoStep returned terminateSimulation = true) during the step "
                             f"[{t:.9g}, {t + h:.9g}] s{inst._fmu_says(0)}")
        raise PlantError(f"agent {self.name!r}: fmi3DoStep returned early at t = {self._last.value:.9g} s "
                         f"(earlyReturn = true) instead of completing [{t:.9g}, {t + h:.9g}] s; cosim does not "
                         f"allow early return{inst._fmu_says(0)}")

    def __repr__(self) -> str:
        return (f"FMUPlant({self.name!r}, {self.path.name}, FMI {self.fmi} {self.kind}, u={self._u.names}, "
                f"y={self._y.names})")


class _MEStepper:
    """Integrates a Model-Exchange FMU over one communication step with FMPy's solvers."""

    def __init__(self, plant: FMUPlant) -> None:
        self.plant = plant
        inst = plant._inst
        self.inst = inst
        md = plant.md
        f = inst.fmi
        self.nx = int(md.numberOfContinuousStates)
        self.nz = int(md.numberOfEventIndicators)
        c = inst.c
        self.deferred: Exception | None = None
        names = {
            "get_x": f"fmi{f}GetContinuousStates", "set_x": f"fmi{f}SetContinuousStates",
            "get_dx": "fmi2GetDerivatives" if f == 2 else "fmi3GetContinuousStateDerivatives",
            "get_z": f"fmi{f}GetEventIndicators", "get_nom": f"fmi{f}GetNominalsOfContinuousStates",
            "set_time": f"fmi{f}SetTime",
        }
        self.names = names

        def wrap(fname):
            def fn(*args):
                # solvers call these from C callbacks, where exceptions would be swallowed: defer them
                if self.deferred is not None:
                    return 0
                try:
                    inst.call(fname, c, *args)
                except Exception as e:  # noqa: BLE001
                    self.deferred = e
                return 0
            return fn

        self.get_x_cb = wrap(names["get_x"])
        self.set_x_cb = wrap(names["set_x"])
        self.get_dx_cb = wrap(names["get_dx"])
        self.get_z_cb = wrap(names["get_z"])
        self.get_nom_cb = wrap(names["get_nom"])
        self.set_time_cb = wrap(names["set_time"])
        it = md.modelExchange
        if f == 2:
            self.completed = bool(getattr(it, "needsCompletedIntegratorStep", True))
        else:
            self.completed = not bool(getattr(it, "completedIntegratorStepNotNeeded", False))
        self._x = (c_double * max(self.nx, 1))()
        self.solver = self._make_solver(0.0)

    def _make_solver(self, t0: float):
        p = self.plant
        args = dict(nx=self.nx, nz=self.nz, get_x=self.get_x_cb, set_x=self.set_x_cb, get_dx=self.get_dx_cb,
                    get_z=self.get_z_cb, input=_NoInput())
        if p.solver == "euler":
            from fmpy.simulation import ForwardEuler

            s = ForwardEuler(**args)
        elif p.solver == "cvode":
            from fmpy.sundials import CVodeSolver

            s = CVodeSolver(get_nominals=self.get_nom_cb, set_time=self.set_time_cb, startTime=t0,
                            relativeTolerance=p.tolerance if p.tolerance is not None else 1e-8,
                            maxNumSteps=100000, **args)
        else:
            raise PlantError(f"agent {p.name!r}: unknown Model Exchange solver {p.solver!r} (cvode | euler)")
        self._raise_deferred("creating the solver")
        return s

    def _raise_deferred(self, where: str) -> None:
        if self.deferred is not None:
            e, self.deferred = self.deferred, None
            if isinstance(e, PlantError):
                raise PlantError(f"{e} (while {where})") from None
            raise PlantError(f"agent {self.plant.name!r}: {type(e).__name__} while {where}: {e}") from None

    def get_x(self) -> np.ndarray:
        if self.nx == 0:
            return np.zeros(0)
        self.inst.call(self.names["get_x"], self.inst.c, self._x, self.nx)
        x = np.ctypeslib.as_array(self._x)[: self.nx].copy()
        if not np.all(np.isfinite(x)):
            self.inst.broken = "non-finite state"
            raise PlantError(f"agent {self.plant.name!r}: non-finite continuous state {x.tolist()}")
        return x

    def advance(self, t0: float, t1: float) -> None:
        inst = self.inst
        c = inst.c
        f = inst.fmi
        p = self.plant
        inst.call(self.names["set_time"], c, t0)
        eps = 1e-12 * max(1.0, abs(t1))
        time = t0
        if p.solver == "euler":
            dt = p.me_step or (t1 - t0)
            n = max(1, int(round((t1 - t0) / dt)))
            points = [t0 + (t1 - t0) * (k + 1) / n for k in range(n)]
        else:
            self.solver.reset(t0)  # the held input jumped at t0: restart the multistep method
            self._raise_deferred(f"re-initialising the solver at t = {t0:.9g} s")
            points = [t1]
        for target in points:
            while time < target - eps:
                t_next = target
                nte = inst.next_event_time
                if nte is not None and time < nte < t_next:
                    t_next = nte
                try:
                    state_event, _roots, time = self.solver.step(time, t_next)
                except PlantError:
                    raise
                except Exception as e:  # CVode failure
                    self._raise_deferred(f"integrating [{time:.9g}, {t_next:.9g}] s")
                    inst.broken = "solver failure"
                    raise PlantError(f"agent {p.name!r}: the Model Exchange solver ({p.solver}) failed on "
                                     f"[{time:.9g}, {t_next:.9g}] s: {e}") from None
                self._raise_deferred(f"integrating to t = {t_next:.9g} s")
                inst.call(self.names["set_time"], c, time)
                step_event = terminate = False
                if self.completed:
                    if f == 2:
                        a, b = c_int(0), c_int(0)
                        inst.call("fmi2CompletedIntegratorStep", c, 1, byref(a), byref(b))
                    else:
                        a, b = c_bool(False), c_bool(False)
                        inst.call("fmi3CompletedIntegratorStep", c, c_bool(True), byref(a), byref(b))
                    step_event, terminate = bool(a.value), bool(b.value)
                if terminate:
                    inst.broken = "requested termination"
                    raise PlantError(f"agent {p.name!r}: the FMU requested termination at t = {time:.9g} s "
                                     f"(fmi{f}CompletedIntegratorStep returned terminateSimulation = true)"
                                     f"{inst._fmu_says(0)}")
                time_event = nte is not None and time >= nte - eps
                if state_event or step_event or time_event:
                    inst.call(f"fmi{f}EnterEventMode", c)
                    term, inst.next_event_time = inst.event_iteration()
                    if term:
                        inst.broken = "requested termination"
                        raise PlantError(f"agent {p.name!r}: the FMU requested termination at t = {time:.9g} s "
                                         f"(event iteration returned terminateSimulation = true){inst._fmu_says(0)}")
                    inst.call(f"fmi{f}EnterContinuousTimeMode", c)
                    self.solver.reset(time)
                    self._raise_deferred(f"re-initialising the solver after an event at t = {time:.9g} s")
            time = target
        inst.call(self.names["set_time"], c, t1)
