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
    assert list(x.columns[:3]) == ["1.x[0]", "1.x[1]", "2.x[0]"]
    np.testing.assert_allclose(x.index.values, run.t_ns * 1e-9)
    np.testing.assert_array_equal(x["4.x[1]"].values, run.X[:, 3, 1])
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
    assert y.shape == (4, 3) and y["b.y[0]"].isna().sum() == 2


@pytest.mark.parametrize("fmt", ["csv", "parquet"])
def test_export_round_trip(syn, tmp_path, fmt):
    if fmt == "parquet":
        pytest.importorskip("pyarrow")
    path, run = syn
    paths = frames.export(path, tmp_path / fmt, fmt)
    assert {p.name for p in paths} >= {f"x.{fmt}", f"d.{fmt}", f"timing.{fmt}"}
    back = pd.read_csv(tmp_path / fmt / "x.csv", index_col="t") if fmt == "csv" else pd.read_parquet(tmp_path / fmt / "x.parquet")
    np.testing.assert_allclose(back["6.x[0]"].values, run.X[:, 5, 0], rtol=1e-15)


def test_export_rejects_unknown_format(syn, tmp_path):
    with pytest.raises(ValueError, match="csv"):
        frames.export(syn[0], tmp_path, "xlsx")
