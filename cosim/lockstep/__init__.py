"""The lockstep: the per-agent participants (:mod:`.participants`), the rule book every runner follows
(:mod:`.rules`), the one stepping loop (:mod:`.loop`, :func:`run_steps`) and a loopback host that runs
the distributed nodes in process (:mod:`.loopback`). See docs/ARCHITECTURE.md, Jacobi lockstep."""

from cosim.lockstep.loop import Lane, LoopState, StepInputs, StepObserver, lane, run_steps
from cosim.lockstep.participants import (
                                         ControllerParticipant,
                                         DivergenceError,
                                         PlantParticipant,
                                         check_finite,
                                         gather,
                                         in_neighbors,
                                         make_controllers,
                                         make_plant_participant,
                                         union_graph,
)

__all__ = ["ControllerParticipant", "DivergenceError", "Lane", "LoopState", "PlantParticipant", "StepInputs",
           "StepObserver", "check_finite", "gather", "in_neighbors", "lane", "make_controllers",
           "make_plant_participant", "run_steps", "union_graph"]
