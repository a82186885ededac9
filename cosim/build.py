"""From a validated scenario to the objects every runner uses: graph, design, law objects, plants.

This is the one place that turns scenario tables into ``controllers`` calls, so the in-process runner, the
distributed nodes and the log replay all build exactly the same laws.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from controllers.design import Design, design_containment
from controllers.graph import ContainmentGraph
from controllers.laws import AgentLaw, make_laws
from controllers.registry import law_kind
from controllers.signals import LeaderSignal, SignalTerm
from cosim.errors import CosimError
from cosim.multirate import agent_h, window_periods
from cosim.plants.base import Plant
from cosim.scenario import Scenario


def _matrix_or_none(value):
    return None if value == "auto" else np.asarray(value, dtype=float)


def autonomous_leaders(s: Scenario) -> list[str]:
    """Leaders whose plant is an FMU with no input (``inputs = []``): their motion is their own."""
    return [j for j in s.leaders if s.agent(j).plant.own_motion]


_LEADER_RUNS: dict[tuple, object] = {}


def leader_run(s: Scenario, name: str):
    """The autonomous leader FMU ``name`` run alone over the horizon: its effective input and gamma
    estimate (``cosim.plants.leader``); cached per scenario text, horizon and step."""
    from cosim.plants.fmu_files import fmu_spec
    from cosim.plants.leader import run_autonomous_leader

    key = (s.source_text, str(s.path), name, s.h_ns, s.steps)
    if key not in _LEADER_RUNS:
        m = s.model_matrices()
        plant = build_plant(s, name)
        window = int(round(fmu_spec(name, s.agent(name).plant).gamma_window * 1e9 / s.h_ns))
        try:
            _LEADER_RUNS[key] = run_autonomous_leader(plant, m["A"], m["B"], s.h_ns, s.steps, window)
        finally:
            plant.close()
    return _LEADER_RUNS[key]


def leader_gains(s: Scenario) -> dict[str, np.ndarray]:
    """K_j of every leader (zero for an autonomous leader FMU, whose u_j is its effective input)."""
    m = s.model_matrices()
    free = set(autonomous_leaders(s))
    return {j: (np.zeros((m["B"].shape[1], m["A"].shape[0])) if j in free
                else np.asarray(s.agent(j).K, dtype=float)) for j in s.leaders}


def leader_signals(s: Scenario) -> dict[str, LeaderSignal]:
    """w_j(t) of every leader (sums of sines, cosines and constants; for an autonomous leader FMU its
    estimated effective input, a tabulated array source)."""
    p = s.model_matrices()["B"].shape[1]
    free = set(autonomous_leaders(s))
    out = {}
    for name in s.leaders:
        if name in free:
            out[name] = leader_run(s, name).signal
            continue
        a = s.agent(name)
        # a sin/cos/const term has an amplitude (SignalTermSpec checks it on load)
        terms = [SignalTerm(kind=t.kind, amplitude=t.amplitude if t.amplitude is not None else 0.0, omega=t.omega,
                            phase=t.phase) for t in a.input if t.kind != "fmu"]
        analytic = LeaderSignal(terms, p)
        fmu_terms = [t for t in a.input if t.kind == "fmu"]
        out[name] = analytic if not fmu_terms else _fmu_signal(s, name, fmu_terms, analytic, p)
    return out


_SIGNAL_RUNS: dict[tuple, np.ndarray] = {}


def _fmu_signal(s: Scenario, name: str, terms, analytic: LeaderSignal, p: int) -> LeaderSignal:
    """w_j(t) with signal-FMU terms: each FMU sampled at the macro steps (cached), plus the analytic terms."""
    from cosim.plants.base import PlantError
    from cosim.plants.factory import _vendor_fmu, resolve_fmu_path
    from cosim.plants.leader import TabulatedSignal, sample_signal_fmu
    from cosim.plants.spec import FMUPlantSpec

    total = np.zeros((s.steps + 1, p))
    for k, t in enumerate(terms):
        outputs = [t.output] if isinstance(t.output, str) else list(t.output)
        if len(outputs) not in (1, p):
            raise PlantError(f"{s.path or s.name}: agents {name!r}: input[{k}].output: {len(outputs)} outputs "
                             f"for w_j of size p = {p}")
        spec = FMUPlantSpec(path=t.path, source=t.source)
        path = _vendor_fmu(name, spec, s.base_dir) if t.source else resolve_fmu_path(spec, s.base_dir)
        scale = np.atleast_1d(np.asarray(1.0 if t.amplitude is None else t.amplitude, dtype=float))
        key = (str(path), path.stat().st_mtime_ns, tuple(outputs), s.h_ns, s.steps)
        if key not in _SIGNAL_RUNS:
            _SIGNAL_RUNS[key] = sample_signal_fmu(name, path, outputs, s.h_ns, s.steps, np.ones(1))
        W = _SIGNAL_RUNS[key] * scale
        total += W if W.shape[1] == p else np.repeat(W, p, axis=1)
    return TabulatedSignal(np.arange(s.steps + 1) * (s.h_ns * 1e-9), total, base=analytic)


def build_graph(s: Scenario) -> ContainmentGraph:
    return ContainmentGraph(s.followers, s.leaders, s.spec.graph.directed_edges())


def design_model(s: Scenario) -> dict[str, np.ndarray]:
    """The nominal (A, B, C) used for design: the scenario's ``[model]``."""
    return s.model_matrices()


