"""cosim run logs: MCAP files Foxglove opens and plots (see docs/ARCHITECTURE.md, section Log).

Usage (runners / recorder)::

    from cosim.log import RunLogWriter

    with RunLogWriter("logs/run.mcap",
                      run_meta={"run_id": rid, "mode": "inprocess", "h_ns": h_ns, "steps": steps,
                                "log_every": every, "law": "adaptive"},
                      scenario_text=scenario_toml_text,      # attachment scenario.toml
                      design=design.to_dict()) as log:       # attachment design.json
        ch_y = log.channel("1", "y")                          # /agent/1/y, register once, keep the id
        ...
        # at each logging step k (t_ns = k * h_ns):
        log.write_sample(ch_y, t_ns, y)                       # np.ndarray or float; log_time = t_ns
        log.write_timing(t_ns, k, wall=..., compute=..., lateness=...)
        log.event(t_ns, "fault", "agent 3 missed a step", agent="3")   # faults, warnings
        log.event(t_ns, "stop", "horizon reached", reason="t_end")
        log.set_summary({"steps": steps, "wall_s": wall})    # metadata cosim.summary at finish
    # the file is always finished (also when the block raises: an "error" event is written first)

Signals: ``y``, ``u``, ``v`` (exchanged value), ``x`` (true state), ``d`` (adaptive gain, [d_i]).
``run_meta`` keys the analysis uses: ``h_ns``, ``steps``, ``log_every`` (1 = every step; replay
is exact only then). Chunks are 128 KiB uncompressed by default (a crash or a full disk loses at most that);
``flush()`` closes the chunk in progress, ``flush_every_s=`` does it on a wall-clock period.

Reading::

    from cosim.log import read_log, LogError
    log = read_log("logs/run.mcap")          # LogError if not an MCAP file
    t_ns, Y = log.signals("1", "y")          # int64 (k,), float64 (k, dim)
    log.agents, log.signal_names, log.timing["lateness"], log.events, log.meta, log.summary,
    log.scenario_text, log.design, log.complete, log.warnings   # truncated file: complete False
"""

from .reader import LogError, RunLog, read_log
from .schema import SAMPLE_SCHEMA_NAME, TIMING_SCHEMA_NAME
from .writer import RunLogWriter, agent_topic

__all__ = [
    "LogError",
    "RunLog",
    "RunLogWriter",
    "SAMPLE_SCHEMA_NAME",
    "TIMING_SCHEMA_NAME",
    "agent_topic",
    "read_log",
]
