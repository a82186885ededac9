"""Numbers the docs quote from a figure script are what the script computes (they had drifted: issue 24)."""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _script(name: str):
    spec = importlib.util.spec_from_file_location(name, ROOT / "docs" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _quoted() -> dict[int, float]:
    text = " ".join((ROOT / "docs" / "MANIPULATORS.md").read_text().split())
    m0 = re.search(r"Without delay the worst follower's hull distance is ([\d.]+)", text)
    m5 = re.search(r"a delay of 5 ms \(n = 5\) raises it to ([\d.]+)", text)
    m100 = re.search(r"\(([\d.]+) at n = 100\)", text)
    m500 = re.search(r"\(([\d.]+) at n = 500\)", text)
    assert m0 and m5 and m100 and m500, "MANIPULATORS.md no longer quotes the delay figure's numbers"
    return {0: m0.group(1), 5: m5.group(1), 100: m100.group(1), 500: m500.group(1)}


@pytest.mark.parametrize("n", [0, 5, 100, 500])
def test_manipulators_delay_numbers_match_the_script(n, tmp_path):
    """Each quoted number, to the digits it is quoted with, from a 30 s run as the script makes it."""
    fig = _script("make_delay_figure")
    from cosim.scenario import load_scenario

    quoted = _quoted()[n]
    digits = len(quoted.split(".")[1])
    base = load_scenario(ROOT / "examples" / "paper_observer.toml")
    hull, _xi = fig.measure(base, n, 30.0, tmp_path / "d.mcap")
    assert f"{hull:.{digits}f}" == quoted, f"n = {n}: the script gives {hull:.4g}, MANIPULATORS.md says {quoted}"
