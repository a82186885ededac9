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
import types
from collections.abc import Mapping, Sequence
from ctypes import byref, c_bool, c_double, c_int, c_uint
from pathlib import Path
from typing import Any, Literal

import numpy as np

from cosim.fmu.info import FMUReadError, check_role, check_start, element_count, read_md
from cosim.fmu.instance import DISCARD, FMUInstance, Interface, choose_kind
from cosim.plants.base import PlantError, PlantTerminated

Solver = Literal["cvode", "euler"]
# solver steps plus events within one communication step of a Model Exchange FMU before a named error (a
# bound on the integration loop: events that chatter, or keep time from advancing, would spin it forever)
MAX_ME_CALLS_PER_STEP = 100_000


def internal_step_warning(agent: str, md, internal_step: float | None, interface: Interface = "auto") -> str | None:
    """The warning that ``plant.internal_step`` overrides the FMU's declared fixedInternalStepSize (None
    when no override applies: no internal_step, or a Model Exchange plant)."""
    if internal_step is None or choose_kind(md, interface, agent) != "CS":
        return None
    fixed = getattr(md.coSimulation, "fixedInternalStepSize", None)
    return (f"agent {agent!r}: plant.internal_step = {internal_step:g} s overrides the FMU's declared "
            f"fixedInternalStepSize = {fixed} s (the step check uses {internal_step:g} s)")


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
    """Number of scalar elements the (existing) variables or array elements ``names`` contribute."""
    from cosim.fmu.info import ElementError, resolve

    total = 0
    for nm in names or []:
        try:
            found = resolve(md, nm)
        except ElementError:
            found = None
        if found is None:
            total += 1
        else:
            total += element_count(found[0]) if found[1] is None else len(found[1])
    return total


def _element_names(name: str, shape) -> list[str]:
    """FMI 3 element names of array ``name`` (1-based, row-major): ``A[1,1]``, ``A[1,2]``, ..."""
    idx: list[tuple[int, ...]] = [()]
    for d in shape:
        idx = [i + (k + 1,) for i in idx for k in range(int(d))]
    return [f"{name}[{','.join(map(str, i))}]" for i in idx]


