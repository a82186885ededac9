"""What a run participant may send, checked where a message arrives (issue 9).

The integrity check (:mod:`cosim.runtime.integrity`) proves that a message on a key comes from that
key's one sender. These checks hold that sender to the protocol: one value per key and step, and no
step beyond what the flow control allows. A violation is a :class:`SenderError` naming the key, the
sender and the step; the receiving node fails (FAIL names it), never overwrites a value silently.
(Identical copies are re-sends after a lapsed link, ``docs/PROTOCOL.md`` section 7: dropped.)

Bounds (``docs/PROTOCOL.md``, Flow control): a plant receives ``u_i(t_k)`` only for a step whose
``y_i(t_k)`` it published; a controller receives ``y_i(t_k)`` and ``v_j(t_k)`` only for
``k <= k_next + window`` (the scheduler grants at most ``min over nodes of the last ACKed step +
window``, and the controller's own last ACKed step is below its next step ``k_next``); the
scheduler receives an ACK only up to the highest step it granted.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import Any

from cosim.runtime.protocol import ProtocolError


class SenderError(ProtocolError):
    """A message from a run participant that breaks the protocol (second value, step out of window)."""

    def __init__(self, key: str, sender: str | None, step: int, reason: str) -> None:
        self.key, self.sender, self.step = key, sender, step
        super().__init__(f"{reason}: step {step} on {key} from {sender or 'an unknown sender'}")


def check_step(key: str, sender: str | None, k: int, first: int, last: int) -> None:
    """``first <= k <= last``, else a :class:`SenderError`."""
    if k < first:
        raise SenderError(key, sender, k, f"a value for an executed step (next step {first})")
    if k > last:
        raise SenderError(key, sender, k, f"a value beyond the granted window (at most step {last})")


def duplicate(key: str, sender: str | None, k: int) -> SenderError:
    return SenderError(key, sender, k, "a second value for the same step")


def guard(handler: Callable[[str, bytes], None],
          on_bad: Callable[[str, BaseException], None]) -> Callable[[str, bytes], None]:
    """``handler`` that hands any exception it raises (a malformed message that passed the integrity
    check, or a :class:`SenderError`) to ``on_bad(key, exc)`` instead of printing a traceback."""

    def guarded(key: str, buf: bytes) -> None:
        try:
            handler(key, buf)
        except (ProtocolError, ValueError, KeyError, TypeError, IndexError, json.JSONDecodeError) as exc:
            on_bad(key, exc)

    return guarded


def describe(exc: BaseException) -> str:
    """A one-line description of why a message was refused (no traceback)."""
    if isinstance(exc, SenderError):
        return str(exc)
    return f"{type(exc).__name__}: {exc}"


def rejection_report(items: list[Any]) -> list[dict[str, Any]]:
    """JSON-ready ``[{key, sender, reason, count}]`` of :class:`~cosim.runtime.integrity.Rejection` s."""
    return [{"key": r.key, "sender": r.sender, "reason": r.reason, "count": r.count} for r in items]


__all__ = ["SenderError", "check_step", "describe", "duplicate", "guard", "rejection_report"]
