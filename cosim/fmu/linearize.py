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
   ``--state NAME`` or ``--state NAME:START``). Each state must be settable before initialisation -- the
   variable itself (``initial = exact/approx``) or a START parameter that initialises it (e.g. the linear
   FMU's ``x[1]:x0[1]``). For every central perturbation of a state or an input the FMU is reset and
   re-initialised at the perturbed point, C and D come from the outputs at t = 0, and the flow over one
   step ``cs_step`` gives Phi = dx(h)/dx0 and Gam = dx(h)/du; then
   ``[[A, B], [0, 0]] = logm([[Phi, Gam], [0, I]]) / cs_step`` (exact for linear FMUs, and at equilibria
   in the limit of small perturbations; away from an equilibrium it is the Jacobian averaged over the
   step, O(cs_step) accurate). Limitation: states the FMU does not let us set cannot be linearised.

Every FMI call goes through ``cosim.fmu.instance.FMUInstance.call`` (errors name the FMU and the function).
"""

from __future__ import annotations

from ctypes import c_double, c_uint
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Mapping, Sequence

import numpy as np

from cosim.fmu.info import FLOAT_TYPES, element_count, find_variable, read_md, settable_before_init
from cosim.fmu.instance import FMUInstance, choose_kind
from cosim.errors import PlantError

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

    def matrices(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        return self.A, self.B, self.C, self.D

    def to_dict(self) -> dict[str, Any]:
        return {"A": self.A.tolist(), "B": self.B.tolist(), "C": self.C.tolist(), "D": self.D.tolist(),
                "states": self.states, "inputs": self.inputs, "outputs": self.outputs, "method": self.method,
                "at": self.at}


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
                    structural: Mapping[str, int] | None = None) -> Linearization:
    """Linearise an FMU; see the module docstring. ``at``: operating point (input and state values by
    name; missing ones are the FMU's start values). ``structural``: FMI 3 structural parameters, set in
    Configuration Mode. Returns a ``Linearization`` (matrices + names)."""
    path = Path(fmu_path)
    owner = f"linearize {path.name}"
    try:
        md = read_md(path)
    except Exception as e:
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
        return _linearize_me(path, md, owner, flat_at, inputs, outputs, parameters or {}, method, eps, structural)
    if not states:
        raise PlantError(f"{owner}: a Co-Simulation-only FMU has no declared states; name them (states=[...], "
                         "CLI --state NAME[:START]) -- each must be settable before initialisation")
    return _linearize_cs(path, md, owner, flat_at, inputs, outputs, list(states), dict(state_starts or {}),
                         parameters or {}, eps, cs_step, structural)


def linearize(fmu_path: str | Path, at: Mapping[str, Any] | None = None, **kwargs
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(A, B, C, D) of the FMU at ``at``. Keyword arguments as ``linearize_model``."""
    return linearize_model(fmu_path, at, **kwargs).matrices()


# ---- Model Exchange ----------------------------------------------------------------------------------------


def _linearize_me(path, md, owner, at, inputs, outputs, parameters, method, eps, structural=None) -> Linearization:
    snames = _me_states(md)
    s_el = _elements(md, snames)
    u_el = _elements(md, inputs)
    y_el = _elements(md, outputs)
    nx, nu, ny = len(s_el), len(u_el), len(y_el)
    if nx != md.numberOfContinuousStates:
        raise PlantError(f"{owner}: could not map the {md.numberOfContinuousStates} continuous states to variables")
    known_names = {e[0] for e in s_el + u_el}
    unknown = sorted(set(at) - known_names - set(snames) - set(inputs))
    if unknown:
        raise PlantError(f"{owner}: operating point names {unknown} are neither states {[e[0] for e in s_el]} "
                         f"nor inputs {[e[0] for e in u_el]}")
    inst = FMUInstance(path, owner, interface="me", md=md)
    try:
        inst.initialize(parameters, structural=structural)
        f = inst.fmi
        c = inst.c
        # operating point: inputs by name, states through SetContinuousStates
        u0 = np.array(inst.get_float(inputs)) if inputs else np.zeros(0)
        for i, (en, _v, _k) in enumerate(u_el):
            if en in at:
                u0[i] = at[en]
        x0 = np.zeros(nx)
        xb = (c_double * max(nx, 1))()
        inst.call(f"fmi{f}GetContinuousStates", c, xb, nx)
        x0[:] = list(xb)[:nx]
        for i, (en, _v, _k) in enumerate(s_el):
            if en in at:
                x0[i] = at[en]

        def set_u(u):
            k = 0
            for nm in inputs:
                v = find_variable(md, nm)
                cnt = element_count(v)
                inst.set_value(nm, u[k:k + cnt].tolist() if (cnt > 1 or v.shape) else float(u[k]))
                k += cnt

        def set_x(x):
            xb[:nx] = list(x)
            inst.call(f"fmi{f}SetContinuousStates", c, xb, nx)

        def eval_(x, u):
            # outputs first, then the states set again before the derivatives: some FMUs count either
            # read as "evaluated" and return the other one stale (an output read after fmi2GetDerivatives)
            set_x(x)
            if nu:
                set_u(u)
            y = np.array(inst.get_float(outputs)) if outputs else np.zeros(0)
            set_x(x)
            dx = (c_double * max(nx, 1))()
            inst.call("fmi2GetDerivatives" if f == 2 else "fmi3GetContinuousStateDerivatives", c, dx, nx)
            return np.array(list(dx)[:nx]), y

        def finite_differences():
            J = np.zeros((nx + ny, nx + nu))
            z0 = np.concatenate([x0, u0])
            for j in range(nx + nu):
                d = eps * max(1.0, abs(z0[j]))
                zp, zm = z0.copy(), z0.copy()
                zp[j] += d
                zm[j] -= d
                fp, yp = eval_(zp[:nx], zp[nx:])
                fm, ym = eval_(zm[:nx], zm[nx:])
                J[:, j] = np.concatenate([fp - fm, yp - ym]) / (2 * d)
            set_x(x0)
            if nu:
                set_u(u0)
            return J

        set_x(x0)
        if nu:
            set_u(u0)
        it = md.modelExchange
        has_dd = bool(getattr(it, "providesDirectionalDerivative", False)
                      or getattr(it, "providesDirectionalDerivatives", False))
        if method == "directional" and not has_dd:
            raise PlantError(f"{owner}: method = 'directional' but the FMU provides no directional derivatives")
        if method == "cs":
            raise PlantError(f"{owner}: method = 'cs' needs the Co-Simulation interface (interface='cs', states=...)")
        if has_dd and method in ("auto", "directional"):
            J = _directional(inst, md, snames, inputs, outputs, nx, nu, ny)
            used = "directional derivatives (Model Exchange)"
            if method == "auto":
                # some FMUs' directional derivatives cover only part of the unknowns (e.g. the state
                # derivatives, not the outputs) and return 0 for the rest: where a row is all zero but
                # finite differences are not, take the finite differences
                Jfd = finite_differences()
                scale = max(1.0, float(np.abs(Jfd).max()))
                partial = [i for i in range(nx + ny) if not np.any(J[i]) and np.abs(Jfd[i]).max() > 1e-6 * scale]
                if partial:
                    J[partial] = Jfd[partial]
                    rows = [("der " + s_el[i][0]) if i < nx else y_el[i - nx][0] for i in partial]
                    used = (f"directional derivatives (Model Exchange); rows {rows} by central finite differences "
                            "(the FMU's directional derivatives return 0 for them)")
        else:
            J = finite_differences()
            used = "central finite differences (Model Exchange)"
    finally:
        inst.free()
    point = {e[0]: float(x) for e, x in zip(s_el, x0)} | {e[0]: float(x) for e, x in zip(u_el, u0)}
    return Linearization(J[:nx, :nx], J[:nx, nx:], J[nx:, :nx], J[nx:, nx:], [e[0] for e in s_el],
                         [e[0] for e in u_el], [e[0] for e in y_el], used, point)


def _directional(inst, md, snames, inputs, outputs, nx, nu, ny) -> np.ndarray:
    f = inst.fmi
    c = inst.c
    ders = []
    for unk in md.derivatives:
        if unk.variable not in ders:
            ders.append(unk.variable)
    # order the derivative variables like the states
    by_state = {getattr(d, "derivative", None).name: d for d in ders if getattr(d, "derivative", None) is not None}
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


def _linearize_cs(path, md, owner, at, inputs, outputs, states, state_starts, parameters, eps, cs_step,
                  structural=None) -> Linearization:
    from scipy.linalg import logm

    # each state (element) and the start variable (element) that initialises it
    starts: list[str] = []
    probs = []
    for s in states:
        nm, _, st = s.partition(":")
        st = st or state_starts.get(nm) or nm
        vs, vst = find_variable(md, nm), find_variable(md, st)
        if vs is None or vst is None:
            from cosim.fmu.info import missing_message

            probs.append(missing_message("state", nm if vs is None else st, md))
            continue
        if element_count(vs) != element_count(vst):
            probs.append(f"state {nm!r} and its start {st!r} have different sizes")
        if not settable_before_init(vst):
            probs.append(f"state {nm!r} cannot be initialised through {st!r} (causality {vst.causality!r}, initial "
                         f"{vst.initial!r}); name a settable start parameter: --state {nm}:START")
        starts.append(st)
    if probs:
        raise PlantError(f"{owner}: " + "; ".join(probs))
    s_el = _elements(md, [s.split(":")[0] for s in states])
    u_el = _elements(md, inputs)
    y_el = _elements(md, outputs)
    nx, nu, ny = len(s_el), len(u_el), len(y_el)
    known = {e[0] for e in s_el + u_el}
    unknown = sorted(set(at) - known - {s.split(":")[0] for s in states} - set(inputs))
    if unknown:
        raise PlantError(f"{owner}: operating point names {unknown} are neither the states {[e[0] for e in s_el]} "
                         f"nor inputs {[e[0] for e in u_el]}")
    inst = FMUInstance(path, owner, interface="cs", md=md)
    try:
        inst.initialize(parameters, structural=structural)
        x0 = np.array(inst.get_float([s.split(":")[0] for s in states]))
        u0 = np.array(inst.get_float(inputs)) if inputs else np.zeros(0)
        for i, (en, _v, _k) in enumerate(s_el):
            if en in at:
                x0[i] = at[en]
        for i, (en, _v, _k) in enumerate(u_el):
            if en in at:
                u0[i] = at[en]

        def group(names, vec):
            out, k = {}, 0
            for nm in names:
                v = find_variable(md, nm)
                cnt = element_count(v)
                out[nm] = vec[k:k + cnt].tolist() if (cnt > 1 or v.shape) else float(vec[k])
                k += cnt
            return out

        def evaluate(x, u):
            inst.reset()
            vals = dict(parameters)
            vals.update(group(starts, x))
            vals.update(group(inputs, u))
            inst.initialize(vals, structural=structural)
            y = np.array(inst.get_float(outputs)) if outputs else np.zeros(0)
            if inst.fmi == 2:
                inst.call("fmi2DoStep", inst.c, 0.0, cs_step, 1)
            else:
                from ctypes import byref, c_bool

                b1, b2, b3, t = c_bool(False), c_bool(False), c_bool(False), c_double(0.0)
                inst.call("fmi3DoStep", inst.c, 0.0, cs_step, c_bool(True), byref(b1), byref(b2), byref(b3), byref(t))
                if b2.value or b3.value:
                    raise PlantError(f"{owner}: fmi3DoStep stopped early during the linearisation step")
            xh = np.array(inst.get_float([s.split(":")[0] for s in states]))
            return xh, y

        Phi = np.zeros((nx, nx))
        Gam = np.zeros((nx, nu))
        C = np.zeros((ny, nx))
        D = np.zeros((ny, nu))
        for j in range(nx + nu):
            z = np.concatenate([x0, u0])
            d = eps * max(1.0, abs(z[j]))
            zp, zm = z.copy(), z.copy()
            zp[j] += d
            zm[j] -= d
            xp, yp = evaluate(zp[:nx], zp[nx:])
            xm, ym = evaluate(zm[:nx], zm[nx:])
            if j < nx:
                Phi[:, j] = (xp - xm) / (2 * d)
                C[:, j] = (yp - ym) / (2 * d)
            else:
                Gam[:, j - nx] = (xp - xm) / (2 * d)
                D[:, j - nx] = (yp - ym) / (2 * d)
    finally:
        inst.free()
    M = np.zeros((nx + nu, nx + nu))
    M[:nx, :nx] = Phi
    M[:nx, nx:] = Gam
    M[nx:, nx:] = np.eye(nu)
    L = np.real(logm(M)) / cs_step
    point = {e[0]: float(x) for e, x in zip(s_el, x0)} | {e[0]: float(x) for e, x in zip(u_el, u0)}
    return Linearization(L[:nx, :nx], L[:nx, nx:], C, D, [e[0] for e in s_el], [e[0] for e in u_el],
                         [e[0] for e in y_el], f"finite differences over one Co-Simulation step of {cs_step:g} s",
                         point)
