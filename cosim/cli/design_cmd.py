"""``cosim design``: the graph analysis and every designed quantity of a scenario, for people.

The text output is a few tables (scalars, matrices, the Theorem 1-4 bounds, the macro-step check);
``--json`` prints everything as one JSON object (the format of :meth:`controllers.design.Design.to_dict`
plus ``graph`` and ``step_check``). The LMI design and the macro-step advisor take seconds on a busy
machine: each phase is announced on stderr (with the elapsed time on a terminal), never on stdout.
"""

from __future__ import annotations

import json
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import typer

from cosim.progress import on_terminal


class Phases:
    """Progress of the design's phases on stderr: on a terminal one line rewritten with the elapsed
    seconds (a ticker thread, 0.2 s), elsewhere one plain line per phase; ``enabled=False``: nothing."""

    def __init__(self, enabled: bool = True, stream=None) -> None:
        self.stream = stream if stream is not None else sys.stderr
        self.enabled, self.tty = enabled, enabled and on_terminal(self.stream)
        self._label, self._t0 = "", 0.0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def phase(self, label: str) -> None:
        if not self.enabled:
            return
        self._label, self._t0 = label, time.monotonic()
        if not self.tty:
            print(f"cosim: {label} ...", file=self.stream, flush=True)
        elif self._thread is None:
            self._thread = threading.Thread(target=self._tick, name="design-progress", daemon=True)
            self._thread.start()

    def _tick(self) -> None:
        while not self._stop.wait(0.2):  # bounded by close(): the command's lifetime
            print(f"\rcosim: {self._label} ... {time.monotonic() - self._t0:.0f} s\033[K", end="",
                  file=self.stream, flush=True)

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            print("\r\033[K", end="", file=self.stream, flush=True)


def _num(v: Any) -> str:
    if isinstance(v, bool) or v is None:
        return str(v)
    if isinstance(v, (int, float)):
        return f"{v:.4g}"
    return str(v)


def _matrix(v: Any) -> str:
    try:
        a = np.asarray(v, dtype=float)
    except (TypeError, ValueError):  # not a numeric matrix (a list of names, a ragged list): as it is
        return ", ".join(map(str, v))
    if a.ndim == 0:
        return _num(float(a))
    a = np.atleast_2d(a)
    return "[" + "; ".join("  ".join(f"{x:.4g}" for x in row) for row in a) + "]"


def _mapping(v: dict) -> str:
    return ", ".join(f"{k}: {_num(x)}" for k, x in v.items())


def bound_rows(bounds: dict[str, Any], law: str | None) -> list[list[str]]:
    """``[bound, ||xi|| <=, rate, applies, formula or reason]`` rows of the design's bounds (``applies``:
    the theorem of ``law``; of Theorem 4, the static or the adaptive variant as the law is)."""
    from cosim.analysis.containment import _bound_rows

    applies = bounds.get("applies")
    rows = []
    for name, key, value, extra in _bound_rows(bounds):
        own = key == applies and (key != "theorem4" or not law or name.endswith("adaptive") == ("adaptive" in law))
        rate = _num(extra.get("rate")) if "rate" in extra else "-"
        rows.append([name, "-" if value is None else f"{value:.4g}", rate,
                     "yes" if own else "", str(extra.get("formula") or extra.get("reason") or "")])
    return rows


