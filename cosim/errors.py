"""The framework's exceptions: one root, :class:`CosimError`, for everything cosim raises.

``except CosimError`` catches every error of the framework and of its control core (``controllers``:
graph errors of Assumption 1, design errors, ``InfeasibleLMIError`` with the solver's ``status``). The
root is defined in ``controllers.errors`` (the control core imports nothing from ``cosim``; ``except``
needs a real base class, which an ABC's virtual subclass is not) and re-exported here. Each class also
subclasses the built-in it is (``ValueError`` for bad input, ``RuntimeError`` for a failure while
running, ``OSError`` for a log that cannot be written), so callers that know only built-ins still catch it.

This module imports only the standard library and ``controllers.errors``: every part of cosim, a node
process included, may import it.
"""

from __future__ import annotations

from controllers.errors import (
    ControlError,
    CosimError,
    DesignError,
    GraphError,
    InfeasibleLMIError,
    UndetectableError,
    UnstabilizableError,
)

__all__ = ["ControlError", "CosimError", "DesignError", "GraphError", "InfeasibleLMIError", "OptionsError",
           "PlantError", "PlantTerminated", "UndetectableError", "UnstabilizableError"]


class OptionsError(CosimError, ValueError):
    """Options of a run (command-line flags, library arguments) that are invalid or do not fit together;
    the message names the option and the fix."""


class PlantError(CosimError, RuntimeError):
    """A plant failed; the message names the agent, the backend call and the reason.

    Where an FMI call failed, :attr:`function` is the FMI function (``"fmi2DoStep"``) and :attr:`status`
    its status (``"Error"``, ``"Fatal"``, ``"Discard"``, ... or ``"NULL"`` for an instantiation that
    returned no instance); both are ``None`` for failures that are not an FMI call's. :attr:`agent` is
    the plant's agent when known.
    """

    def __init__(self, message: str, *, agent: str | None = None, function: str | None = None,
                 status: str | None = None) -> None:
        super().__init__(message)
        self.agent = agent
        self.function = function
        self.status = status


class PlantTerminated(PlantError):
    """The plant asked to end the simulation (an FMU's ``terminateSimulation``): not a failure. The
    runner stops at the step that was asked for, keeps the log and reports ``agent`` and ``t``."""

    def __init__(self, message: str, agent: str | None = None, t: float = float("nan"), *,
                 function: str | None = None, status: str | None = None) -> None:
        super().__init__(message, agent=agent, function=function, status=status)
        self.t = t
