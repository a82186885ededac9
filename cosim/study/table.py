"""The study table on disk: one Parquet part file per finished run, compacted on request.

Layout of a study folder::

    DIR/study.json          the study (name, text, factor columns, planned run ids)
    DIR/parts/RUN_ID.parquet  one row, written (temporary name, then renamed) as the run arrives
    DIR/results.parquet     the compacted table (written at the end of a study)
    DIR/logs/RUN_ID.mcap    each run's log, with study.keep_logs

A part file appears only complete (``os.replace`` is atomic), so a driver killed at any instant
leaves every finished run readable and no half row. :func:`read_table` reads ``results.parquet``
and every part file; a part file wins over the compacted row of the same run id.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import pandas as pd

from .execute import METRIC_COLUMNS

PARTS = "parts"
RESULTS = "results.parquet"
MANIFEST = "study.json"


def _typed_frame(rows: list[dict[str, Any]], factor_columns: list[str]) -> pd.DataFrame:
    """Rows as a DataFrame with fixed dtypes for the metric columns (so every part file has the same
    schema, whatever failed), factor columns first."""
    df = pd.DataFrame(rows)
    for col, kind in METRIC_COLUMNS.items():
        if col not in df:
            df[col] = None
        if kind == "float":
            df[col] = pd.to_numeric(df[col], errors="coerce").astype("float64")
        elif kind == "int":
            df[col] = pd.to_numeric(df[col], errors="coerce").astype("Int64")
        elif kind == "bool":
            df[col] = df[col].astype("boolean")
        else:
            df[col] = df[col].where(df[col].notna(), "").astype(str)
    order = ["run_id", "index", *factor_columns, *METRIC_COLUMNS, "scenario_toml"]
    return df[[c for c in order if c in df] + [c for c in df if c not in order]]


def write_row(directory: str | Path, row: dict[str, Any], factor_columns: list[str]) -> Path:
    """Write one run's row as ``parts/RUN_ID.parquet`` (atomically)."""
    parts = Path(directory) / PARTS
    parts.mkdir(parents=True, exist_ok=True)
    path = parts / f"{row['run_id']}.parquet"
    tmp = path.with_suffix(f".tmp-{os.getpid()}")
    _typed_frame([row], factor_columns).to_parquet(tmp, index=False)
    os.replace(tmp, path)
    return path


def read_table(directory: str | Path) -> pd.DataFrame:
    """The whole table of a study folder (compacted rows and part files), ordered by run index."""
    d = Path(directory)
    frames = []
    if (d / RESULTS).is_file():
        frames.append(pd.read_parquet(d / RESULTS))
    parts = sorted((d / PARTS).glob("*.parquet")) if (d / PARTS).is_dir() else []
    frames += [pd.read_parquet(p) for p in parts]
    if not frames:
        return pd.DataFrame(columns=["run_id", "index", *METRIC_COLUMNS])
    df = pd.concat(frames, ignore_index=True)
    df = df.drop_duplicates("run_id", keep="last")
    return df.sort_values("index", kind="stable").reset_index(drop=True) if "index" in df else df


def finished_ids(directory: str | Path) -> set[str]:
    """Run ids that already have a row (from the part file names and the compacted table)."""
    d = Path(directory)
    ids = {p.stem for p in (d / PARTS).glob("*.parquet")} if (d / PARTS).is_dir() else set()
    if (d / RESULTS).is_file():
        ids |= set(pd.read_parquet(d / RESULTS, columns=["run_id"])["run_id"])
    return ids


def compact(directory: str | Path) -> Path:
    """Merge every part file into ``results.parquet`` and remove the parts it now holds."""
    d = Path(directory)
    parts = sorted((d / PARTS).glob("*.parquet")) if (d / PARTS).is_dir() else []
    df = read_table(d)
    tmp = d / f"{RESULTS}.tmp-{os.getpid()}"
    df.to_parquet(tmp, index=False)
    os.replace(tmp, d / RESULTS)
    for p in parts:  # only after the merged table is in place
        p.unlink()
    return d / RESULTS


def write_manifest(directory: str | Path, manifest: dict[str, Any]) -> None:
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    tmp = d / f"{MANIFEST}.tmp-{os.getpid()}"
    tmp.write_text(json.dumps(manifest, indent=1), encoding="utf-8")
    os.replace(tmp, d / MANIFEST)


def read_manifest(directory: str | Path) -> dict[str, Any]:
    p = Path(directory) / MANIFEST
    if not p.is_file():
        raise FileNotFoundError(f"{directory}: not a study folder (no {MANIFEST}; run `cosim study run` first)")
    return json.loads(p.read_text(encoding="utf-8"))


def scenario_text(directory: str | Path, run_id: str) -> str:
    """The scenario TOML of one run, from its row."""
    df = read_table(directory)
    hit = df[df["run_id"] == run_id]
    if hit.empty:
        known = ", ".join(df["run_id"].head(5))
        raise KeyError(f"{directory}: no run {run_id!r} in the table (e.g. {known})")
    return str(hit.iloc[0]["scenario_toml"])


def is_nan(v: Any) -> bool:
    return v is None or (isinstance(v, float) and math.isnan(v)) or v is pd.NA


__all__ = ["compact", "finished_ids", "is_nan", "read_manifest", "read_table", "scenario_text", "write_manifest",
           "write_row"]
