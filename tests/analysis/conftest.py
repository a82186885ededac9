"""Synthetic logs shared by the analysis tests (written once per session with the real writer)."""

from __future__ import annotations

import pytest

from cosim.analysis.synthetic import write_synthetic_log

H_NS = 1_000_000


@pytest.fixture(scope="session")
def syn(tmp_path_factory):
    """8 agents (2 leaders), 4000 steps at 1 ms, every step, all channels; xi known exactly."""
    path = tmp_path_factory.mktemp("syn") / "run.mcap"
    run = write_synthetic_log(path, steps=4000, h_ns=H_NS, decay=2.0, residual=1e-3, chunk_size=64 * 1024)
    return path, run


@pytest.fixture(scope="session")
def syn_clean(tmp_path_factory):
    """No residual: ||xi_i(t)|| = exp(-decay t) ||xi_i(0)|| exactly."""
    path = tmp_path_factory.mktemp("clean") / "run.mcap"
    run = write_synthetic_log(path, steps=3000, h_ns=H_NS, decay=2.0, residual=0.0)
    return path, run


@pytest.fixture(scope="session")
def syn3(tmp_path_factory):
    """Three leaders (the hull is a triangle)."""
    path = tmp_path_factory.mktemp("syn3") / "run.mcap"
    run = write_synthetic_log(path, steps=1500, h_ns=H_NS, leaders=3, decay=2.0)
    return path, run
