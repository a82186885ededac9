"""Fixtures of the Foxglove tests (helpers: ``live_helpers.py``)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from live_helpers import EXAMPLES, cli  # noqa: E402


@pytest.fixture(scope="session")
def adaptive_log(tmp_path_factory) -> Path:
    """A short real run of the paper's adaptive example (followers have gains d_i), with metrics."""
    out = tmp_path_factory.mktemp("adaptive") / "adaptive.mcap"
    r = cli("run", str(EXAMPLES / "paper_adaptive.toml"), "--mode", "inprocess", "--t-end", "0.3", "--out", str(out))
    assert r.returncode == 0, r.stderr
    return out
