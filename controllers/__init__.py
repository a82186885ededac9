"""cosim's control-theory core: graphs, LMI design, the containment laws, leader signals, step advisor.

Pure numerics (numpy, scipy, cvxpy, python-control); no transport, FMU or logging imports.
Paper: Li, Duan, Ren, Feng, "Containment Control of Linear Multi-Agent Systems with Multiple Leaders
of Bounded Inputs Using Distributed Continuous Controllers" (equation labels as in the paper's source).
"""
from .errors import (
    ControlError,
    DesignError,
    DesignWarning,
    GraphError,
    InfeasibleLMIError,
    UndetectableError,
    UnstabilizableError,
)
from .graph import ContainmentGraph
from .signals import LeaderSignal, SignalTerm, leader_input_bound
from .design import (
    LAW_KINDS,
    Design,
    P_from_K,
    alpha_of,
    check_detectable,
    check_stabilizable,
    design_containment,
    design_observer,
    gains_from_P,
    lmi_margin,
    solve_lmi,
)
from .laws import (
    AdaptiveLaw,
    AgentLaw,
    DiscontinuousLaw,
    LeaderLaw,
    ObserverAdaptiveLaw,
    ObserverLaw,
    ObserverLeaderLaw,
    StaticLaw,
    make_laws,
)
from .advisor import StepAdvice, advise_step, check_step

__all__ = [
    "ControlError", "DesignError", "DesignWarning", "GraphError", "InfeasibleLMIError", "UndetectableError",
    "UnstabilizableError", "ContainmentGraph", "LeaderSignal", "SignalTerm", "leader_input_bound", "LAW_KINDS",
    "Design", "P_from_K", "alpha_of", "check_detectable", "check_stabilizable", "design_containment",
    "design_observer", "gains_from_P", "lmi_margin", "solve_lmi", "AdaptiveLaw", "AgentLaw", "DiscontinuousLaw",
    "LeaderLaw", "ObserverAdaptiveLaw", "ObserverLaw", "ObserverLeaderLaw", "StaticLaw", "make_laws",
    "StepAdvice", "advise_step", "check_step",
]
