"""DataFrames from a log and their CSV / Parquet export."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from cosim.analysis import frames


def test_load_frames(syn):
    path, run = syn
    dfs = frames.load(path)
    assert {"y", "u", "v", "x", "d", "timing", "events"} <= set(dfs)
    x = dfs["x"]
    assert x.index.name == "t" and x.shape == (4001, 16)
    assert list(x.columns[:3]) == ["1.x[1]", "1.x[2]", "2.x[1]"]
    np.testing.assert_allclose(x.index.values, run.t_ns * 1e-9)
    np.testing.assert_array_equal(x["4.x[2]"].values, run.X[:, 3, 1])
    assert list(dfs["d"].columns) == [f"{f}.d" for f in run.followers]
    assert list(dfs["timing"].columns) == ["step", "wall", "compute", "lateness"]


def test_outer_join_when_agents_differ(tmp_path):
    from cosim.log import RunLogWriter

    p = tmp_path / "ragged.mcap"
    with RunLogWriter(p, run_meta={}) as w:
        for k in range(4):
            w.write_sample(w.channel("a", "y"), k * 10, np.array([k, k]))
            if k < 2:
                w.write_sample(w.channel("b", "y"), k * 10, np.array([-k]))
    y = frames.load(p)["y"]
    assert y.shape == (4, 3) and y["b.y[1]"].isna().sum() == 2


@pytest.mark.parametrize("fmt", ["csv", "parquet"])
def test_export_round_trip(syn, tmp_path, fmt):
    if fmt == "parquet":
        pytest.importorskip("pyarrow")
    path, run = syn
    paths = frames.export(path, tmp_path / fmt, fmt)
    assert {p.name for p in paths} >= {f"x.{fmt}", f"d.{fmt}", f"timing.{fmt}"}
    back = pd.read_csv(tmp_path / fmt / "x.csv", index_col="t") if fmt == "csv" else pd.read_parquet(tmp_path / fmt / "x.parquet")
    np.testing.assert_allclose(back["6.x[1]"].values, run.X[:, 5, 0], rtol=1e-15)


def test_export_rejects_unknown_format(syn, tmp_path):
    with pytest.raises(ValueError, match="csv"):
        frames.export(syn[0], tmp_path, "xlsx")


def _ten_second_log(path):
    """A 10 s log at h = 1 ms recorded every 10th step: 1001 samples per channel, like `[log] every = 10`."""
    from cosim.log import RunLogWriter

    with RunLogWriter(path, run_meta={"followers": "f", "leaders": "a"}) as w:
        chans = {a: w.channel(a, "x") for a in ("f", "a")}
        for k in range(0, 10_001, 10):
            t_ns = k * 1_000_000
            for a, c in chans.items():
                w.write_sample(c, t_ns, np.array([k, -k], dtype=float))
            w.write_timing(t_ns, k, wall=k * 1e-5, compute=1e-5, lateness=0.0)
    return path


def test_exact_time_index_lookups(tmp_path):
    """Every index value is the double nearest to k h (t_ns / 1e9): `df.loc[0.29]` finds step 290."""
    dfs = frames.load(_ten_second_log(tmp_path / "ten.mcap"))
    x = dfs["x"]
    assert x.shape == (1001, 4)
    assert x.loc[0.29, "f.x[1]"] == 290.0 and x.loc[9.99, "a.x[2]"] == -9990.0
    assert dfs["timing"].loc[0.29, "step"] == 290
    expected = [round(k * 0.01, 2) for k in range(1001)]  # the literals a user types
    assert all(x.index[i] == expected[i] for i in range(1001))
    assert all(x.loc[v, "f.x[1]"] == 1000 * v for v in (0.01, 0.07, 0.29, 0.57, 1.15, 4.35, 10.0))


def test_export_carries_names_and_units(tmp_path):
    pytest.importorskip("pyarrow")
    import json

    import pyarrow.parquet as pq

    log = _ten_second_log(tmp_path / "ten.mcap")
    frames.export(log, tmp_path / "csv", "csv")
    side = json.loads((tmp_path / "csv" / "x.csv.json").read_text())
    assert side["index"]["unit"] == "s"
    cols = {c["name"]: c for c in side["columns"]}
    assert cols["f.x[2]"]["agent"] == "f" and cols["f.x[2]"]["role"] == "follower"
    assert cols["f.x[2]"]["component"] == 2 and "component 2 of 2" in cols["f.x[2]"]["description"]
    back = pd.read_csv(tmp_path / "csv" / "x.csv", index_col="t")  # the CSV itself stays plain
    assert back.loc[0.29, "f.x[1]"] == 290.0
    timing = {c["name"]: c for c in json.loads((tmp_path / "csv" / "timing.csv.json").read_text())["columns"]}
    assert timing["compute"]["unit"] == "s" and timing["step"]["unit"] == "1"

    frames.export(log, tmp_path / "pq", "parquet")
    schema = pq.read_schema(tmp_path / "pq" / "x.parquet")
    f = schema.field("a.x[1]")
    assert f.metadata[b"unit"] == b"model units" and f.metadata[b"role"] == b"leader"
    assert schema.field("t").metadata[b"unit"] == b"s"
    assert pd.read_parquet(tmp_path / "pq" / "x.parquet").loc[0.29, "a.x[1]"] == 290.0
    ts = pq.read_schema(tmp_path / "pq" / "timing.parquet")
    assert ts.field("wall").metadata[b"unit"] == b"s"


def test_metrics_are_loaded_and_exported(tmp_path):
    """``load()`` and ``cosim export`` include the log's ``/metrics/*`` channels (issue 24)."""
    from pathlib import Path

    from cosim.analysis.metrics import write_metrics
    from cosim.inprocess import run_inprocess
    from cosim.log import read_log
    from cosim.scenario import load_scenario

    root = Path(__file__).resolve().parents[2]
    out = tmp_path / "m.mcap"
    run_inprocess(load_scenario(root / "examples" / "paper_observer.toml").with_overrides(t_end=0.5), out=out,
                  progress=False, log_finish=[write_metrics])
    log = read_log(out)
    assert ("1", "hull_distance") in log.metrics and (None, "hull_distance_max") in log.metrics
    dfs = frames.load(log)
    m = dfs["metrics"]
    assert {"1.hull_distance", "1.xi_norm", "6.hull_distance", "hull_distance_max"} <= set(m.columns)
    t, v = log.metrics[("3", "hull_distance")]
    np.testing.assert_array_equal(m["3.hull_distance"].dropna().values, v[:, 0])
    assert np.allclose(m[[f"{f}.hull_distance" for f in "123456"]].max(axis=1), m["hull_distance_max"])
    assert list(dfs["x"].columns[:2]) == ["1.x[1]", "1.x[2]"]  # 1-based, like u[1] of an FMU
    paths = frames.export(log, tmp_path / "csv")
    assert tmp_path / "csv" / "metrics.csv" in paths
    back = pd.read_csv(tmp_path / "csv" / "metrics.csv", index_col="t")
    np.testing.assert_allclose(back["3.hull_distance"].dropna().values, v[:, 0], rtol=1e-15)
