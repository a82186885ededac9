"""What a run returns and prints with ``--json``: the same summary for every runner."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from controllers.hull import distance_to_hull


@dataclass
class RunResult:
    steps: int
    wall_s: float
    final: dict[str, dict]
    hull_distance_final: dict[str, float]
    log_path: str | None = None
    mode: str = "inprocess"
    run_id: str = ""
    warnings: list[str] = field(default_factory=list)

    def to_json(self) -> dict:
        return asdict(self)


def final_summary(states: Mapping[str, Any], gains: Mapping[str, float | None], followers: list[str],
                  leaders: list[str]) -> tuple[dict[str, dict], dict[str, float]]:
    """``final`` ({agent: {"x", "d"}}) and each follower's distance to the leaders' hull at the end."""
    final = {name: {"x": [float(v) for v in states[name]], "d": gains.get(name)} for name in states}
    hull = np.array([states[j] for j in leaders])
    distance = {i: float(distance_to_hull(states[i], hull)) for i in followers}
    return final, distance


def result_path(path: str | Path | None) -> str | None:
    return None if path is None else str(path)