def format_design(info: dict[str, Any], scenario: Path) -> str:
    """The text of ``cosim design`` (see the module docstring)."""
    from cosim.analysis.containment import TEXT_WIDTH, _table_text, _wrap

    g = info.get("graph") or {}
    lines = [(f"design of {scenario}: law {info.get('law_kind')}, kappa {_num(info.get('kappa'))}, "
              f"{len(g.get('followers', []))} followers, {len(g.get('leaders', []))} leaders")]
    scalars, mats, maps = [], [], []
    skip = {"bounds", "graph", "step_check", "notes", "followers", "leaders", "law_kind", "kappa", "version",
            "hull_weights"}
    for k, v in info.items():
        if k in skip or v is None:  # None: not part of this law's design (L of a state-feedback law)
            continue
        if isinstance(v, dict):
            maps.append([k, _mapping(v)])
        elif isinstance(v, (list, np.ndarray)):
            mats.append([k, _matrix(v)])
        else:
            scalars.append([k, _num(v)])
    lines += ["quantities"] + _table_text(["name", "value"], scalars + mats + maps)
    if info.get("hull_weights") is not None:
        weights = zip(g.get("followers", []), info["hull_weights"], strict=True)  # a row per follower
        rows = [[f, *(f"{x:.4g}" for x in w)] for f, w in weights]
        lines += ["hull weights W = -L1^-1 L2 (Lemma 1; rows: followers, columns: leaders)"]
        lines += _table_text(["follower", *g.get("leaders", [])], rows)
    b = info.get("bounds") or {}
    if b:
        lines.append("bounds of Theorems 1-4 (applies = yes: those of this scenario's law)")
        if b.get("note"):
            lines += _wrap(b["note"], "  ")
        rows = bound_rows(b, info.get("law_kind"))
        short = [r[:4] for r in rows]
        lines += _table_text(["bound", "||xi|| <=", "rate", "applies"], short)
        for r in rows:
            if r[4]:
                lines += _wrap(f"{r[0]}: {r[4]}", "  ")
    sc = info.get("step_check") or {}
    if sc:
        lines += _wrap(f"step check: h = {_num(sc.get('h'))} s: {sc.get('level')}: {sc.get('message')}", "")
    for n in info.get("notes") or []:
        lines += _wrap(f"note: {n}", "")
    out = []
    for line in lines:  # a line still too long (a long path, a wide matrix) wraps at its own indent
        ind = line[: len(line) - len(line.lstrip())]
        out += _wrap(line.strip(), ind) if len(line) > TEXT_WIDTH else [line]
    return "\n".join(out)


def _jsonable(obj):
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    raise TypeError(type(obj).__name__)


def design_cmd(
    scenario: Path = typer.Argument(..., help="scenario TOML file"),
    as_json: bool = typer.Option(False, "--json", help="print everything as JSON"),
    t_end: float | None = typer.Option(None, "--t-end", help="override the horizon [s] (the design does not "
                                          "depend on it: gamma_j bounds the leaders' inputs over all time)"),
    step: float | None = typer.Option(None, "--step", help="override the macro step [s] for the step check"),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="announce the phases on stderr"),
) -> None:
    """Graph analysis (Assumption 1, L1, hull weights) and every designed quantity of a scenario."""
    from cosim.build import (
        NominalModelError,
        StepSizeError,
        build_design,
        build_graph,
        check_macro_step,
    )
    from cosim.cli import fail, load_or_exit
    from cosim.errors import CosimError


    s = load_or_exit(scenario, t_end, step)
    ph = Phases(progress)
    try:
        ph.phase("graph analysis and LMI design")
        graph = build_graph(s)
        d = build_design(s, graph)
        ph.phase("macro-step advisor")
        level, advice = check_macro_step(s.with_overrides(), d, graph) if s.spec.law.step_check != "off" else ("ok", "")
    except (StepSizeError, NominalModelError) as exc:  # the step check refuses: still show the design
        level, advice = "refuse", str(exc)
    except CosimError as exc:  # the graph (Assumption 1), the design, a plant's nominal model
        fail(f"{scenario}: {exc}")
    finally:
        ph.close()
    info = d.to_dict()
    info["graph"] = {"followers": s.followers, "leaders": s.leaders,
                     "laplacian": np.asarray(graph.laplacian).tolist(),
                     "L1": np.asarray(graph.L1).tolist(), "L2": np.asarray(graph.L2).tolist()}
    info["step_check"] = {"h": s.spec.run.step, "level": level, "message": advice}
    if as_json:
        typer.echo(json.dumps(info, default=_jsonable))
        return
    typer.echo(format_design(json.loads(json.dumps(info, default=_jsonable)), scenario))


def register(app: typer.Typer) -> None:
    """Add ``design`` to the ``cosim`` app."""
    app.command("design")(design_cmd)
