"""A, B, C, D of an FMU at an operating point, so a user can design gains for a model they did not write.

    x' = f(x, u),  y = g(x, u)      ->      A = df/dx, B = df/du, C = dg/dx, D = dg/du   at (x*, u*)

How the states are found and the derivatives computed (``method="auto"`` picks the first that applies):

1. **Model Exchange with directional derivatives** (``providesDirectionalDerivative`` in FMI 2,
   ``providesDirectionalDerivatives`` in FMI 3): the states are the FMU's continuous states (the variables
   whose derivatives are listed in ModelStructure/Derivatives, FMI 3 ContinuousStateDerivative); each
   column of [[A, B], [C, D]] is one ``fmi*GetDirectionalDerivative`` call with a unit seed. Exact.
2. **Model Exchange without them**: the same states; central finite differences of
   ``fmi*GetDerivatives`` / ``GetContinuousStateDerivatives`` and of the outputs, perturbing the continuous
   states (``SetContinuousStates``) and the inputs by ``eps * max(1, |value|)``.
3. **Co-Simulation only**: a CS FMU has no notion of states, so the user names them (``states``; CLI
   ``--state NAME`` or ``--state NAME:START``). Each state is set before initialisation through START when
   given (e.g. the linear FMU's ``x[1]:x0[1]``), else through the variable itself (``initial =
   exact/approx``) or, when that does not take, a parameter named like its initial value (``x1_0``,
   ``x10``, ``x1_start``, ``x1_init``). A perturbation *takes* when the state read back after
   initialisation is the value set; the first route that takes is used, and when none does the
   linearisation stops with ``LinearizationUndecided`` saying what was set and what was read (an FMU that
   sets its state itself cannot be linearised this way; it is never taken as the FMU's model). For every
   central perturbation of a state or an input the FMU is reset and re-initialised at the perturbed point
   (the inputs set again after initialisation), C and D come from the outputs at t = 0, and the flow over
   one step ``cs_step`` gives Phi = dx(h)/dx0, Gam = dx(h)/du and the offset c = x(h) - Phi x0 - Gam u0;
   then ``[[A, B, e], [0, 0, 0]] = logm([[Phi, Gam, c], [0, I, 0], [0, 0, 1]]) / cs_step`` (exact for
   affine FMUs, and at equilibria in the limit of small perturbations; away from an equilibrium it is the
   Jacobian averaged over the step, O(cs_step) accurate). A flow map with no real logarithm (a zero or
   negative real eigenvalue of Phi) is ``LinearizationUndecided`` too.

The result also holds the affine term at the operating point's state with u = 0 (``dx0``, ``y0``): the
state derivative and the output there, which a nominal model must reproduce as well as the Jacobians.

Every FMI call goes through ``cosim.fmu.instance.FMUInstance.call`` (errors name the FMU and the function).
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Mapping, Sequence
from ctypes import c_double, c_uint
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from cosim.errors import PlantError
from cosim.fmu.info import FLOAT_TYPES, FMUReadError, element_count, find_variable, read_md, settable_before_init
from cosim.fmu.instance import FMUInstance, choose_kind

Method = Literal["auto", "directional", "fd", "cs"]


@dataclass
class Linearization:
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    states: list[str]
    inputs: list[str]
    outputs: list[str]
    method: str
    at: dict[str, float] = field(default_factory=dict)
    # the affine term at the operating point's state with u = 0: x' = dx0, y = y0 (None: not measured)
    dx0: np.ndarray | None = None
    y0: np.ndarray | None = None

    def matrices(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        return self.A, self.B, self.C, self.D

    def to_dict(self) -> dict[str, Any]:
        return {"A": self.A.tolist(), "B": self.B.tolist(), "C": self.C.tolist(), "D": self.D.tolist(),
                "states": self.states, "inputs": self.inputs, "outputs": self.outputs, "method": self.method,
                "at": self.at, "dx0": None if self.dx0 is None else self.dx0.tolist(),
                "y0": None if self.y0 is None else self.y0.tolist()}


def _elements(md, names: Sequence[str]) -> list[tuple[str, Any, int]]:
    """(element name, variable, element index) for each scalar element of the named variables."""
    out = []
    for nm in names:
        v = find_variable(md, nm)
        k = element_count(v)
        if k == 1 and not v.shape:
            out.append((nm, v, 0))
        else:
            out += [(f"{nm}[{i + 1}]", v, i) for i in range(k)]
    return out


def _me_states(md) -> list[str]:
    """Names of the continuous-state variables, from the derivatives in ModelStructure."""
    names = []
    for unk in md.derivatives:
        st = getattr(unk.variable, "derivative", None)
        if st is not None and st.name not in names:
            names.append(st.name)
    return names


def _default_io(md, causality: str) -> list[str]:
    return [v.name for v in md.modelVariables if v.causality == causality and v.type in FLOAT_TYPES]


def _split_at(md, at: Mapping[str, Any]) -> dict[str, float]:
    """``at`` keys may name whole variables (FMI 3 arrays, list values) or elements ``name[k]``."""
    flat: dict[str, float] = {}
    for k, v in (at or {}).items():
        if isinstance(v, (list, tuple, np.ndarray)):
            for i, x in enumerate(np.ravel(v)):
                flat[f"{k}[{i + 1}]"] = float(x)
        else:
            flat[k] = float(v)
    return flat


def linearize_model(fmu_path: str | Path, at: Mapping[str, Any] | None = None, *,
                    inputs: Sequence[str] | None = None, outputs: Sequence[str] | None = None,
                    states: Sequence[str] | None = None, state_starts: Mapping[str, str] | None = None,
                    parameters: Mapping[str, Any] | None = None, interface: Literal["auto", "cs", "me"] = "auto",
                    method: Method = "auto", eps: float = 1e-6, cs_step: float = 1e-2,
                    structural: Mapping[str, int] | None = None, event_iteration_limit: int | None = None,
                    proceed_on_event_limit: bool = False) -> Linearization:
    """Linearise an FMU; see the module docstring. ``at``: operating point (input and state values by
    name; missing ones are the FMU's start values). ``structural``: FMI 3 structural parameters, set in
    Configuration Mode. ``event_iteration_limit`` / ``proceed_on_event_limit``: the bound of every event
    iteration and whether to go on after it (``cosim.fmu.instance``). Returns a ``Linearization``."""
    events = (event_iteration_limit, bool(proceed_on_event_limit))
    path = Path(fmu_path)
    owner = f"linearize {path.name}"
    try:
        md = read_md(path)
    except FMUReadError as e:
        raise PlantError(f"{owner}: {e}") from None
    structural = dict(structural or {})
    if structural:
        from cosim.fmu.info import apply_structural

        probs = apply_structural(md, structural)
        if probs:
            raise PlantError(f"{owner}: " + "; ".join(probs))
    ks = []
    if md.modelExchange is not None:
        ks.append("ME")
    if md.coSimulation is not None:
        ks.append("CS")
    if interface == "auto":
        kind = "ME" if ("ME" in ks and method != "cs" and not states) else choose_kind(md, "auto", owner)
    else:
        kind = choose_kind(md, interface, owner)
    inputs = list(inputs) if inputs is not None else _default_io(md, "input")
    outputs = list(outputs) if outputs is not None else _default_io(md, "output")
    for role, names in (("input", inputs), ("output", outputs)):
        for nm in names:
            if find_variable(md, nm) is None:
                from cosim.fmu.info import missing_message

                raise PlantError(f"{owner}: {missing_message(role, nm, md)}")
    flat_at = _split_at(md, at or {})
    if kind == "ME":
        return _linearize_me(path, md, owner, flat_at, inputs, outputs, parameters or {}, method, eps, structural,
                             events)
    if not states:
        raise PlantError(f"{owner}: a Co-Simulation-only FMU has no declared states; name them (states=[...], "
                         "CLI --state NAME[:START]) -- each must be settable before initialisation")
    return _linearize_cs(path, md, owner, flat_at, inputs, outputs, list(states), dict(state_starts or {}),
                         parameters or {}, eps, cs_step, structural, events)


def _instance(path, owner, interface, md, events: tuple[int | None, bool]) -> FMUInstance:
    """An instance whose event iterations are bounded as asked: (limit or None for the default, proceed)."""
    inst = FMUInstance(path, owner, interface=interface, md=md)
    if events[0] is not None:
        inst.max_event_iterations = int(events[0])
    inst.proceed_on_event_limit = events[1]
    return inst


_ISOLATED_TIMEOUT_S = 600.0  # a hang guard only: every FMI loop of the linearisation is bounded itself


def _linearize_child(conn, fmu_path: str, at: dict[str, Any], kwargs: dict[str, Any], work_dir: str) -> None:
    os.dup2(2, 1)  # the FMU's prints go to stderr, as in an isolated plant
    tempfile.tempdir = work_dir  # the FMU's extracted copy goes where the parent removes it
    try:
        conn.send(("ok", linearize_model(fmu_path, at, **kwargs)))
    except BaseException as e:  # noqa: BLE001 - reported to the parent, which raises it there
        conn.send(("error", type(e).__name__, str(e)))


def linearize_model_isolated(fmu_path: str | Path, at: Mapping[str, Any] | None = None,
                             **kwargs: Any) -> Linearization:
    """``linearize_model`` in a child process of its own (``spawn``), for ``plant.isolate = true`` plants:
    a native crash of the FMU kills only the child (a PlantError naming the signal), and a Python FMU of
    another exporter version than one already loaded here can still be linearised. The child's errors are
    raised here with their message (``LinearizationUndecided`` stays that). Keyword arguments as
    ``linearize_model``."""
    import multiprocessing as mp
    import shutil
    import signal

    owner = f"linearize {Path(fmu_path).name}"
    ctx = mp.get_context("spawn")
    conn, child = ctx.Pipe(duplex=False)
    work_dir = tempfile.mkdtemp(prefix="cosim_isolated_lin_")
    proc = ctx.Process(target=_linearize_child, name="cosim-linearize", daemon=True,
                       args=(child, str(fmu_path), dict(at or {}), kwargs, work_dir))
    proc.start()
    child.close()
    try:
        if not conn.poll(_ISOLATED_TIMEOUT_S):
            raise PlantError(f"{owner}: the linearising process (plant.isolate = true) did not answer within "
                             f"{_ISOLATED_TIMEOUT_S:g} s")
        reply = conn.recv()
    except (EOFError, OSError) as e:
        proc.join(10.0)
        code = proc.exitcode
        how = (f"was killed by {signal.Signals(-code).name} (a native crash in the FMU)" if code and code < 0
               else f"exited with status {code}")
        raise PlantError(f"{owner}: the linearising process (plant.isolate = true) {how}") from e
    finally:
        proc.join(10.0)
        if proc.is_alive():
            proc.kill()
            proc.join(5.0)
        conn.close()
        shutil.rmtree(work_dir, ignore_errors=True)
    if reply[0] == "ok":
        return reply[1]
    raise (LinearizationUndecided if reply[1] == "LinearizationUndecided" else PlantError)(reply[2])


def linearize(fmu_path: str | Path, at: Mapping[str, Any] | None = None, **kwargs
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(A, B, C, D) of the FMU at ``at``. Keyword arguments as ``linearize_model``."""
    return linearize_model(fmu_path, at, **kwargs).matrices()


# ---- Model Exchange ----------------------------------------------------------------------------------------


def _linearize_me(path, md, owner, at, inputs, outputs, parameters, method, eps, structural=None,
                  events=(None, False)) -> Linearization:
    snames = _me_states(md)
    s_el = _elements(md, snames)
    u_el = _elements(md, inputs)
    y_el = _elements(md, outputs)
    if len(s_el) != md.numberOfContinuousStates:
        raise PlantError(f"{owner}: could not map the {md.numberOfContinuousStates} continuous states to variables")
    known_names = {e[0] for e in s_el + u_el}
    unknown = sorted(set(at) - known_names - set(snames) - set(inputs))
    if unknown:
        raise PlantError(f"{owner}: operating point names {unknown} are neither states {[e[0] for e in s_el]} "
                         f"nor inputs {[e[0] for e in u_el]}")
    it = md.modelExchange
    has_dd = bool(getattr(it, "providesDirectionalDerivative", False)
                  or getattr(it, "providesDirectionalDerivatives", False))
    if method == "directional" and not has_dd:
        raise PlantError(f"{owner}: method = 'directional' but the FMU provides no directional derivatives")
    if method == "cs":
        raise PlantError(f"{owner}: method = 'cs' needs the Co-Simulation interface (interface='cs', states=...)")
    inst = _instance(path, owner, "me", md, events)
    try:
        inst.initialize(parameters, structural=structural)
        me = _MEPoint(inst, md, inputs, outputs, len(s_el))
        x0, u0 = me.operating_point(at, s_el, u_el)
        me.set(x0, u0)
        if has_dd and method in ("auto", "directional"):
            J = _directional(inst, md, snames, inputs, outputs, me.nx, me.nu, me.ny)
            used = "directional derivatives (Model Exchange)"
            if method == "auto":
                J, used = _fill_partial_rows(J, me.finite_differences(x0, u0, eps), s_el, y_el, used)
        else:
            J = me.finite_differences(x0, u0, eps)
            used = "central finite differences (Model Exchange)"
        f0, g0 = me.evaluate(x0, u0)  # the affine term at the operating point
    finally:
        inst.free()
    nx = me.nx
    point = ({e[0]: float(x) for e, x in zip(s_el, x0, strict=True)}
             | {e[0]: float(x) for e, x in zip(u_el, u0, strict=True)})
    A, B, C, D = J[:nx, :nx], J[:nx, nx:], J[nx:, :nx], J[nx:, nx:]
    return Linearization(A, B, C, D, [e[0] for e in s_el], [e[0] for e in u_el], [e[0] for e in y_el], used, point,
                         dx0=f0 - B @ u0, y0=g0 - D @ u0)


def _fill_partial_rows(J: np.ndarray, Jfd: np.ndarray, s_el, y_el, used: str) -> tuple[np.ndarray, str]:
    """Some FMUs' directional derivatives cover only part of the unknowns (e.g. the state derivatives, not
    the outputs) and return 0 for the rest: where a row is all zero but finite differences are not, take
    the finite differences (and say so in ``used``)."""
    nx = len(s_el)
    scale = max(1.0, float(np.abs(Jfd).max(initial=0.0)))
    partial = [i for i in range(J.shape[0]) if not np.any(J[i]) and np.abs(Jfd[i]).max(initial=0.0) > 1e-6 * scale]
    if not partial:
        return J, used
    J = J.copy()
    J[partial] = Jfd[partial]
    rows = [("der " + s_el[i][0]) if i < nx else y_el[i - nx][0] for i in partial]
    return J, (f"{used}; rows {rows} by central finite differences (the FMU's directional derivatives return 0 "
               "for them)")


class _MEPoint:
    """A Model Exchange instance evaluated at (x, u): states through SetContinuousStates, inputs by name."""

    def __init__(self, inst: FMUInstance, md, inputs: Sequence[str], outputs: Sequence[str], nx: int) -> None:
        self.inst, self.md, self.inputs, self.outputs = inst, md, list(inputs), list(outputs)
        self.nx = nx
        self.nu = sum(element_count(find_variable(md, n)) for n in self.inputs)
        self.ny = sum(element_count(find_variable(md, n)) for n in self.outputs)
        self._xb = (c_double * max(nx, 1))()
        self._dx = (c_double * max(nx, 1))()

    def operating_point(self, at: Mapping[str, float], s_el, u_el) -> tuple[np.ndarray, np.ndarray]:
        """x0 (the FMU's continuous states after initialisation) and u0 (its inputs), overridden by ``at``."""
        inst = self.inst
        u0 = np.array(inst.get_float(self.inputs)) if self.inputs else np.zeros(0)
        for i, (en, _v, _k) in enumerate(u_el):
            if en in at:
                u0[i] = at[en]
        inst.call(f"fmi{inst.fmi}GetContinuousStates", inst.c, self._xb, self.nx)
        x0 = np.array(list(self._xb)[:self.nx], dtype=float)
        for i, (en, _v, _k) in enumerate(s_el):
            if en in at:
                x0[i] = at[en]
        return x0, u0

    def _set_u(self, u: np.ndarray) -> None:
        k = 0
        for nm in self.inputs:
            v = find_variable(self.md, nm)
            cnt = element_count(v)
            self.inst.set_value(nm, u[k:k + cnt].tolist() if (cnt > 1 or v.shape) else float(u[k]))
            k += cnt

    def _set_x(self, x: np.ndarray) -> None:
        self._xb[:self.nx] = [float(v) for v in x]
        self.inst.call(f"fmi{self.inst.fmi}SetContinuousStates", self.inst.c, self._xb, self.nx)

    def set(self, x: np.ndarray, u: np.ndarray) -> None:
        self._set_x(x)
        if self.nu:
            self._set_u(u)

    def evaluate(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(x', y) at (x, u). Outputs first, then the states set again before the derivatives: some FMUs
        count either read as "evaluated" and return the other one stale (an output read after
        fmi2GetDerivatives)."""
        inst = self.inst
        self.set(x, u)
        y = np.array(inst.get_float(self.outputs)) if self.outputs else np.zeros(0)
        self._set_x(x)
        fname = "fmi2GetDerivatives" if inst.fmi == 2 else "fmi3GetContinuousStateDerivatives"
        inst.call(fname, inst.c, self._dx, self.nx)
        return np.array(list(self._dx)[:self.nx], dtype=float), y

    def finite_differences(self, x0: np.ndarray, u0: np.ndarray, eps: float) -> np.ndarray:
        """[[A, B], [C, D]] by central differences, perturbing each of (x, u) by eps * max(1, |value|); the
        instance is left at (x0, u0)."""
        nx, nu = self.nx, self.nu
        J = np.zeros((nx + self.ny, nx + nu))
        z0 = np.concatenate([x0, u0])
        for j in range(nx + nu):
            d = eps * max(1.0, abs(z0[j]))
            zp, zm = z0.copy(), z0.copy()
            zp[j] += d
            zm[j] -= d
            fp, yp = self.evaluate(zp[:nx], zp[nx:])
            fm, ym = self.evaluate(zm[:nx], zm[nx:])
            J[:, j] = np.concatenate([fp - fm, yp - ym]) / (2 * d)
        self.set(x0, u0)
        return J


def _directional(inst, md, snames, inputs, outputs, nx, nu, ny) -> np.ndarray:
    f = inst.fmi
    c = inst.c
    ders = []
    for unk in md.derivatives:
        if unk.variable not in ders:
            ders.append(unk.variable)
    # order the derivative variables like the states
    by_state = {st.name: d for d in ders if (st := getattr(d, "derivative", None)) is not None}
    ders = [by_state[s] for s in snames]
    unk_vars = ders + [find_variable(md, n) for n in outputs]
    kn_vars = [find_variable(md, n) for n in snames] + [find_variable(md, n) for n in inputs]
    vu = (c_uint * len(unk_vars))(*[int(v.valueReference) for v in unk_vars])
    vk = (c_uint * len(kn_vars))(*[int(v.valueReference) for v in kn_vars])
    nk = nx + nu
    nunk = nx + ny
    J = np.zeros((nunk, nk))
    seed = (c_double * nk)()
    sens = (c_double * nunk)()
    for j in range(nk):
        for i in range(nk):
            seed[i] = 1.0 if i == j else 0.0
        if f == 2:
            inst.call("fmi2GetDirectionalDerivative", c, vu, len(unk_vars), vk, len(kn_vars), seed, sens)
        else:
            inst.call("fmi3GetDirectionalDerivative", c, vu, len(unk_vars), vk, len(kn_vars), seed, nk, sens, nunk)
        J[:, j] = list(sens)
    return J


# ---- Co-Simulation -------------------------------------------------------------------------------------------


class LinearizationUndecided(PlantError):
    """The linearisation cannot say what the FMU's model is (a perturbation that does not take, a flow map
    with no logarithm): a failure of the method, never evidence against the user's model."""


def _initial_state_parameter(md, name: str) -> str | None:
    """A parameter named like the initial value of state ``name`` (x1 -> x1_0, x10, x1_start, x1_init)."""
    import re

    params = {v.name for v in md.modelVariables if v.causality in ("parameter", "structuralParameter")}
    base = re.sub(r"\[.*\]$", "", name)
    for c in (f"{name}_0", f"{name}0", f"{name}_start", f"{name}_init", f"{base}0", f"{base}_0", f"{base}_start"):
        if c in params and c != name:
            return c
    return None


def _start_candidates(md, states: Sequence[str], state_starts: Mapping[str, str]) -> tuple[list[list[str]], list]:
    """Per state variable, the variables that may set it before initialisation, in the order tried: the
    named START (``x1:x1_0``) alone; else the state itself (if settable), then its initial-state parameter."""
    cands: list[list[str]] = []
    probs = []
    for s in states:
        nm, _, named = s.partition(":")
        st = named or state_starts.get(nm) or ""
        vs = find_variable(md, nm)
        if vs is None or (st and find_variable(md, st) is None):
            from cosim.fmu.info import missing_message

            probs.append(missing_message("state", nm if vs is None else st, md))
            continue
        if st:
            vst = find_variable(md, st)
            if element_count(vs) != element_count(vst):
                probs.append(f"state {nm!r} and its start {st!r} have different sizes")
            if not settable_before_init(vst):
                probs.append(f"state {nm!r} cannot be initialised through {st!r} (causality {vst.causality!r}, "
                             f"initial {vst.initial!r}); name a settable start parameter: --state {nm}:START")
            cands.append([st])
            continue
        c = [nm] if settable_before_init(vs) else []
        par = _initial_state_parameter(md, nm)
        if par is not None and element_count(find_variable(md, par)) == element_count(vs):
            c.append(par)
        if not c:
            probs.append(f"state {nm!r} cannot be initialised through {nm!r} (causality {vs.causality!r}, initial "
                         f"{vs.initial!r}) and no parameter is named like its initial value; name a settable start "
                         f"parameter: --state {nm}:START")
        cands.append(c)
    return cands, probs


def _takes(x_set: np.ndarray, x_read: np.ndarray) -> bool:
    return bool(np.allclose(x_read, x_set, rtol=1e-9, atol=1e-12 * max(1.0, float(np.abs(x_set).max(initial=0)))))


def _linearize_cs(path, md, owner, at, inputs, outputs, states, state_starts, parameters, eps, cs_step,
                  structural=None, events=(None, False)) -> Linearization:
    cands, probs = _start_candidates(md, states, state_starts)
    if probs:
        raise PlantError(f"{owner}: " + "; ".join(probs))
    snames = [s.split(":")[0] for s in states]
    s_el = _elements(md, snames)
    u_el = _elements(md, inputs)
    y_el = _elements(md, outputs)
    known = {e[0] for e in s_el + u_el}
    unknown = sorted(set(at) - known - set(snames) - set(inputs))
    if unknown:
        raise PlantError(f"{owner}: operating point names {unknown} are neither the states {[e[0] for e in s_el]} "
                         f"nor inputs {[e[0] for e in u_el]}")
    inst = _instance(path, owner, "cs", md, events)
    try:
        inst.initialize(parameters, structural=structural)
        x0 = np.array(inst.get_float(snames))
        u0 = np.array(inst.get_float(inputs)) if inputs else np.zeros(0)
        for i, (en, _v, _k) in enumerate(s_el):
            if en in at:
                x0[i] = at[en]
        for i, (en, _v, _k) in enumerate(u_el):
            if en in at:
                u0[i] = at[en]
        flow = _CSFlow(inst, md, owner, parameters, structural, snames, inputs, outputs, cs_step)
        starts, notes = flow.choose_starts(cands, x0, u0, eps)
        flow.starts = starts
        Phi, Gam, C, D, xh0, y0 = flow.jacobians(x0, u0, eps)
    finally:
        inst.free()
    A, B, e = _continuous(Phi, Gam, xh0 - Phi @ x0 - Gam @ u0, cs_step, owner)
    point = ({e_[0]: float(x) for e_, x in zip(s_el, x0, strict=True)}
             | {e_[0]: float(x) for e_, x in zip(u_el, u0, strict=True)})
    how = f"finite differences over one Co-Simulation step of {cs_step:g} s"
    if notes:
        how += " (" + "; ".join(notes) + ")"
    return Linearization(A, B, C, D, [e_[0] for e_ in s_el], [e_[0] for e_ in u_el], [e_[0] for e_ in y_el], how,
                         point, dx0=A @ x0 + e, y0=y0 - D @ u0)


class _CSFlow:
    """A CS FMU re-initialised at (x, u) through the chosen start variables, read back and stepped once."""

    def __init__(self, inst, md, owner, parameters, structural, snames, inputs, outputs, h) -> None:
        self.inst, self.md, self.owner, self.h = inst, md, owner, h
        self.parameters, self.structural = dict(parameters), structural
        self.snames, self.inputs, self.outputs = snames, inputs, outputs
        self.starts: list[str] = list(snames)

    def _group(self, names, vec) -> dict[str, Any]:
        out, k = {}, 0
        for nm in names:
            v = find_variable(self.md, nm)
            cnt = element_count(v)
            out[nm] = vec[k:k + cnt].tolist() if (cnt > 1 or v.shape) else float(vec[k])
            k += cnt
        return out

    def evaluate(self, x, u, starts=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(state read back after initialisation, outputs at t = 0, state after one step)."""
        inst = self.inst
        inst.reset()
        vals = dict(self.parameters)
        vals.update(self._group(starts or self.starts, x))
        vals.update(self._group(self.inputs, u))
        inst.initialize(vals, structural=self.structural)
        for k, v in self._group(self.inputs, u).items():  # again after initialisation: some FMUs reset inputs
            inst.set_value(k, v)
        xr = np.array(inst.get_float(self.snames))
        y = np.array(inst.get_float(self.outputs)) if self.outputs else np.zeros(0)
        if inst.fmi == 2:
            inst.call("fmi2DoStep", inst.c, 0.0, self.h, 1)
        else:
            from ctypes import byref, c_bool

            b1, b2, b3, t = c_bool(False), c_bool(False), c_bool(False), c_double(0.0)
            inst.call("fmi3DoStep", inst.c, 0.0, self.h, c_bool(True), byref(b1), byref(b2), byref(b3), byref(t))
            if b2.value or b3.value:
                raise LinearizationUndecided(f"{self.owner}: fmi3DoStep stopped early during the linearisation step")
        return xr, y, np.array(inst.get_float(self.snames))

    def choose_starts(self, cands, x0, u0, eps) -> tuple[list[str], list[str]]:
        """Per state, the first start variable whose perturbation takes (the state read back after
        initialisation is the value set); LinearizationUndecided when none does, saying what was read."""
        starts = [c[0] for c in cands]
        notes, k = [], 0
        for i, nm in enumerate(self.snames):
            cnt = element_count(find_variable(self.md, nm))
            x = x0.copy()
            x[k:k + cnt] += eps * np.maximum(1.0, np.abs(x0[k:k + cnt])) * 10
            tried = []
            for st in cands[i]:
                trial = starts[:i] + [st] + starts[i + 1:]
                xr, _, _ = self.evaluate(x, u0, trial)
                if _takes(x[k:k + cnt], xr[k:k + cnt]):
                    starts[i] = st
                    if st != nm:
                        notes.append(f"state {nm} perturbed through {st}")
                    break
                tried.append(f"set {st} = {_fmt(x[k:k + cnt])}, read back {nm} = {_fmt(xr[k:k + cnt])}")
            else:
                raise LinearizationUndecided(
                    f"{self.owner}: the perturbation of state {nm!r} does not take ({'; '.join(tried)}): the FMU "
                    f"sets its state itself; name the parameter that initialises it (--state {nm}:START, "
                    "scenario: the FMU's initial-state parameters)")
            k += cnt
        xr, _, _ = self.evaluate(x0, u0, starts)
        if not _takes(x0, xr):
            raise LinearizationUndecided(f"{self.owner}: the FMU does not start at the operating point: set "
                                         f"{_fmt(x0)}, read back {self.snames} = {_fmt(xr)}")
        return starts, notes

    def jacobians(self, x0, u0, eps):
        nx, nu = x0.size, u0.size
        _, y0, xh0 = self.evaluate(x0, u0)
        ny = y0.size
        Phi, Gam, C, D = np.zeros((nx, nx)), np.zeros((nx, nu)), np.zeros((ny, nx)), np.zeros((ny, nu))
        z = np.concatenate([x0, u0])
        for j in range(nx + nu):
            d = eps * max(1.0, abs(z[j]))
            zp, zm = z.copy(), z.copy()
            zp[j] += d
            zm[j] -= d
            _, yp, xp = self.evaluate(zp[:nx], zp[nx:])
            _, ym, xm = self.evaluate(zm[:nx], zm[nx:])
            if j < nx:
                Phi[:, j], C[:, j] = (xp - xm) / (2 * d), (yp - ym) / (2 * d)
            else:
                Gam[:, j - nx], D[:, j - nx] = (xp - xm) / (2 * d), (yp - ym) / (2 * d)
        return Phi, Gam, C, D, xh0, y0


def _fmt(v) -> str:
    return "[" + ", ".join(f"{float(x):.6g}" for x in np.ravel(v)) + "]"


def _continuous(Phi, Gam, c, h, owner) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A, B, e) of x' = A x + B u + e whose flow over h is x(h) = Phi x0 + Gam u + c: the logarithm of the
    affine flow map (exact for affine FMUs). LinearizationUndecided when Phi has no real logarithm."""
    from scipy.linalg import expm, logm

    nx, nu = Gam.shape
    ev = np.linalg.eigvals(Phi) if nx else np.zeros(0)
    if nx and (not np.all(np.isfinite(Phi)) or np.abs(ev).min() < 1e-6
               or np.any((np.abs(ev.imag) < 1e-12) & (ev.real < 0))):
        raise LinearizationUndecided(f"{owner}: the state's flow over one step, Phi = {_fmt(Phi)}, has eigenvalues "
                                     f"{_fmt(np.abs(ev))} in modulus (zero or negative real ones): it has no real "
                                     "logarithm, so A cannot be recovered from it (a state that does not evolve "
                                     "from its own start, or a step far too long)")
    n = nx + nu + 1
    M = np.eye(n)
    M[:nx, :nx], M[:nx, nx:nx + nu], M[:nx, -1] = Phi, Gam, c
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        L = logm(M)
    if np.abs(np.imag(L)).max(initial=0) > 1e-8 * max(1.0, np.abs(L).max(initial=0)) or not np.allclose(
            expm(np.real(L)), M, rtol=1e-7, atol=1e-9):
        raise LinearizationUndecided(f"{owner}: the flow map over one step has no accurate real logarithm")
    L = np.real(L) / h
    return L[:nx, :nx], L[:nx, nx:nx + nu], L[:nx, -1]
