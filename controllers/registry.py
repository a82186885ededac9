"""The law kinds: one record per control law, read by everything that needs to know a law's properties.

Scenario validation, the design, the macro-step advisor, the law factory, the scenario generator and the
recorders all read :data:`LAW_KINDS`; a new law is one module (its :class:`~controllers.laws.AgentLaw`
subclass with a ``for_follower`` class method) plus one :class:`LawKind` record passed to :func:`register`.
A scenario names the module of a plug-in law with ``[law] module = "package.module"``: every process that
reads the scenario (the in-process runner, every node of a distributed run, the replay) imports it before
the law is built (docs/SCENARIO.md, ``[law]``).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal, overload

from .errors import DesignError

if TYPE_CHECKING:  # the registry imports no law at import time (controllers.laws imports the design, which reads this)
    from .laws import AgentLaw, FollowerSetup

__all__ = [
    "LawKind",
    "LAW_KINDS",
    "KindView",
    "register",
    "law_kind",
    "kinds_where",
    "import_law_module",
    "fixed_layer_gain",
    "adaptive_layer_gain",
]

#: the in-layer gain G_i of ``u_i = G_i K e_i`` from (c1, c2, kappa, d_i) (d_i: the adaptive gain, else None)
LayerGain = Callable[[float | None, float | None, float, float | None], float]


def fixed_layer_gain(c1: float | None, c2: float | None, kappa: float, d: float | None) -> float:
    """eq. (ssc) / (sdc) inside the boundary layer: ``u_i = (c1 + c2 / kappa) K e_i``."""
    if c1 is None or c2 is None:
        raise DesignError("the in-layer gain c1 + c2 / kappa needs the designed c1 and c2")
    return c1 + c2 / kappa


def adaptive_layer_gain(c1: float | None, c2: float | None, kappa: float, d: float | None) -> float:
    """eq. (acons) inside the boundary layer: ``u_i = (d_i + d_i^2 / kappa) K e_i``."""
    if d is None:
        raise DesignError("the in-layer gain d + d^2 / kappa needs the adaptive gain d_i")
    return d + d ** 2 / kappa


@dataclass(frozen=True)
class LawKind:
    """What the framework needs to know of one follower control law.

    ``law`` is the follower's :class:`~controllers.laws.AgentLaw` subclass, or ``"module:Class"`` naming it
    (resolved on first use, so this module imports no law); its class method ``for_follower(setup)`` builds
    one follower's law from a :class:`~controllers.laws.FollowerSetup`. Leaders run
    :class:`~controllers.laws.LeaderLaw`, or under an ``observer`` law their own observer.
    """

    name: str
    observer: bool  # output feedback through a Luenberger observer (Theorem 4): needs C and L
    adaptive: bool  # carries an adaptive gain d_i (Theorem 3): needs Gamma, phi, tau (and d0)
    fixed_gains: bool  # uses the designed c1, c2 (Theorems 1, 2, 4)
    logged_internals: tuple[str, ...]  # follower internal states recorded as channels, each a scalar per step
    default_step: float  # macro step h (s) the scenario generator uses
    theorem: str  # the key of Design.bounds that applies (Design.bounds["applies"])
    law: str | type[AgentLaw] = ""  # the follower AgentLaw class (or "module:Class")
    bound: Literal["D1", "D2"] = "D1"  # the residual-set bound the law reports (a hand-given K's P minimises it)
    in_layer_gain: LayerGain | None = None  # None: no finite in-layer gain (the sampled law chatters at any h)
    label: str = ""  # how messages name it, e.g. "static law (ssc)" (default: "<name> law")

    def __post_init__(self) -> None:
        if not self.label:
            object.__setattr__(self, "label", f"{self.name} law")

    def law_class(self) -> type[AgentLaw]:
        """The follower's AgentLaw class (imported on first use when named as ``"module:Class"``)."""
        if not isinstance(self.law, str):
            return self.law
        mod, _, attr = self.law.partition(":")
        if not mod or not attr:
            raise DesignError(f"law kind {self.name!r}: law = {self.law!r}; give the class or 'module:Class'")
        cls: type[AgentLaw] = getattr(importlib.import_module(mod), attr)
        return cls

    def build(self, setup: FollowerSetup) -> AgentLaw:
        """One follower's law (``law_class().for_follower(setup)``)."""
        return self.law_class().for_follower(setup)


LAW_KINDS: dict[str, LawKind] = {}


