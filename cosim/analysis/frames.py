"""Run logs as pandas DataFrames, and their export to CSV / Parquet.

``load(LOG)`` gives one DataFrame per signal family (``y``, ``u``, ``v``, ``x``, ``d``, ...,
``timing``), indexed by the simulation time in seconds (index name ``t``), with columns
``<agent>.<signal>[<k>]`` (``1.x[0]``, ``1.x[1]``, ``2.x[0]``, ...; ``d`` has ``1.d`` ...).
Agents that recorded different steps (a truncated log) are outer-joined (NaN where missing).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from cosim.log import RunLog, read_log

__all__ = ["export", "export_csv", "export_parquet", "load"]


def _columns(agent: str, signal: str, dim: int) -> list[str]:
    if signal == "d" and dim == 1:
        return [f"{agent}.d"]
    return [f"{agent}.{signal}[{k}]" for k in range(dim)]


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
            df = pd.DataFrame(data, index=pd.Index(parts[0][1] * 1e-9, name="t"), columns=cols)
        else:
            frames = [
                pd.DataFrame(v, index=pd.Index(t * 1e-9, name="t"), columns=_columns(a, sig, v.shape[1]))
                for a, t, v in parts
            ]
            df = pd.concat(frames, axis=1, join="outer").sort_index()
            df.index.name = "t"
        out[sig] = df
    tm = log.timing
    out["timing"] = pd.DataFrame(
        {"step": tm["step"], "wall": tm["wall"], "compute": tm["compute"], "lateness": tm["lateness"]},
        index=pd.Index(tm["t_ns"] * 1e-9, name="t"),
    )
    if log.events:
        ev = pd.DataFrame(log.events)
        out["events"] = ev.set_index("t") if "t" in ev else ev
    return out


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
        if fmt == "csv":
            df.to_csv(p)
        else:
            if name == "events":  # free-form fields: keep them readable in any engine
                df = df.astype({c: "string" for c in df.columns if df[c].dtype == object})
            df.to_parquet(p)
        paths.append(p)
    return paths


def export_csv(source: str | Path | RunLog, directory: str | Path) -> list[Path]:
    return export(source, directory, "csv")


def export_parquet(source: str | Path | RunLog, directory: str | Path) -> list[Path]:
    """Parquet export (needs pyarrow, the ``parquet`` extra)."""
    try:
        import pyarrow  # noqa: F401
    except ImportError:
        raise ImportError("Parquet export needs pyarrow: pip install 'cosim[parquet]'") from None
    return export(source, directory, "parquet")
