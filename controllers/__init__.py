"""cosim's control-theory core: graphs, LMI design, the containment laws, leader signals, step advisor.

Pure numerics (numpy, scipy, cvxpy, python-control); no transport, FMU or logging imports.
Paper: Li, Duan, Ren, Feng, "Containment Control of Linear Multi-Agent Systems with Multiple Leaders
of Bounded Inputs Using Distributed Continuous Controllers" (equation labels as in the paper's source).
"""
from .errors import (
    ControlError,
    CosimError,
    DesignError,
    DesignWarning,
    GraphError,
    InfeasibleLMIError,
    UndetectableError,
    UnstabilizableError,
)

# the rest is resolved on first use (PEP 562): ``controllers.errors`` (the root of every cosim error,
# imported by every part of the framework, node processes included) must not load scipy and cvxpy
_EXPORTS = {
    "ContainmentGraph": "graph", "LeaderSignal": "signals", "SignalTerm": "signals",
    "leader_input_bound": "signals", "StepAdvice": "advisor", "advise_step": "advisor", "check_step": "advisor",
    "LawKind": "registry", "register": "registry", "law_kind": "registry",
    **{name: "design" for name in ("LAW_KINDS", "Design", "P_from_K", "alpha_of", "check_detectable",
                                   "check_stabilizable", "design_containment", "design_observer", "gains_from_P",
                                   "lmi_margin", "solve_lmi")},
    **{name: "laws" for name in ("AdaptiveLaw", "AgentLaw", "DiscontinuousLaw", "FollowerLaw", "FollowerSetup",
                                 "LeaderLaw", "ObserverAdaptiveLaw", "ObserverLaw", "ObserverLeaderLaw",
                                 "StateObserverLeaderLaw", "StaticLaw", "make_laws")},
}


def __getattr__(name: str):
    mod = _EXPORTS.get(name)
    if mod is None:
        raise AttributeError(f"module 'controllers' has no attribute {name!r}")
    import importlib

    return getattr(importlib.import_module(f"controllers.{mod}"), name)


__all__ = [
    "ControlError", "CosimError", "DesignError", "DesignWarning", "GraphError", "InfeasibleLMIError",
    "UndetectableError",
    "UnstabilizableError", "ContainmentGraph", "LeaderSignal", "SignalTerm", "leader_input_bound", "LAW_KINDS",
    "Design", "P_from_K", "alpha_of", "check_detectable", "check_stabilizable", "design_containment",
    "design_observer", "gains_from_P", "lmi_margin", "solve_lmi", "AdaptiveLaw", "AgentLaw", "DiscontinuousLaw",
    "LeaderLaw", "ObserverAdaptiveLaw", "ObserverLaw", "ObserverLeaderLaw", "StateObserverLeaderLaw", "StaticLaw",
    "make_laws", "FollowerLaw", "FollowerSetup", "LawKind", "register", "law_kind",
    "StepAdvice", "advise_step", "check_step",
]