def register(kind: LawKind) -> LawKind:
    """Add ``kind`` to :data:`LAW_KINDS` (a name may be registered once; the same record again is a no-op)."""
    if kind.name in LAW_KINDS:
        if LAW_KINDS[kind.name] == kind:  # the same record again (a plug-in module imported twice): a no-op
            return kind
        raise DesignError(f"law kind {kind.name!r} is already registered")
    if not isinstance(kind.logged_internals, tuple) or not all(isinstance(n, str) for n in kind.logged_internals):
        raise DesignError(f"law kind {kind.name!r}: logged_internals = {kind.logged_internals!r}; "
                          "give a tuple of names")
    LAW_KINDS[kind.name] = kind
    return kind


def law_kind(name: str) -> LawKind:
    """The record of law ``name``; a clear error naming the known kinds otherwise."""
    try:
        return LAW_KINDS[name]
    except KeyError:
        raise DesignError(f"law kind {name!r} is unknown; use one of {tuple(LAW_KINDS)} (a plug-in law: "
                         "register its LawKind in the module named by the scenario's [law] module)") from None


class KindView(Sequence[str]):
    """The registered kinds with a property, read live (a kind registered later is in it); reads as a tuple."""

    def __init__(self, predicate: Callable[[LawKind], bool]) -> None:
        self._predicate = predicate

    def _names(self) -> tuple[str, ...]:
        return tuple(k for k, rec in LAW_KINDS.items() if self._predicate(rec))

    def __contains__(self, name: object) -> bool:
        rec = LAW_KINDS.get(name) if isinstance(name, str) else None
        return rec is not None and self._predicate(rec)

    def __iter__(self) -> Iterator[str]:
        return iter(self._names())

    def __len__(self) -> int:
        return len(self._names())

    @overload
    def __getitem__(self, i: int) -> str: ...
    @overload
    def __getitem__(self, i: slice) -> tuple[str, ...]: ...
    def __getitem__(self, i: int | slice) -> str | tuple[str, ...]:
        return self._names()[i]

    def __eq__(self, other: object) -> bool:
        return tuple(self) == (tuple(other) if isinstance(other, (tuple, list, KindView)) else other)

    __hash__ = None  # type: ignore[assignment]  # a live view is mutable: not hashable

    def __repr__(self) -> str:
        return repr(self._names())


def kinds_where(predicate: Callable[[LawKind], bool]) -> KindView:
    """A live view of the kinds whose record satisfies ``predicate``."""
    return KindView(predicate)


def import_law_module(module: str) -> None:
    """Import the plug-in module ``module`` (it registers its law kinds); a clear error when it cannot be."""
    try:
        importlib.import_module(module)
    except ImportError as exc:
        raise DesignError(f"cannot import the law module {module!r} ({type(exc).__name__}: {exc}); it must be "
                         "importable (on sys.path / PYTHONPATH) by every process of the run") from None


_LAWS = "controllers.laws:"
for _kind in (
    LawKind("discontinuous", observer=False, adaptive=False, fixed_gains=True, logged_internals=(),
            default_step=1e-3, theorem="theorem1", law=_LAWS + "DiscontinuousLaw", bound="D1",
            in_layer_gain=None, label="discontinuous law (sscdis)"),
    LawKind("static", observer=False, adaptive=False, fixed_gains=True, logged_internals=(),
            default_step=1e-3, theorem="theorem2_D1", law=_LAWS + "StaticLaw", bound="D1",
            in_layer_gain=fixed_layer_gain, label="static law (ssc)"),
    LawKind("adaptive", observer=False, adaptive=True, fixed_gains=False, logged_internals=("d",),
            default_step=1e-4, theorem="theorem3_D2", law=_LAWS + "AdaptiveLaw", bound="D2",
            in_layer_gain=adaptive_layer_gain, label="adaptive law (acons)"),
    LawKind("observer", observer=True, adaptive=False, fixed_gains=True, logged_internals=(),
            default_step=1e-3, theorem="theorem4", law=_LAWS + "ObserverLaw", bound="D1",
            in_layer_gain=fixed_layer_gain, label="observer-based law (sdc)"),
    LawKind("observer_adaptive", observer=True, adaptive=True, fixed_gains=False, logged_internals=("d",),
            default_step=1e-4, theorem="theorem4", law=_LAWS + "ObserverAdaptiveLaw", bound="D2",
            in_layer_gain=adaptive_layer_gain, label="adaptive observer-based law"),
):
    register(_kind)