def build_design(s: Scenario, graph: ContainmentGraph | None = None) -> Design:
    """Every designed quantity of the scenario's law (LMI (7), c1, c2, L, bounds)."""
    graph = graph or build_graph(s)
    m = design_model(s)
    law = s.spec.law
    d = s.spec.design
    signals = leader_signals(s)
    gains = leader_gains(s)
    leaders = {}
    for name in s.leaders:
        a = s.agent(name)
        v0 = np.asarray(a.v0, dtype=float) if a.v0 is not None else np.zeros(len(a.x0))
        leaders[name] = (gains[name], signals[name], np.asarray(a.x0, dtype=float), v0)
    design = design_containment(
        m["A"], m["B"], m["C"] if law_kind(law.kind).observer else None, graph, law.kind,
        kappa=law.kappa, phi=law.phi, tau=law.tau, leaders=leaders,
        P=_matrix_or_none(d.P), K=_matrix_or_none(d.K), Gamma=_matrix_or_none(d.Gamma),
        L=_matrix_or_none(d.L), c1=law.c1, c2=law.c2, observer_poles=d.observer_poles, d0=law.d0,
        gamma_margin=d.gamma_margin, P_for_K=d.P_for_K, leader_feedback=law.leader_feedback,
    )
    for name in autonomous_leaders(s):  # stated in `cosim design` and in the log's design record
        design.notes.append(leader_run(s, name).note(name))
    return design


#: the discrete-time maps of one agent: ``{"plant": [Phi, Gamma] or None, "observer": matrix or None}``, and
#: with ``rate`` windows of other periods ``"observer_rates": {period in base steps: matrix}`` (observer laws)
ZohMaps = dict[str, dict[str, Any]]


def zoh_maps(s: Scenario, design: Design) -> ZohMaps:
    """Every agent's discrete-time maps for the run's macro step, computed once with ``scipy.linalg.expm``:
    ``"plant"`` the state-space plant's ``[Phi, Gamma]`` (``x_{k+1} = Phi x_k + Gamma u_k``; None for an FMU,
    which steps its own model) and ``"observer"`` the observer map on ``[v_k; u_k; y_k]`` over the agent's
    controller period (``period * h``, :func:`cosim.multirate.agent_h`; observer laws; else None); for an
    observer law with ``rate`` windows of other periods (:func:`cosim.multirate.window_periods`) also
    ``"observer_rates"``, the map over each such period q, ``{q: map over (q * h_ns) * 1e-9 s}``. The runners
    hand them to the plants and laws (``maps=``), the scheduler to the nodes (CONFIG's
    ``node`` section), so every runner and node steps with the same numbers and no node computes an exponential."""
    from controllers.laws import agent_observer_zoh
    from cosim.plants.registry import backend_of

    h = s.h_ns * 1e-9
    model = s.model_matrices()
    observer = law_kind(s.spec.law.kind).observer
    C, L = design.C, design.L  # an observer design has both (make_laws refuses one without)
    out: ZohMaps = {}
    for name in s.agent_names:
        spec = s.agent(name).plant
        plant = backend_of(spec).step_map(spec, model, h)
        # the observer steps over its controller's own period (cosim.multirate; period 1: h itself)
        obs = agent_observer_zoh(design.A, design.B, C, L, agent_h(s, name), measures_state(s, name)) \
            if observer and C is not None and L is not None else None
        out[name] = {"plant": plant, "observer": obs}
        rates = window_periods(s, name) if obs is not None else []
        if rates and C is not None and L is not None:  # a rate window re-times it (cosim.manipulators.rate)
            out[name]["observer_rates"] = {
                q: agent_observer_zoh(design.A, design.B, C, L, (q * s.h_ns) * 1e-9, measures_state(s, name))
                for q in rates}
    return out


