"""Shared pieces of the study tests: one LocalCluster (two worker processes on loopback) per module."""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
STUDIES = ROOT / "examples" / "studies"


@pytest.fixture(scope="module")
def client():
    from cosim.study import dask_client

    with dask_client(workers=2) as c:
        yield c


def write_study(tmp_path: Path, body: str, base: str = "paper_static.toml", name: str = "study.toml") -> Path:
    """A study file in ``tmp_path`` whose base is one of the repository's example scenarios."""
    p = tmp_path / name
    p.write_text(f'[study]\nbase = "{(ROOT / "examples" / base).as_posix()}"\n' + body, encoding="utf-8")
    return p
