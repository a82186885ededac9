"""Fixtures of the distributed-runtime tests (helpers: ``runtime_helpers.py``)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from runtime_helpers import EXAMPLES  # noqa: E402


@pytest.fixture
def paper_observer():
    from cosim.scenario import load_scenario

    return load_scenario(EXAMPLES / "paper_observer.toml")
