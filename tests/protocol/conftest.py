"""Fixtures of the protocol-checker tests (helpers: ``protocol_helpers.py``)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from protocol_helpers import EXAMPLES  # noqa: E402


@pytest.fixture
def short_observer():
    """The paper's observer example cut to 30 steps (h = 1 ms): windows, holds and the last step."""
    from cosim.scenario import load_scenario

    return load_scenario(EXAMPLES / "paper_observer.toml").with_overrides(t_end=0.03)
