"""Containment metrics as plottable log channels (``/metrics/...``), for Foxglove and the live view.

One implementation (:func:`containment_metrics`) serves the three places that need the metrics:
the end of a run (:func:`write_metrics`, an ``on_finish`` callback of
:class:`~cosim.log.writer.RunLogWriter`), a finished log (:func:`write_back`, ``cosim analyze
--write-back``) and the live view (:mod:`cosim.live.server`, one step at a time). Channels
(``cosim.Sample``, ``value = [metric]``):

* ``/metrics/<follower>/hull_distance``: the follower's Euclidean distance to the convex hull of the
  leaders' states (the containment objective);
* ``/metrics/<follower>/xi_norm``: ``||xi_i||`` of the containment error of eq. (change),
  ``xi_i = x_i - sum_j W_ij x_j`` with the hull weights ``W = -L1^{-1} L2`` (Lemma 1);
* ``/metrics/hull_distance_max``: the largest hull distance over the followers.

Existing channels are never changed; the metric channels are added after them.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from cosim.analysis.containment import containment_error, hull_distance, load_run

if TYPE_CHECKING:
    from cosim.log.writer import RunLogWriter

__all__ = ["HULL_DISTANCE", "XI_NORM", "HULL_DISTANCE_MAX", "containment_metrics", "metric_topics",
           "write_back", "write_metrics"]

HULL_DISTANCE = "hull_distance"
XI_NORM = "xi_norm"
HULL_DISTANCE_MAX = "hull_distance_max"


def containment_metrics(Xf: np.ndarray, Xl: np.ndarray, W: np.ndarray | None
                        ) -> tuple[np.ndarray, np.ndarray | None]:
    """``(hull distance (..., M), ||xi|| (..., M) or None)`` of followers ``Xf (..., M, n)`` and
    leaders ``Xl (..., m, n)`` (batch dimensions broadcast; ``W (M, m)`` the hull weights)."""
    Xf = np.asarray(Xf, dtype=float)
    Xl = np.asarray(Xl, dtype=float)
    dist = hull_distance(Xf, Xl[..., None, :, :])
    xi = None
    if W is not None:
        xi = np.linalg.norm(Xf - np.einsum("ij,...jn->...in", W, Xl), axis=-1)
    return dist, xi


def metric_topics(followers: list[str], with_xi: bool = True) -> list[str]:
    """The topics :func:`write_metrics` adds, in order."""
    from cosim.log.writer import metric_topic

    out = [metric_topic(f, HULL_DISTANCE) for f in followers]
    if with_xi:
        out += [metric_topic(f, XI_NORM) for f in followers]
    return out + [metric_topic(None, HULL_DISTANCE_MAX)]


def _series(source) -> tuple[np.ndarray, list[str], np.ndarray, np.ndarray | None]:
    run = load_run(source)
    if not run.followers or not run.leaders or run.t_ns.size == 0:
        raise ValueError("no followers, leaders or recorded states in the log")
    dist, _ = containment_metrics(run.Xf, run.Xl, None)
    xi = None
    if run.W is not None:
        xi = np.linalg.norm(containment_error(run.W, run.Xf, run.Xl), axis=-1)
    return run.t_ns, run.followers, dist, xi


def _write(writer_channel, write_sample, t_ns: np.ndarray, followers: list[str], dist: np.ndarray,
           xi: np.ndarray | None) -> None:
    chans = [(writer_channel(f, HULL_DISTANCE), dist[:, i]) for i, f in enumerate(followers)]
    if xi is not None:
        chans += [(writer_channel(f, XI_NORM), xi[:, i]) for i, f in enumerate(followers)]
    chans.append((writer_channel(None, HULL_DISTANCE_MAX), dist.max(axis=1)))
    for k, t in enumerate(t_ns.tolist()):
        for cid, col in chans:
            write_sample(cid, t, col[k:k + 1])


def write_metrics(writer: RunLogWriter) -> None:
    """``on_finish`` callback: read back what the writer wrote (up to the last chunk, now closed),
    compute the metrics and add them as ``/metrics/...`` channels before the file is finished."""
    from cosim.log import read_log

    writer.flush()
    t_ns, followers, dist, xi = _series(read_log(writer.path))
    _write(writer.metric_channel, writer.write_sample, t_ns, followers, dist, xi)


def write_back(path: str | Path) -> list[str]:
    """Add (or recompute) the metric channels of a finished log, in place; returns their topics.

    Every other record is copied as it is (schemas, channels, messages with their times and
    sequence numbers, attachments, metadata); the file is replaced atomically.
    """
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer

    from cosim.log import LogError, read_log
    from cosim.log._fast_chunk import install as install_fast_chunks
    from cosim.log.schema import SAMPLE_SCHEMA_NAME, encode_sample
    from cosim.log.writer import METRICS_PREFIX, metric_topic

    path = Path(path)
    rl = read_log(path)
    if not rl.complete:
        raise LogError(f"{path}: the log is not finished (truncated); write-back needs a complete log")
    t_ns, followers, dist, xi = _series(rl)
    tmp = path.with_name(f".{path.name}.write-back")
    try:
        with open(path, "rb") as src, open(tmp, "wb") as dst:
            reader = make_reader(src)
            summary = reader.get_summary()
            if summary is None:  # a finished MCAP may omit it; the copy needs its schemas and channels
                raise LogError(f"{path}: the log has no summary section; write-back needs one")
            header = reader.get_header()
            w = Writer(dst, compression=CompressionType.ZSTD)
            install_fast_chunks(w)
            w.start(profile=header.profile, library=header.library)
            sids = {sid: w.register_schema(sc.name, sc.encoding, sc.data) for sid, sc in summary.schemas.items()}
            cids = {}
            for cid, ch in sorted(summary.channels.items()):
                if ch.topic.startswith(METRICS_PREFIX + "/"):
                    continue
                cids[cid] = w.register_channel(ch.topic, ch.message_encoding, sids.get(ch.schema_id, 0),
                                               dict(ch.metadata))
            for m in reader.iter_metadata():
                w.add_metadata(m.name, dict(m.metadata))
            for a in reader.iter_attachments():
                w.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
            for _schema, ch, msg in reader.iter_messages(log_time_order=False):
                copy_cid = cids.get(ch.id)
                if copy_cid is not None:
                    w.add_message(copy_cid, msg.log_time, msg.data, msg.publish_time, msg.sequence)
            sample_sid = next(s for s, sc in summary.schemas.items() if sc.name == SAMPLE_SCHEMA_NAME)
            metric_cids: dict = {}

            def channel(agent, name):
                key = (agent, name)
                if key not in metric_cids:
                    meta = {"metric": name} | ({"agent": agent} if agent is not None else {})
                    metric_cids[key] = w.register_channel(metric_topic(agent, name), "protobuf",
                                                          sids[sample_sid], meta)
                return metric_cids[key]

            def write_sample(cid, t, values):
                w.add_message(cid, t, encode_sample(t / 1e9, np.asarray(values, dtype=np.float64)), t)

            _write(channel, write_sample, t_ns, followers, dist, xi)
            w.finish()
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return metric_topics(followers, xi is not None)
