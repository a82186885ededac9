"""Domain exceptions of the control core.

Every message names the thing that is wrong, where it is, and how to fix it. All classes subclass
``ValueError`` (through :class:`ControlError`) so callers that only know built-ins still catch them.

:class:`CosimError` is the root of every error of the project, this package's and the framework's
(``cosim.errors`` re-exports it and roots the framework's classes on it). It is defined here because
``controllers`` imports nothing from ``cosim``, and ``except`` matches on a class's real bases only (an
ABC's ``register`` makes ``issubclass`` true but is not seen by ``except``), so the root must be a real
base class that both packages can import.
"""
from __future__ import annotations

from collections.abc import Iterable

__all__ = [
    "CosimError",
    "ControlError",
    "GraphError",
    "DesignError",
    "MissingMapError",
    "InfeasibleLMIError",
    "UnstabilizableError",
    "UndetectableError",
    "DesignWarning",
]


class CosimError(Exception):
    """The root of every error raised by cosim and its control core: ``except CosimError`` catches them all
    (each class also subclasses the built-in it is, e.g. ``ValueError`` for bad input)."""


class ControlError(CosimError, ValueError):
    """Base class of every error raised by :mod:`controllers`."""


class GraphError(ControlError):
    """The communication graph is malformed or violates Assumption 1 of the paper.

    All problems found are collected in :attr:`problems` (one sentence each) and reported at once,
    so a scenario author can fix every edge in one pass.
    """

    def __init__(self, problems: Iterable[str], header: str = "invalid containment graph") -> None:
        self.problems: list[str] = list(problems)
        lines = "\n".join(f"  - {p}" for p in self.problems)
        super().__init__(f"{header} ({len(self.problems)} problem(s)):\n{lines}")


class DesignError(ControlError):
    """A controller design step failed (gains, LMI, observer, hand-given matrices)."""


class MissingMapError(DesignError):
    """A law handed its discrete-time maps (a scheduler's, from CONFIG) is asked to step over a period it has
    no map for: it computes no matrix exponential itself (docs/PROTOCOL.md, section 3b)."""


class InfeasibleLMIError(DesignError):
    """The LMI (7) ``A P + P A^T - 2 B B^T < 0`` (or a derived LMI) has no solution with the margin.

    :attr:`status` is the solver's status (e.g. ``"CLARABEL: infeasible"``), or ``None`` when no solver
    was involved (a hand-given P checked directly); the message says it too.
    """

    def __init__(self, message: str, status: str | None = None) -> None:
        super().__init__(message)
        self.status = status


class UnstabilizableError(DesignError):
    """``(A, B)`` is not stabilizable (PBH test), so LMI (7) has no solution (Remark 1)."""


class UndetectableError(DesignError):
    """``(C, A)`` is not detectable (PBH test), so no L makes ``A + L C`` Hurwitz (Theorem 4)."""


class DesignWarning(UserWarning):
    """A hand-given design quantity is accepted but is not exactly what the theorems assume."""
