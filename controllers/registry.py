"""The law kinds: one record per control law, read by everything that needs to know a law's properties.

Scenario validation, the design, the macro-step advisor, the scenario generator and the recorders all read
:data:`LAW_KINDS`; a new law is one module (its :class:`~controllers.laws.AgentLaw` subclass) plus one
:class:`LawKind` record passed to :func:`register`.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class LawKind:
    """What the framework needs to know of one follower control law."""

    name: str
    observer: bool  # output feedback through a Luenberger observer (Theorem 4): needs C and L
    adaptive: bool  # carries an adaptive gain d_i (Theorem 3): needs Gamma, phi, tau
    fixed_gains: bool  # uses the designed c1, c2 (Theorems 1, 2, 4)
    logged_internals: tuple[str, ...]  # internal states recorded as channels, each a scalar per step
    default_step: float  # macro step h (s) the scenario generator uses
    theorem: str  # the bound of controllers.design that applies


LAW_KINDS: dict[str, LawKind] = {}


def register(kind: LawKind) -> LawKind:
    """Add ``kind`` to :data:`LAW_KINDS` (a name may be registered once)."""
    if kind.name in LAW_KINDS:
        raise ValueError(f"law kind {kind.name!r} is already registered")
    LAW_KINDS[kind.name] = kind
    return kind


def law_kind(name: str) -> LawKind:
    """The record of law ``name``; a clear error naming the known kinds otherwise."""
    try:
        return LAW_KINDS[name]
    except KeyError:
        raise ValueError(f"law kind {name!r} is unknown; use one of {tuple(LAW_KINDS)}") from None


for _kind in (
    LawKind("discontinuous", observer=False, adaptive=False, fixed_gains=True, logged_internals=(),
            default_step=1e-3, theorem="theorem1"),
    LawKind("static", observer=False, adaptive=False, fixed_gains=True, logged_internals=(),
            default_step=1e-3, theorem="theorem2_D1"),
    LawKind("adaptive", observer=False, adaptive=True, fixed_gains=False, logged_internals=("d",),
            default_step=1e-4, theorem="theorem3_D2"),
    LawKind("observer", observer=True, adaptive=False, fixed_gains=True, logged_internals=(),
            default_step=1e-3, theorem="theorem4"),
    LawKind("observer_adaptive", observer=True, adaptive=True, fixed_gains=False, logged_internals=("d",),
            default_step=1e-4, theorem="theorem4"),
):
    register(_kind)
