"""Run logs as pandas DataFrames, and their export to CSV / Parquet.

``load(LOG)`` gives one DataFrame per signal family (``y``, ``u``, ``v``, ``x``, ``d``, ...,
``timing``, ``metrics``), indexed by the simulation time in seconds (index name ``t``), with columns
``<agent>.<signal>[<k>]``, components numbered from 1 like an FMU's variables (``u[1]``): ``1.x[1]``,
``1.x[2]``, ``2.x[1]``, ...; ``d`` has ``1.d`` .... ``metrics`` holds the log's containment metrics
(``/metrics/*``): ``<follower>.hull_distance``, ``<follower>.xi_norm`` and ``hull_distance_max``.
Agents that recorded different steps (a truncated log) are outer-joined (NaN where missing).

The index is ``t_ns / 1e9``: the double nearest to each recorded time, so ``df.loc[0.29]`` finds the
sample of t = 0.29 s (``t_ns * 1e-9`` is off by one ulp for a third of the values). Each frame's
``attrs["columns"]`` describes its columns (agent, role, signal, component, unit, description); the
export writes it as Parquet column metadata and as a ``<family>.csv.json`` sidecar next to each CSV.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

from cosim.log import RunLog, read_log

__all__ = ["export", "export_csv", "export_parquet", "load"]


def _columns(agent: str, signal: str, dim: int) -> list[str]:
    if signal == "d" and dim == 1:
        return [f"{agent}.d"]
    return [f"{agent}.{signal}[{k + 1}]" for k in range(dim)]  # 1-based, like FMU variable names


# what each signal family is (ARCHITECTURE.md: the log's channels); the scenario's linear models carry
# no physical units, so plant and controller signals are in the model's own units
_SIGNALS = {
    "y": "measured output y", "u": "control input u", "v": "exchanged value v (observer estimate or state)",
    "x": "true plant state x", "d": "adaptive coupling gain d (law (acons))",
}
_TIMING = {
    "step": ("macro step index k", "1"),
    "wall": ("wall-clock time since the first step", "s"),
    "compute": ("compute time of the step (in process: mean over the steps since the previous record)", "s"),
    "lateness": ("real-time lateness (end of step minus its deadline; > 0 = overrun)", "s"),
}
INDEX_META = {"name": "t", "description": "simulation time t_k = k h", "unit": "s"}


def _index(t_ns: np.ndarray) -> pd.Index:
    """Simulation time [s] as the nearest doubles (``t_ns / 1e9``), so exact look-ups work."""
    return pd.Index(np.asarray(t_ns, dtype=np.int64) / 1e9, name="t")


def _column_meta(log: RunLog, agent: str, signal: str, dim: int) -> list[dict[str, object]]:
    role = _roles(log).get(agent)
    what = _SIGNALS.get(signal, f"signal {signal}")
    out: list[dict[str, object]] = []
    for k, col in enumerate(_columns(agent, signal, dim)):
        comp = None if col.endswith(".d") else k + 1  # as in the column name
        desc = f"agent {agent}" + (f" ({role})" if role else "") + f": {what}"
        if comp is not None:
            desc += f", component {k + 1} of {dim} ({signal}_{{{agent},{k + 1}}})"
        out.append({"name": col, "agent": agent, "role": role, "signal": signal, "component": comp,
                    "unit": "model units" if signal != "d" else "1", "description": desc})
    if log.multirate:  # issue 27: the agent's controller period; its u, v, d are held between its updates
        from cosim.analysis.rates import column_rate_meta

        for m in out:
            m.update(column_rate_meta(log, agent, signal))
    return out


def _roles(log: RunLog) -> dict[str, str]:
    fol = (log.meta.get("followers") or "").split(",")
    lead = (log.meta.get("leaders") or "").split(",")
    return {**{a: "follower" for a in fol if a}, **{a: "leader" for a in lead if a}}


def load(source: str | Path | RunLog) -> dict[str, pd.DataFrame]:
    """One DataFrame per signal family plus ``timing`` (and ``events`` if the log has any)."""
    log = source if isinstance(source, RunLog) else read_log(source)
    out: dict[str, pd.DataFrame] = {}
    for sig in log.signal_names:
        parts = [(a, *log.signals(a, sig)) for a in log.agents if log.has(a, sig)]
        same = all(p[1].shape == parts[0][1].shape and np.array_equal(p[1], parts[0][1]) for p in parts[1:])
        if same:
            cols = [c for a, _, v in parts for c in _columns(a, sig, v.shape[1])]
            data = np.concatenate([v for _, _, v in parts], axis=1) if parts else np.zeros((0, 0))
            df = pd.DataFrame(data, index=_index(parts[0][1]), columns=cols)
        else:
            frames = [
                pd.DataFrame(v, index=_index(t), columns=_columns(a, sig, v.shape[1]))
                for a, t, v in parts
            ]
            df = pd.concat(frames, axis=1, join="outer").sort_index()
            df.index.name = "t"
        df.attrs["index"] = dict(INDEX_META)
        df.attrs["columns"] = [m for a, _, v in parts for m in _column_meta(log, a, sig, v.shape[1])]
        out[sig] = df
    tm = log.timing
    out["timing"] = pd.DataFrame(
        {"step": tm["step"], "wall": tm["wall"], "compute": tm["compute"], "lateness": tm["lateness"]},
        index=_index(tm["t_ns"]),
    )
    out["timing"].attrs["index"] = dict(INDEX_META)
    out["timing"].attrs["columns"] = [{"name": c, "description": d, "unit": u} for c, (d, u) in _TIMING.items()]
    if log.metrics:
        out["metrics"] = _metrics_frame(log)
    if log.events:
        ev = pd.DataFrame(log.events)
        out["events"] = ev.set_index("t") if "t" in ev else ev
    return out


_METRICS = {
    "hull_distance": "distance of the follower to the convex hull of the leaders' states",
    "xi_norm": "||xi_i||, the containment error of eq. (change) (xi_i = x_i - sum_j W_ij x_j)",
    "hull_distance_max": "the largest hull distance over the followers",
}


def _metrics_frame(log: RunLog) -> pd.DataFrame:
    """The ``/metrics/*`` channels: one column per (follower, metric), outer-joined on time."""
    cols, meta = [], []
    for (agent, name), (t, v) in log.metrics.items():
        col = name if agent is None else f"{agent}.{name}"
        cols.append(pd.Series(v[:, 0] if v.ndim == 2 and v.shape[1] else np.zeros(len(t)), index=_index(t), name=col))
        meta.append({"name": col, "agent": agent, "metric": name, "unit": "model units",
                     "description": (f"follower {agent}: " if agent else "") + _METRICS.get(name, name)})
    df = pd.concat(cols, axis=1, join="outer").sort_index()
    df.index.name = "t"
    df.attrs["index"] = dict(INDEX_META)
    df.attrs["columns"] = meta
    return df


def export(source: str | Path | RunLog, directory: str | Path, fmt: str = "csv") -> list[Path]:
    """Write each frame of :func:`load` to ``directory/<family>.<csv|parquet>``; returns the paths."""
    if fmt not in ("csv", "parquet"):
        raise ValueError(f"export format {fmt!r}: use 'csv' or 'parquet'")
    frames = load(source)
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, df in frames.items():
        p = d / f"{name}.{fmt}"
        meta = {"index": df.attrs.get("index"), "columns": df.attrs.get("columns")}
        if fmt == "csv":
            # a sidecar, not a comment line: the CSV stays readable by every CSV reader as it is
            df.to_csv(p)
            if meta["columns"]:
                p.with_name(p.name + ".json").write_text(json.dumps(meta, indent=1) + "\n", encoding="utf-8")
        else:
            if name == "events":  # free-form fields: keep them readable in any engine
                df = df.astype({c: "string" for c in df.columns if df[c].dtype == object})
            _write_parquet(df, p, meta)
        paths.append(p)
    return paths


def _write_parquet(df: pd.DataFrame, path: Path, meta: dict) -> None:
    """Parquet with each column's description and unit as Arrow field metadata (``description``,
    ``unit``, ``agent``, ``signal``, ``component``) and the whole description under ``cosim``."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    df = df.copy()
    df.attrs = {}  # pandas would serialise attrs itself; the metadata goes into the fields below
    table = pa.Table.from_pandas(df)
    by_name = {m["name"]: m for m in (meta.get("columns") or [])}
    if meta.get("index"):
        by_name["t"] = meta["index"]
    fields = []
    for f in table.schema:
        m = by_name.get(f.name)
        if m:
            f = f.with_metadata({str(k): "" if v is None else str(v) for k, v in m.items()})
        fields.append(f)
    schema = pa.schema(fields, metadata={**(table.schema.metadata or {}),
                                         b"cosim": json.dumps(meta).encode()})
    pq.write_table(table.cast(schema), path)


def export_csv(source: str | Path | RunLog, directory: str | Path) -> list[Path]:
    return export(source, directory, "csv")


def export_parquet(source: str | Path | RunLog, directory: str | Path) -> list[Path]:
    """Parquet export (needs pyarrow, the ``parquet`` extra)."""
    try:
        import pyarrow  # noqa: F401
    except ImportError:
        raise ImportError("Parquet export needs pyarrow: pip install 'cosim[parquet]'") from None
    return export(source, directory, "parquet")
