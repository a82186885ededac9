"""From a validated scenario to the objects every runner uses: graph, design, law objects, plants.

This is the one place that turns scenario tables into ``controllers`` calls, so the in-process runner, the
distributed nodes and the log replay all build exactly the same laws.
"""

from __future__ import annotations

import numpy as np

from controllers.design import Design, design_containment
from controllers.graph import ContainmentGraph
from controllers.laws import AgentLaw, make_laws
from controllers.signals import LeaderSignal, SignalTerm
from cosim.plants.base import Plant
from cosim.scenario import OBSERVER_LAWS, Scenario


def _matrix_or_none(value):
    return None if value == "auto" else np.asarray(value, dtype=float)


def leader_signals(s: Scenario) -> dict[str, LeaderSignal]:
    """w_j(t) of every leader (sums of sines, cosines and constants)."""
    p = s.model_matrices()["B"].shape[1]
    out = {}
    for name in s.leaders:
        a = s.agent(name)
        terms = [SignalTerm(kind=t.kind, amplitude=t.amplitude, omega=t.omega, phase=t.phase) for t in a.input]
        out[name] = LeaderSignal(terms, p)
    return out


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
    leaders = {}
    for name in s.leaders:
        a = s.agent(name)
        v0 = np.asarray(a.v0, dtype=float) if a.v0 is not None else np.zeros(len(a.x0))
        leaders[name] = (np.asarray(a.K, dtype=float), signals[name], np.asarray(a.x0, dtype=float), v0)
    return design_containment(
        m["A"], m["B"], m["C"] if law.kind in OBSERVER_LAWS else None, graph, law.kind,
        kappa=law.kappa, phi=law.phi, tau=law.tau, leaders=leaders, t_end=s.spec.run.t_end,
        P=_matrix_or_none(d.P), K=_matrix_or_none(d.K), Gamma=_matrix_or_none(d.Gamma),
        L=_matrix_or_none(d.L), c1=law.c1, c2=law.c2, observer_poles=d.observer_poles, d0=law.d0,
    )


def build_laws(s: Scenario, design: Design, graph: ContainmentGraph | None = None) -> dict[str, AgentLaw]:
    """One law object per agent, each knowing only its own gains and neighbours."""
    graph = graph or build_graph(s)
    law = s.spec.law
    n = s.model_matrices()["A"].shape[0]
    v0 = {a.name: np.asarray(a.v0 if a.v0 is not None else np.zeros(n), dtype=float) for a in s.spec.agents}
    signals = leader_signals(s)
    leaders = {name: (np.asarray(s.agent(name).K, dtype=float), signals[name]) for name in s.leaders}
    return make_laws(law.kind, design, graph, kappa=law.kappa, phi=law.phi, tau=law.tau, d0=law.d0,
                     v0=v0, leaders=leaders)


def build_plant(s: Scenario, name: str) -> Plant:
    from cosim.plants.factory import make_plant

    a = s.agent(name)
    return make_plant(name, a.plant, s.model_matrices(), np.asarray(a.x0, dtype=float), s.base_dir,
                      leader=a.role == "leader")


def check_macro_step(s: Scenario, design: Design, graph: ContainmentGraph | None = None) -> tuple[str, str]:
    """The macro-step advisor's verdict on the scenario's h: ``("ok"|"warn"|"refuse", message)``.

    A refusal raises ``StepSizeError`` unless the scenario sets ``law.step_check = "warn"`` or ``"off"``.
    """
    from controllers.advisor import advise_step, check_step

    graph = graph or build_graph(s)
    law = s.spec.law
    if law.step_check == "off":
        return "ok", "macro-step check disabled by law.step_check = 'off'"
    advice = advise_step(design, graph, law.kind, kappa=law.kappa, d0=law.d0)
    level, message = check_step(s.spec.run.step, advice)
    if level == "refuse" and law.step_check == "refuse":
        raise StepSizeError(f"{s.path or s.name}: run.step = {s.spec.run.step:g} s: {message} "
                            "(choose a smaller run.step or a wider law.kappa; law.step_check = 'warn' runs anyway)")
    return level, message


class StepSizeError(ValueError):
    """The macro step is too large for the sampled loop to be faithful (PAPER_NOTES, sampled-data)."""


def build_plants(s: Scenario) -> dict[str, Plant]:
    """One plant per agent (instantiated once; closed by the runner)."""
    plants: dict[str, Plant] = {}
    try:
        for name in s.agent_names:
            plants[name] = build_plant(s, name)
    except BaseException:
        for p in plants.values():
            p.close()
        raise
    return plants
