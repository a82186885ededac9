"""The lockstep's rule book: the one place each rule every runner follows is written (docs/ARCHITECTURE.md).

* which macro steps are recorded (:func:`is_recorded`: every ``every``-th step and the last one);
* when a node acknowledges (:func:`ack_due`: every ``ack_every`` steps and at the last one);
* the heartbeat period of a host process (:data:`HEARTBEAT_S`);
* the signal set (:data:`SIGNALS`: ``y``, ``u``, ``v``, ``x``, then the law's logged internal states) and
  each node's record layout (:func:`plant_record_layout`, :func:`controller_record_layout`), read from
  the law kind's record (:func:`controllers.registry.law_kind`, ``logged_internals``);
* when a controller acts (:func:`controller_acts`, for multi-rate agents: every ``period`` steps from
  ``phase``; with period 1, at every step).

The in-process runner, the distributed nodes, the scheduler's recorder, replay and the protocol checker
import these instead of retyping them, so they cannot drift apart.
"""

from __future__ import annotations

from controllers.registry import law_kind
from controllers.sampling import controller_acts  # the rule of multi-rate agents, one place

__all__ = ["HEARTBEAT_S", "SIGNALS", "ack_due", "controller_acts", "controller_record_layout", "is_recorded",
           "logged_internals", "next_ack", "next_recorded", "plant_record_layout", "recorded_steps"]

#: the heartbeat period of every host process [s] (docs/PROTOCOL.md, HEARTBEAT; sent in CONFIG)
HEARTBEAT_S = 0.1

#: the signals every agent records, in channel order; the law's logged internal states follow
SIGNALS: tuple[str, ...] = ("y", "u", "v", "x")


def is_recorded(k: int, every: int, steps: int) -> bool:
    """Step ``k`` of a run of steps ``0..steps`` is recorded (logged, and checked for divergence):
    every ``every``-th step, and the last step."""
    return k % every == 0 or k == steps


def next_recorded(k: int, every: int, steps: int) -> int:
    """The first recorded step after ``k`` (``steps + 1`` when none is left)."""
    if k >= steps:
        return steps + 1
    return min(k + every - k % every, steps)


def recorded_steps(every: int, steps: int, first: int = 0, last: int | None = None) -> list[int]:
    """The recorded steps ``k`` (:func:`is_recorded`) with ``first <= k <= last`` (``last`` defaults to
    ``steps``; a run has no step beyond it), in order."""
    last = steps if last is None else min(last, steps)
    out = list(range(first + (-first) % every, last + 1, every))
    if last == steps and steps % every and steps >= first:
        out.append(steps)
    return out


def ack_due(k: int, ack_every: int, steps: int) -> bool:
    """A node acknowledges after step ``k``: every ``ack_every`` steps (``(k + 1) % ack_every == 0``) and
    at the last step ``steps`` (docs/PROTOCOL.md, ACK)."""
    return (k + 1) % ack_every == 0 or k >= steps


def next_ack(prev: int, ack_every: int, steps: int) -> int:
    """The step of the ACK that follows the ACK of step ``prev`` (:func:`ack_due`)."""
    k = prev + 1
    while k < steps and not ack_due(k, ack_every, steps):
        k += 1
    return min(k, steps)


def logged_internals(kind: str, role: str) -> tuple[str, ...]:
    """The internal states law ``kind``'s controller of an agent of ``role`` records, one scalar channel
    each (the registry's ``logged_internals``; a leader's law logs none)."""
    if role != "follower":
        return ()
    return law_kind(kind).logged_internals


def plant_record_layout(n_outputs: int, n_states: int) -> list[tuple[str, int]]:
    """A plant node's record of a recorded step: ``y`` then (a plant with states) ``x``."""
    out = [("y", int(n_outputs))]
    if n_states:
        out.append(("x", int(n_states)))
    return out


def controller_record_layout(kind: str, role: str, n_inputs: int, exchange_dim: int) -> list[tuple[str, int]]:
    """A controller node's record of a recorded step: ``u``, ``v``, then the logged internal states."""
    return [("u", int(n_inputs)), ("v", int(exchange_dim))] + [(name, 1) for name in logged_internals(kind, role)]