class _Channel:
    """Preallocated value references + value buffer for a group of Real/Float64 variables.

    Names are variables (all their elements) or array elements ``a[i]``: the buffer holds every element
    of each variable involved (FMI 3 gets and sets whole arrays), ``pick`` the mapped elements in order
    (None when the mapping is the whole buffer, the hot path's common case)."""

    def __init__(self, md, names: Sequence[str]) -> None:
        from cosim.fmu.info import resolve

        vars_: list[Any] = []
        offsets: dict[str, int] = {}
        pick: list[int] = []
        self.names: list[str] = []
        total = 0
        for n in names:
            found = resolve(md, n)
            if found is None:  # the mapping is checked against the model description before this
                raise PlantError(f"no variable {n!r} in the FMU's model description")
            v, elems = found
            if v.name not in offsets:
                offsets[v.name] = total
                vars_.append(v)
                total += element_count(v)
            base = offsets[v.name]
            if elems is None:
                k = element_count(v)
                pick += range(base, base + k)
                self.names += [n] if (k == 1 and not v.shape) else _element_names(n, v.shape)
            else:
                pick += [base + e for e in elems]
                self.names.append(n)
        self.nvr = len(vars_)
        self.full = total
        self.count = len(pick)
        self.vr = (c_uint * max(self.nvr, 1))(*[int(v.valueReference) for v in vars_])
        self.buf = (c_double * max(total, 1))()
        self.all = np.ctypeslib.as_array(self.buf)[:total]
        self.pick = None if pick == list(range(total)) else np.asarray(pick, dtype=int)
        self.view = self.all if self.pick is None else np.zeros(self.count)
        self.variables = vars_

    def gathered(self) -> np.ndarray:
        """The mapped elements (after a get into ``buf``), as a new array."""
        return self.all.copy() if self.pick is None else self.all[self.pick]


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
    structural : FMI 3 structural parameters (name -> int), set in Configuration Mode; array shapes follow.
    event_values : values set in Event Mode right after initialisation (FMI 3; the scenario's
        ``x0_at = "event"``: FMUs that take their state there rather than as start values).
    x0_check : the x0 the state must have after initialisation (read back from ``states``); a mismatch is
        a PlantError naming the FMU parameters that look like they set the initial state.
    internal_step : overrides the FMU's declared ``fixedInternalStepSize`` (a false declaration) in the
        macro-step check; ``warnings`` says so.
    allow_no_inputs : an autonomous FMU (a leader's own motion): no input mapped, u is ignored.
    event_iteration_limit, proceed_on_event_limit : the bound of every event iteration (default
        ``cosim.fmu.instance.MAX_EVENT_ITERATIONS``) and whether to go on after it (FMUs that never clear
        newDiscreteStatesNeeded) with a warning instead of the named error.
    y0_check : where no state is mapped, the output y(0) = C x0 must have after initialisation (x0 is then
        checked through the output); a mismatch names the mapping to add.
    warn_internal_step : put the ``internal_step`` override warning in ``warnings`` (a scenario's plants
        leave it to the load-time check, ``internal_step_warning``, which both runtimes report).
    """

    def __init__(self, name: str, path: str | Path, inputs: Sequence[str], outputs: Sequence[str],
                 states: Sequence[str] | None = None, parameters: Mapping[str, Any] | None = None,
                 start: Mapping[str, Any] | None = None, interface: Literal["auto", "cs", "me"] = "auto",
                 solver: Solver = "cvode", tolerance: float | None = None, me_step: float | None = None,
                 work_dir: str | Path | None = None, *, structural: Mapping[str, int] | None = None,
                 event_values: Mapping[str, Any] | None = None, x0_check: np.ndarray | None = None,
                 internal_step: float | None = None, allow_no_inputs: bool = False,
                 event_iteration_limit: int | None = None, proceed_on_event_limit: bool = False,
                 y0_check: np.ndarray | None = None, warn_internal_step: bool = True) -> None:
        self.name = str(name)
        self.path = Path(path)
        self._closed = False
        self.warnings: list[str] = []
        try:
            md = read_md(self.path)
        except FMUReadError as e:
            raise PlantError(f"agent {self.name!r}: {e}") from None
        from cosim.fmu.info import apply_structural

        self._structural = dict(structural or {})
        probs = apply_structural(md, self._structural) if self._structural else []
        self._values = {**dict(parameters or {}), **dict(start or {})}
        self._event_values = dict(event_values or {})
        self._x0_check = None if x0_check is None else np.asarray(x0_check, dtype=float).ravel()
        self._y0_check = None if y0_check is None else np.asarray(y0_check, dtype=float).ravel()
        self.internal_step = internal_step
        probs += check_mapping(md, inputs, outputs, states, self._values)
        if not inputs and not allow_no_inputs:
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
        iface: Interface = "cs" if self.kind == "CS" else "me"
        self._inst = FMUInstance(self.path, self.name, interface=iface, work_dir=work_dir, md=md,
                                 event_mode=bool(self._event_values) and self.kind == "CS")
        if event_iteration_limit is not None:
            self._inst.max_event_iterations = int(event_iteration_limit)
        self._inst.proceed_on_event_limit = bool(proceed_on_event_limit)
        w = internal_step_warning(self.name, md, internal_step, iface) if warn_internal_step else None
        if w:
            self.warnings.append(w)
        self.md = md
        self._h_first: int | None = None
        self._h_ok: int | None = None
        self._t_ns = 0
        # a native crash inside the FMU's doStep is reported by faulthandler with the Python frames: give
        # this instance's step a frame name that says whose FMU it is ("... in step_of_agent_3")
        code = FMUPlant.step.__code__.replace(co_name=f"step_of_agent_{self.name}")
        self.step = types.MethodType(  # type: ignore[method-assign] # the same method under the agent's name
            types.FunctionType(code, FMUPlant.step.__globals__), self)
        try:
            self._initialize()
        except BaseException:
            self.close()
            raise
        self.warnings += self._inst.notes

    # ---- setup ----------------------------------------------------------------------------------------

    def _initialize(self) -> None:
        inst = self._inst
        tol = None
        if self.kind == "ME":
            tol = self.tolerance if self.tolerance is not None else 1e-8
        inst.initialize(self._values, tolerance=tol, structural=self._structural, event_values=self._event_values)
        c = inst.c
        f = self.fmi
        u, y = self._u, self._y
        # (FMI function, arguments...) of the hot path's three calls: FMI 3 adds the element counts
        self._set: tuple[Any, ...]
        self._get: tuple[Any, ...]
        self._getx: tuple[Any, ...]
        if f == 2:
            self._set = ("fmi2SetReal", c, u.vr, u.nvr, u.buf)
            self._get = ("fmi2GetReal", c, y.vr, y.nvr, y.buf)
            if self._x is not None:
                self._getx = ("fmi2GetReal", c, self._x.vr, self._x.nvr, self._x.buf)
        else:
            self._set = ("fmi3SetFloat64", c, u.vr, u.nvr, u.buf, u.full)
            self._get = ("fmi3GetFloat64", c, y.vr, y.nvr, y.buf, y.full)
            if self._x is not None:
                self._getx = ("fmi3GetFloat64", c, self._x.vr, self._x.nvr, self._x.buf, self._x.full)
            if u.pick is not None:  # some elements of an input array are mapped: the others keep their values
                inst.call("fmi3GetFloat64", c, u.vr, u.nvr, u.buf, u.full)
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
        if self._x0_check is not None and self._x is not None:
            self._verify_x0(self._x0_check, self._x)
        elif self._y0_check is not None:
            self._verify_y0(self._y0_check)

    def _verify_y0(self, y0: np.ndarray) -> None:
        """No state mapped: x0 is checked through the output, y(0) = C x0 (u = 0) of the nominal model. An
        FMU that starts elsewhere (x0 is applied only through mapped states) is refused naming the mapping."""
        y = self.get_outputs()
        tol = 1e-6 * max(1.0, float(np.abs(y0).max(initial=0.0)))
        if y.shape != y0.shape or float(np.abs(y - y0).max(initial=0.0)) <= tol:
            return  # sizes that differ from the model's are refused by the mapping checks, with their cause
        cands = [v.name for v in self.md.modelVariables
                 if v.type in ("Real", "Float64") and v.causality in ("output", "local")
                 and getattr(v, "initial", None) in ("exact", "approx") and v.variability == "continuous"]
        if self.kind == "ME":
            cands = [unk.variable.derivative.name for unk in self.md.derivatives
                     if getattr(unk.variable, "derivative", None) is not None] or cands
        mapping = (f"states = {cands[:8]}" if cands else "states = [...] (the FMU's state variables)")
        raise PlantError(f"agent {self.name!r}: no states are mapped and after initialisation the FMU's output "
                         f"{self._y.names} = {[float(v) for v in y]} but y(0) = C x0 = {y0.tolist()} (x0 = "
                         f"{self._x0_check.tolist() if self._x0_check is not None else '?'}): x0 was not applied "
                         f"(cosim applies x0 only through mapped states). Add the mapping: {mapping}, or set the "
                         "FMU's own initial-state parameters to x0 (parameters = {...}, apply_x0 = false)")

    def _verify_x0(self, x0: np.ndarray, channel: _Channel) -> None:
        """The state read back after initialisation must be x0 (an FMU may overwrite its start values from
        its own initial-state parameters when initialisation ends)."""
        x = self.get_state()
        if x is None or x.shape == x0.shape and np.allclose(x, x0, rtol=1e-9, atol=1e-12):
            return
        names = channel.names
        suspects = self._initial_state_parameters(channel)
        if suspects:
            if len(suspects) == x0.size:
                vals = ", ".join(f"{p} = {float(v):.12g}" for p, v in zip(suspects, x0, strict=True))
            else:
                vals = f"{suspects[0]} = {[float(v) for v in x0]}"
            hint = (f"the FMU takes its initial state from its parameters {', '.join(suspects)}: set them, "
                    f"parameters = {{ {vals} }}, and apply_x0 = false")
        else:
            hint = ("the FMU sets its initial state itself: set the FMU parameters that define it (see "
                    "`cosim fmu info --all`) in parameters = {...} and apply_x0 = false")
        raise PlantError(f"agent {self.name!r}: after initialisation the FMU's state {names} = "
                         f"{[float(v) for v in x]} but x0 = {x0.tolist()}: the FMU ignored or overwrote x0; {hint} "
                         "(or x0_at = 'event' if the FMU accepts its state in Event Mode)")

    def _initial_state_parameters(self, channel: _Channel) -> list[str]:
        """Parameters named like the states' initial values (x1 -> x1_0, x10, x1_start, x1_init; an array
        x -> x0, x_0, x_start), in state order; [] when not every state has one."""
        import re

        params = {v.name for v in self.md.modelVariables if v.causality in ("parameter", "structuralParameter")}
        out: list[str] = []
        for nm in channel.names:
            base = re.sub(r"\[.*\]$", "", nm)
            idx = nm[len(base):]  # "[1]" of an element x[1]: its start may be the element x0[1]
            cands = [f"{nm}_0", f"{nm}0", f"{nm}_start", f"{nm}_init", f"{base}0", f"{base}_0", f"{base}_start"]
            if idx:
                cands += [f"{base}0{idx}", f"{base}_0{idx}", f"{base}_start{idx}"]
            hit = next((c for c in cands if c in params), None)
            if hit is None:
                return []
            if hit not in out:
                out.append(hit)
        return out

    # ---- Plant protocol -------------------------------------------------------------------------------

    def reset(self) -> None:
        """To the initial state at t = 0 (no-op right after construction)."""
        if self._closed:
            raise PlantError(f"agent {self.name!r}: reset() after close()")
        if self._fresh:
            return
        self._h_first = None
        self._inst.reset()
        self._initialize()

    def set_inputs(self, u: np.ndarray) -> None:
        if self._u.nvr == 0:  # an autonomous FMU (a leader's own motion): u is not applied
            return
        try:
            if self._u.pick is None:
                self._u.view[:] = u
            else:
                self._u.all[self._u.pick] = u
        except ValueError:
            raise PlantError(f"agent {self.name!r}: set_inputs got {np.shape(u)} values for the "
                             f"{self.n_inputs} input(s) {self._u.names}") from None
        self._inst.call(*self._set)

    def get_outputs(self) -> np.ndarray:
        self._inst.call(*self._get)
        y = self._y
        if not math.isfinite(sum(y.buf)):
            self._nonfinite(y, "output")
        return y.gathered()

    def get_state(self) -> np.ndarray | None:
        if self._x is not None:
            self._inst.call(*self._getx)
            if not math.isfinite(sum(self._x.buf)):
                self._nonfinite(self._x, "state")
            return self._x.gathered()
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
        if not self._closed:
            self._closed = True
            self._inst.free()

    def __enter__(self) -> FMUPlant:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ---- capability checks -----------------------------------------------------------------------------

    def check_step(self, h_ns: int) -> None:
        """Refuse a macro step the FMU cannot take (see module docstring). Called on every new h."""
        if h_ns <= 0:
            raise PlantError(f"agent {self.name!r}: the macro step must be > 0 (got {h_ns} ns)")
        h = h_ns * 1e-9
        it = None if self._closed else self._inst.it
        if self.kind == "CS" and it is not None:
            if self._h_first is None:
                self._h_first = h_ns
            elif h_ns != self._h_first and not getattr(it, "canHandleVariableCommunicationStepSize", True):
                raise PlantError(f"agent {self.name!r}: the FMU cannot handle a variable communication step size "
                                 f"(canHandleVariableCommunicationStepSize = false): it was stepped with "
                                 f"h = {self._h_first * 1e-9:g} s and now h = {h:g} s")
            fixed = self.internal_step if self.internal_step is not None else getattr(it, "fixedInternalStepSize",
                                                                                         None)
            if fixed:
                fixed = float(fixed)
                ratio = h / fixed
                if round(ratio) < 1 or abs(ratio - round(ratio)) > 1e-9 * max(1.0, ratio):
                    src = ("plant.internal_step" if self.internal_step is not None
                           else "the FMU's declared fixedInternalStepSize")
                    raise PlantError(f"agent {self.name!r}: the FMU integrates with a fixed internal step of "
                                     f"{fixed:g} s ({src}), which does not divide the macro step h = {h:g} s; "
                                     f"choose h as a multiple of {fixed:g} s, or, if the FMU's "
                                     "fixedInternalStepSize is false, give its real step as plant.internal_step")
        if self.kind == "ME" and self.solver == "euler" and self.me_step:
            ratio = h / self.me_step
            if round(ratio) < 1 or abs(ratio - round(ratio)) > 1e-9 * max(1.0, ratio):
                raise PlantError(f"agent {self.name!r}: the Euler step me_step = {self.me_step:g} s does not divide "
                                 f"the macro step h = {h:g} s")
        self._h_ok = h_ns

    # ---- failures ----------------------------------------------------------------------------------------

    def _nonfinite(self, ch: _Channel, what: str) -> None:
        bad = [(ch.names[i], v) for i, v in enumerate(ch.gathered()) if not math.isfinite(v)]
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
            raise PlantTerminated(f"agent {self.name!r}: the FMU requested termination{at} (fmi2DoStep returned "
                                  f"Discard and fmi2Terminated = true) during the step [{t:.9g}, {t + h:.9g}] s"
                                  f"{inst._fmu_says(0)}", self.name, last.value if st2 == 0 else t,
                                  function="fmi2DoStep", status="Discard")
        raise PlantError(f"agent {self.name!r}: fmi2DoStep returned Discard: the FMU could not complete the step "
                         f"[{t:.9g}, {t + h:.9g}] s{at}{inst._fmu_says(0)}", agent=self.name, function="fmi2DoStep",
                         status="Discard")

    def _early3(self, t: float, h: float) -> None:
        inst = self._inst
        inst.broken = "fmi3DoStep stopped early"
        if self._term.value:
            raise PlantTerminated(f"agent {self.name!r}: the FMU requested termination at t = {self._last.value:.9g} s "
                                  f"(fmi3DoStep returned terminateSimulation = true) during the step "
                                  f"[{t:.9g}, {t + h:.9g}] s{inst._fmu_says(0)}", self.name, self._last.value,
                                  function="fmi3DoStep", status="OK")
        raise PlantError(f"agent {self.name!r}: fmi3DoStep returned early at t = {self._last.value:.9g} s "
                         f"(earlyReturn = true) instead of completing [{t:.9g}, {t + h:.9g}] s; cosim does not "
                         f"allow early return{inst._fmu_says(0)}", agent=self.name, function="fmi3DoStep",
                         status="OK")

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
        self.max_calls = MAX_ME_CALLS_PER_STEP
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
        calls = 0
        for target in points:
            while time < target - eps:
                calls += 1
                if calls > self.max_calls:
                    inst.broken = "integration without progress"
                    raise PlantError(f"agent {p.name!r}: integrating the Model Exchange FMU over [{t0:.9g}, "
                                     f"{t1:.9g}] s took more than {self.max_calls} solver steps and events (at t = "
                                     f"{time:.9g} s): its events chatter or keep time from advancing", agent=p.name)
                t_next = target
                nte = inst.next_event_time
                if nte is not None and time < nte < t_next:
                    t_next = nte
                try:
                    state_event, _roots, time = self.solver.step(time, t_next)
                except PlantError:
                    raise
                except Exception as e:  # noqa: BLE001 - a CVode failure (FMPy raises plain Exception): named
                    self._raise_deferred(f"integrating [{time:.9g}, {t_next:.9g}] s")
                    inst.broken = "solver failure"
                    raise PlantError(f"agent {p.name!r}: the Model Exchange solver ({p.solver}) failed on "
                                     f"[{time:.9g}, {t_next:.9g}] s: {e}") from None
                self._raise_deferred(f"integrating to t = {t_next:.9g} s")
                inst.call(self.names["set_time"], c, time)
                step_event = terminate = False
                if self.completed:
                    a: c_int | c_bool
                    b: c_int | c_bool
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
                    term, inst.next_event_time = inst.event_iteration(time)
                    if term:
                        inst.broken = "requested termination"
                        raise PlantError(f"agent {p.name!r}: the FMU requested termination at t = {time:.9g} s "
                                         f"(event iteration returned terminateSimulation = true){inst._fmu_says(0)}")
                    inst.call(f"fmi{f}EnterContinuousTimeMode", c)
                    self.solver.reset(time)
                    self._raise_deferred(f"re-initialising the solver after an event at t = {time:.9g} s")
            time = target
        inst.call(self.names["set_time"], c, t1)
