"""When a sampled controller acts: the one rule of multi-rate agents, shared by the advisor (``controllers``)
and every runner (``cosim.lockstep.rules`` re-exports it)."""

from __future__ import annotations


def controller_acts(k: int, period: int = 1, phase: int = 0) -> bool:
    """A controller with sampling ``period`` (in macro steps) and ``phase`` computes a new command at step
    ``k``: ``k >= phase`` and ``(k - phase) % period == 0``. With period 1 (the single-rate lockstep) and
    phase 0: at every step."""
    return k >= phase and (k - phase) % period == 0
