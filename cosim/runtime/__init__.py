"""The distributed runtime: every plant and every controller its own process over Eclipse Zenoh.

Pieces (libcosim's nouns): :mod:`~cosim.runtime.execution` (``run_distributed``, owns the
participants), :mod:`~cosim.runtime.scheduler` (the algorithm: handshake, granted windows, pacing,
failure detection), :mod:`~cosim.runtime.recorder` (the observer: the MCAP log),
:mod:`~cosim.runtime.nodes` (plant and controller nodes), :mod:`~cosim.runtime.host` (the process running them),
:mod:`~cosim.runtime.protocol` (keys, messages, lifecycle; ``docs/PROTOCOL.md``),
:mod:`~cosim.runtime.transport` (the one place that calls zenoh), :mod:`~cosim.runtime.launch`
(processes), :mod:`~cosim.runtime.liveness` (the failure detector's rules). See ``docs/DISTRIBUTED.md``.

The exports are resolved on first use (PEP 562): a node process imports ``cosim.runtime.host``
and must not pay for the scheduler and the MCAP writer.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from cosim.runtime.execution import DistributedOptions, DistributedStats, run_distributed
    from cosim.runtime.scheduler import RunFailure

_EXPORTS = {"DistributedOptions": "cosim.runtime.execution", "DistributedStats": "cosim.runtime.execution",
            "run_distributed": "cosim.runtime.execution", "RunFailure": "cosim.runtime.scheduler"}


def __getattr__(name: str) -> Any:
    mod = _EXPORTS.get(name)
    if mod is None:
        raise AttributeError(f"module 'cosim.runtime' has no attribute {name!r}")
    import importlib

    return getattr(importlib.import_module(mod), name)


__all__ = ["DistributedOptions", "DistributedStats", "RunFailure", "run_distributed"]