def _observer_zoh_of(s: Scenario, maps: ZohMaps | None) -> dict[str, dict[float, np.ndarray]] | None:
    if maps is None:
        return None
    # keyed by the step the law is handed (agent_h; HeldController: (q * h_ns) * 1e-9 in a rate window)
    return {a: {agent_h(s, a): m["observer"], **{(q * s.h_ns) * 1e-9: M
                                                   for q, M in m.get("observer_rates", {}).items()}}
            for a, m in maps.items() if m.get("observer") is not None}


def build_laws(s: Scenario, design: Design, graph: ContainmentGraph | None = None,
               maps: ZohMaps | None = None) -> dict[str, AgentLaw]:
    """One law object per agent, each knowing only its own gains and neighbours (observers stepping with
    ``maps``, :func:`zoh_maps`, when given)."""
    graph = graph or build_graph(s)
    law = s.spec.law
    n = s.model_matrices()["A"].shape[0]
    v0 = {a.name: np.asarray(a.v0 if a.v0 is not None else np.zeros(n), dtype=float) for a in s.spec.agents}
    signals = leader_signals(s)
    gains = leader_gains(s)
    leaders = {name: (gains[name], signals[name]) for name in s.leaders}
    return make_laws(law.kind, design, graph, kappa=law.kappa, phi=law.phi, tau=law.tau, d0=law.d0,
                     v0=v0, leaders=leaders, zoh=_observer_zoh_of(s, maps))


def build_plant(s: Scenario, name: str, maps: ZohMaps | None = None) -> Plant:
    """Agent ``name``'s plant (a state-space plant stepping with ``maps[name]["plant"]`` when given)."""
    from cosim.plants.factory import make_plant

    a = s.agent(name)
    step_map = (maps or {}).get(name, {}).get("plant")
    plant = make_plant(name, a.plant, s.model_matrices(), np.asarray(a.x0, dtype=float), s.base_dir,
                       leader=a.role == "leader", zoh=None if step_map is None else {s.h_ns: step_map})
    if measures_state(s, name):
        from cosim.plants.measured import StateOutputPlant

        try:
            return StateOutputPlant(plant)
        except BaseException:
            plant.close()
            raise
    return plant


def measures_state(s: Scenario, name: str) -> bool:
    """Whether agent ``name``'s measurement is its full state: a leader under an observer law with
    ``law.leader_feedback = "state"`` (its controller applies u_j = K_j x_j + w_j; cosim.plants.measured)."""
    law = s.spec.law
    return law_kind(law.kind).observer and law.leader_feedback == "state" and s.agent(name).role == "leader"


def check_macro_step(s: Scenario, design: Design, graph: ContainmentGraph | None = None) -> tuple[str, str]:
    """The macro-step advisor's verdict on the scenario's h: ``("ok"|"warn"|"refuse", message)``.

    A refusal raises ``StepSizeError`` unless the scenario sets ``law.step_check = "warn"`` or ``"off"``.
    """

    graph = graph or build_graph(s)
    nominal = check_nominal_models(s)  # the design's model must be the plants' (before any step)
    if nominal:
        level, message = _check_step(s, design, graph)
        return "warn", "; ".join(nominal + ([message] if level != "ok" else []))
    return _check_step(s, design, graph)


def _check_step(s: Scenario, design: Design, graph: ContainmentGraph) -> tuple[str, str]:
    from controllers.advisor import advise_step, check_step

    law = s.spec.law
    if law.step_check == "off":
        return "ok", "macro-step check disabled by law.step_check = 'off'"
    if s.multirate:  # issue 27: each agent judged at its own sampling step
        from controllers.advisor_rates import advise_per_agent, check_per_agent

        periods = {a: (s.period_of(a), s.phase_of(a)) for a in s.agent_names}
        level, message = check_per_agent(advise_per_agent(design, graph, s.spec.run.step, periods, law.kind,
                                                          kappa=law.kappa, d0=law.d0))
    else:
        advice = advise_step(design, graph, law.kind, kappa=law.kappa, d0=law.d0)
        level, message = check_step(s.spec.run.step, advice)
    if level == "refuse" and law.step_check == "refuse":
        raise StepSizeError(f"{s.path or s.name}: run.step = {s.spec.run.step:g} s: {message} "
                            "(choose a smaller run.step or a wider law.kappa; law.step_check = 'warn' runs anyway)")
    return level, message


class StepSizeError(CosimError, ValueError):
    """The macro step is too large for the sampled loop to be faithful (PAPER_NOTES, sampled-data)."""


