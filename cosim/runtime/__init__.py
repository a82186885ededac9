"""The distributed runtime: every plant and every controller its own process over Eclipse Zenoh.

Pieces (libcosim's nouns): :mod:`~cosim.runtime.execution` (``run_distributed``, owns the
participants), :mod:`~cosim.runtime.scheduler` (the algorithm: handshake, granted windows, pacing,
failure detection), :mod:`~cosim.runtime.recorder` (the observer: the MCAP log),
:mod:`~cosim.runtime.nodes` (plant and controller nodes, host processes),
:mod:`~cosim.runtime.protocol` (keys, messages, lifecycle; ``docs/PROTOCOL.md``),
:mod:`~cosim.runtime.transport` (the one place that calls zenoh), :mod:`~cosim.runtime.launch`
(processes). See ``docs/DISTRIBUTED.md``.
"""

from cosim.runtime.execution import DistributedStats, run_distributed
from cosim.runtime.scheduler import RunFailure

__all__ = ["DistributedStats", "RunFailure", "run_distributed"]