class NominalModelError(CosimError, ValueError):
    """An FMU plant's linearisation at its initial point differs from the nominal model the design uses."""


def _fmt_matrix(M: np.ndarray) -> str:
    return "[" + ", ".join("[" + ", ".join(f"{v:.6g}" for v in row) + "]" for row in np.atleast_2d(M)) + "]"


def _fmt_eigs(M: np.ndarray) -> str:
    ev = np.linalg.eigvals(np.atleast_2d(M))
    return "[" + ", ".join(f"{complex(e).real:.4g}{complex(e).imag:+.4g}j" if abs(complex(e).imag) > 1e-12
                           else f"{complex(e).real:.4g}" for e in sorted(ev, key=lambda z: (z.real, z.imag))) + "]"


def _base_and_picks(md, names: list[str]) -> tuple[list[str], list[int]]:
    """Whole variables behind a mapping (``u[1]`` -> ``u``) and the mapped elements' flat indices."""
    from cosim.fmu.info import element_count, resolve

    bases: list[str] = []
    offsets: dict[str, int] = {}
    picks: list[int] = []
    total = 0
    for nm in names:
        found = resolve(md, nm)
        if found is None:  # the plant spec check on load names every unknown variable before this runs
            raise CosimError(f"{nm!r} is not a variable of the FMU (nor an element of an FMI 3 array)")
        v, elems = found
        if v.name not in offsets:
            offsets[v.name] = total
            bases.append(v.name)
            total += element_count(v)
        picks += [offsets[v.name] + e for e in (elems if elems is not None else range(element_count(v)))]
    return bases, picks


def linearize_plant(s: Scenario, name: str):
    """The FMU plant of agent ``name`` linearised at its initial point (x0, u = 0): a ``Linearization``
    with the mapping's order (inputs, outputs). Model Exchange FMUs through their continuous states
    (initialised at x0 where x0 is applied), Co-Simulation FMUs through the mapped ``states`` (perturbed
    through their start values or initial-state parameters, read back: ``cosim.fmu.linearize``); None for
    a Co-Simulation FMU without states."""
    from dataclasses import replace

    from cosim.fmu.info import read_md
    from cosim.fmu.linearize import linearize_model, linearize_model_isolated
    from cosim.plants.factory import _x0_start, fmu_file
    from cosim.plants.fmu_files import fmu_spec

    a = s.agent(name)
    spec = fmu_spec(name, a.plant)
    path = fmu_file(name, spec, s.base_dir)
    md = read_md(path)
    if spec.structural:
        from cosim.fmu.info import apply_structural

        apply_structural(md, spec.structural)
    ins, upick = _base_and_picks(md, list(spec.inputs or []))
    outs, ypick = _base_and_picks(md, list(spec.outputs or []))
    values = {**spec.parameters, **spec.start}
    x0 = np.asarray(a.x0, dtype=float)
    opts: dict[str, Any] = dict(structural=spec.structural, event_iteration_limit=spec.event_iteration_limit,
                proceed_on_event_limit=spec.on_event_iteration_limit == "proceed")
    use_me = md.modelExchange is not None and spec.interface != "cs"
    linearize_fn = linearize_model_isolated if spec.isolate else linearize_model  # isolated plants apart too
    if use_me:
        at = None
        if spec.states and spec.apply_x0:
            x0_values = _x0_start(list(spec.states), x0, path, name, spec.structural)
            if spec.x0_at == "start":
                values = {**x0_values, **values}
            me_states = {getattr(u.variable, "derivative", None) for u in md.derivatives}
            if set(x0_values) <= {v.name for v in me_states if v is not None}:
                at = x0_values  # the continuous states themselves: linearised at x0 however x0 is applied
        lin = linearize_fn(path, at, inputs=ins, outputs=outs, parameters=values, interface="me", **opts)
    else:
        states, _ = _base_and_picks(md, list(spec.states or []))
        if not spec.states:
            return None
        at = _x0_start(list(spec.states), x0, path, name, spec.structural)
        lin = linearize_fn(path, at=at, inputs=ins, outputs=outs, states=states, parameters=values,
                              interface="cs", cs_step=min(s.spec.run.step, 1e-2), **opts)
    return replace(lin, B=lin.B[:, upick], C=lin.C[ypick, :], D=lin.D[np.ix_(ypick, upick)],
                   y0=None if lin.y0 is None else lin.y0[ypick])


def check_nominal_models(s: Scenario) -> list[str]:
    """Every FMU plant linearised at its initial point vs the nominal model its agent's control is designed
    for (``plant.nominal``, else ``[model]``), compared as models, not coordinates
    (``cosim.plants.nominal``: Markov parameters, poles, DC gain, and the operating point x' and y at x0,
    u = 0). The worst relative difference above ``plant.nominal_tolerance``: ``NominalModelError`` listing
    both models, their eigenvalues and every criterion, or with ``plant.nominal_check = "warn"`` a warning
    (returned, for the log); ``"off"`` skips the agent. When the linearisation cannot decide (a state
    perturbation that does not take, a failed FMU call) the check says so and the run goes on."""
    from cosim.plants.base import PlantError
    from cosim.plants.factory import autonomous, nominal_model
    from cosim.plants.nominal import compare
    from cosim.plants.registry import backend_of
    from cosim.plants.spec import FMUPlantSpec

    out: list[str] = []
    model = s.model_matrices()
    for name in s.agent_names:
        a = s.agent(name)
        spec = a.plant
        # here, not by the plant: the distributed runtime reports these warnings too
        out += [f"{s.path or s.name}: {w}" for w in backend_of(spec).load_warnings(name, spec, s.base_dir)]
        if not (isinstance(spec, FMUPlantSpec) and spec.checks_nominal):
            continue
        if a.role == "leader" and autonomous(spec, None, True):
            unused = [k for k, v in (("K", a.K), ("input", a.input)) if v]
            if unused:  # its motion is its own: it has no input to design for, nor to apply
                out.append(f"{s.path or s.name}: leader {name!r} is an autonomous FMU (inputs = []): its "
                           f"{' and '.join(unused)} in the scenario {'are' if len(unused) > 1 else 'is'} not used")
            continue
        where = f"{s.path or s.name}: agent {name!r}"
        try:
            lin = linearize_plant(s, name)
        except PlantError as e:
            out.append(f"{where}: plant.nominal_check cannot decide: the FMU could not be linearised ({e}); the "
                       "nominal model is not checked")
            continue
        if lin is None:
            out.append(f"{where}: plant.nominal_check: a Co-Simulation FMU without states = [...] cannot be "
                       "linearised; the nominal model is not checked")
            continue
        A, B, C, D = lin.matrices()
        An, Bn, Cn = nominal_model(spec, model)
        Dn = np.zeros((Cn.shape[0], Bn.shape[1])) if model.get("D") is None else np.asarray(model["D"], float)
        cmp = compare((A, B, C, D), (An, Bn, Cn, Dn if Dn.shape == D.shape else np.zeros_like(D)),
                      np.asarray(a.x0, dtype=float), lin.dx0, lin.y0)
        worst, err = cmp.worst
        if err <= spec.nominal_tolerance:
            continue
        msg = (f"{where}: the FMU linearised at its initial point differs from the nominal model the design uses "
               f"({worst}: relative difference {err:.3g} > plant.nominal_tolerance = {spec.nominal_tolerance:g}; "
               f"all criteria: {cmp.describe()}):\n"
               f"  FMU:     A = {_fmt_matrix(A)}, B = {_fmt_matrix(B)}, C = {_fmt_matrix(C)}; eig(A) = {_fmt_eigs(A)}"
               f"{_fmt_affine(lin)}\n"
               f"  nominal: A = {_fmt_matrix(An)}, B = {_fmt_matrix(Bn)}, C = {_fmt_matrix(Cn)}; "
               f"eig(A) = {_fmt_eigs(An)}; at x0: x' = {_fmt_matrix(An @ np.asarray(a.x0, float))}, "
               f"y = {_fmt_matrix(Cn @ np.asarray(a.x0, float))}")
        if spec.nominal_check == "refuse":
            raise NominalModelError(msg + "\n  (the FMU is not the plant the design assumes: check the FMU and "
                                    "its mapping, or give the design its model in plant.nominal or [model]; "
                                    "plant.nominal_check = 'warn' runs anyway)")
        out.append(msg + " (plant.nominal_check = 'warn': running anyway)")
    return out


def _fmt_affine(lin) -> str:
    if lin.dx0 is None or lin.y0 is None:
        return ""
    return f"; at x0: x' = {_fmt_matrix(lin.dx0)}, y = {_fmt_matrix(lin.y0)}"


def build_plants(s: Scenario, maps: ZohMaps | None = None) -> dict[str, Plant]:
    """One plant per agent (instantiated once; closed by the runner)."""
    plants: dict[str, Plant] = {}
    try:
        for name in s.agent_names:
            plants[name] = build_plant(s, name, maps)
    except BaseException:
        for p in plants.values():
            p.close()
        raise
    return plants
