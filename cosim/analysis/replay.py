"""Replay one agent's controller offline on the inputs recorded in its log.

The law object is rebuilt exactly as the run built it -- :func:`cosim.build.build_laws` on the
scenario text and the design (``Design.from_dict``) stored in the log -- and fed, at every recorded
step ``k``, the agent's own recorded measurement ``y_i(t_k)`` and its in-neighbours' recorded
exchanged values ``v_j(t_k)`` (in ``law.neighbors`` order), following the lockstep of
docs/ARCHITECTURE.md (``exchanged`` -> ``command`` -> ``advance``): the lockstep's one loop
(:func:`cosim.lockstep.run_steps`) over the recorded inputs (a :class:`~cosim.lockstep.StepInputs`
source, which also sets the controller participant's step counter), with the controller participant of
every runner (:mod:`cosim.lockstep.participants`, with the scenario's manipulators). Its outputs are
compared with the recorded ``u_i``, ``v_i`` and the law's logged internal states (adaptive laws: ``d_i``;
:func:`cosim.lockstep.rules.logged_internals`).

Two modes:

* ``free`` -- the law starts from its initial state and runs on its own (``advance`` with its own
  ``u``) through every step. Exact only when the log recorded every macro step (``log_every = 1``):
  then a deterministic runner must be reproduced to round-off.
* ``per-step`` -- at each recorded step the law's internal state (``d_i``, observer ``v_i``) is set
  from the log, and one ``command`` is compared. Works for any decimation, checks the command map
  but not the internal dynamics.

``auto`` (default) uses ``free`` when every step was recorded, else ``per-step``, and says so.
"""

from __future__ import annotations

import tomllib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cosim.errors import CosimError
from cosim.lockstep import Lane, LoopState, gather, run_steps
from cosim.lockstep.participants import ControllerParticipant
from cosim.lockstep.rules import logged_internals
from cosim.log import RunLog, read_log

DEFAULT_ATOL = 1e-9

__all__ = ["DEFAULT_ATOL", "ReplayError", "ReplayResult", "format_text", "rebuild_laws", "replay"]


class ReplayError(CosimError, ValueError):
    """The log lacks what a replay needs (scenario, design, channels)."""


@dataclass
class ReplayResult:
    path: str
    agent: str
    role: str
    law: str
    mode: str
    exact: bool  # free re-run over every step
    steps: int
    atol: float
    max_abs: dict[str, float]  # signal -> max |replayed - recorded|
    first_exceed_t: dict[str, float | None]
    notes: list[str] = field(default_factory=list)

    @property
    def passed(self) -> bool:
        return all(v <= self.atol for v in self.max_abs.values())

    def to_dict(self) -> dict[str, Any]:
        return {
            "path": self.path, "agent": self.agent, "role": self.role, "law": self.law, "mode": self.mode,
            "exact": self.exact, "steps": self.steps, "atol": self.atol, "passed": self.passed,
            "max_abs": self.max_abs, "first_exceed_t": self.first_exceed_t, "notes": self.notes,
        }


def _scenario(log: RunLog):
    from cosim.scenario import Scenario, ScenarioError, ScenarioModel, parse_scenario

    if not log.scenario_text:
        raise ReplayError(f"{log.path}: the log has no scenario.toml attachment; cannot rebuild the laws")
    try:
        return parse_scenario(log.scenario_text), []
    except ScenarioError as exc:
        # e.g. an FMU plant whose file is not here: the laws do not need the plants
        try:
            spec = ScenarioModel.model_validate(tomllib.loads(log.scenario_text))
        except Exception:  # noqa: BLE001
            raise ReplayError(f"{log.path}: the stored scenario is not valid: {exc}") from None
        return Scenario(spec, log.scenario_text, None), [f"scenario validation skipped ({exc.problems[0]})"]


def rebuild_laws(log: RunLog):
    """``(laws, design, scenario, notes)``: the run's law objects rebuilt from the log alone."""
    from cosim.build import build_design, build_laws

    s, notes = _scenario(log)
    design = None
    if log.design:
        from controllers.design import Design

        try:
            design = Design.from_dict(log.design)
        except (KeyError, TypeError, ValueError) as exc:
            notes.append(f"the stored design is incomplete ({exc!r}); redesigned from the scenario")
    if design is None:
        if not log.design:
            notes.append("no design.json in the log; redesigned from the scenario (may differ from the run's)")
        design = build_design(s)
    return build_laws(s, design), design, s, notes


def _aligned(log: RunLog, keys: list[tuple[str, str]]) -> tuple[np.ndarray, list[np.ndarray]]:
    series = [log.signals(a, s) for a, s in keys]
    t = series[0][0]
    if all(x[0].shape == t.shape and np.array_equal(x[0], t) for x in series[1:]):
        return t, [x[1] for x in series]
    from functools import reduce

    common = reduce(np.intersect1d, [x[0] for x in series])
    return common, [x[1][np.searchsorted(x[0], common)] for x in series]


def replay(
    source: str | Path | RunLog,
    agent: str,
    *,
    mode: str = "auto",
    atol: float = DEFAULT_ATOL,
) -> ReplayResult:
    """Re-run ``agent``'s law on the recorded inputs; see the module docstring."""
    if mode not in ("auto", "free", "per-step"):
        raise ValueError(f"replay mode {mode!r}: use 'auto', 'free' or 'per-step'")
    log = source if isinstance(source, RunLog) else read_log(source)
    agent = str(agent)
    laws, design, s, notes = rebuild_laws(log)
    if agent not in laws:
        raise ReplayError(f"{log.path}: no agent {agent!r} in the scenario (agents {list(laws)})")
    from cosim.build import build_graph
    from cosim.lockstep.participants import make_controllers

    ctrl = make_controllers(s, design, build_graph(s), laws, [agent])[agent]
    law = ctrl.law
    notes += list(log.warnings)
    kind_logged = logged_internals(s.spec.law.kind, law.role)
    logged = [name for name in kind_logged if log.has(agent, name)]  # the internal states to compare
    keys = [(agent, "y"), (agent, "u"), (agent, "v")] + [(agent, name) for name in logged]
    keys += [(j, "v") for j in ctrl.neighbors]
    missing = [f"/agent/{a}/{sg}" for a, sg in keys if not log.has(a, sg)]
    if missing:
        raise ReplayError(f"{log.path}: replay of agent {agent} needs channels {missing}, not in the log")
    t_ns, arrays = _aligned(log, keys)
    Y, U, Vown = arrays[0], arrays[1], arrays[2]
    rec_int = {name: arrays[3 + i][:, 0] for i, name in enumerate(logged)}
    first_v = 3 + len(logged)
    VN = np.stack(arrays[first_v:], axis=1) if ctrl.neighbors else np.zeros((t_ns.size, 0, Y.shape[1]))
    h_ns = log.h_ns or s.h_ns
    every_step = t_ns.size > 0 and t_ns[0] == 0 and bool(np.all(np.diff(t_ns) == h_ns))
    mode = _mode(mode, every_step, log, notes)
    exact = mode == "free" and every_step
    if s.spec.manipulators and mode == "per-step":
        notes.append("per-step check of a manipulated run: manipulators with memory (delay, loss, drop-out) see "
                     "only the recorded steps")

    T = t_ns.size
    int_keys = list(law.internals())
    for each in ctrl.laws:
        each.reset()
    inputs = _RecordedInputs(ctrl, t_ns, Y, VN, Vown, rec_int, int_keys if mode == "per-step" else None)
    observed = _Replayed(ctrl, T, U.shape[1:], Vown.shape[1:], logged)
    run_steps(inputs.lanes(mode == "free"), LoopState(1 + VN.shape[1], 0), steps=T - 1, h_ns=h_ns,
              observer=observed, inputs=inputs)

    checks = [("u", observed.u, U), ("v", observed.v, Vown)] + [(n, observed.internals[n], rec_int[n]) for n in logged]
    if mode == "per-step":
        set_from_log = [k for k in int_keys if k == "v" or k in kind_logged]
        checks = [c for c in checks if c[0] not in set_from_log]
        if set_from_log:
            notes.append(f"per-step: {', '.join(set_from_log)} set from the log at each step, so not compared")
        acts = getattr(ctrl, "acts", None)  # a multi-rate controller (cosim.multirate.HeldController)
        if acts is not None:  # elsewhere it holds values of steps the log may not have: compare where it acts
            keep = np.array([acts(int(t) // h_ns) for t in t_ns], dtype=bool)
            checks = [(name, np.asarray(rep)[keep], np.asarray(rec)[keep]) for name, rep, rec in checks]
            t_ns = t_ns[keep]
            notes.append(f"per-step check of a multi-rate controller (period {s.period_of(agent)}, phase "
                         f"{s.phase_of(agent)}): compared at the {t_ns.size} recorded steps where it acts"
                         + ("" if t_ns.size else ": nothing is checked (record every step, or steps of its own)"))
    max_abs, first = _differences(checks, t_ns, atol)
    return ReplayResult(
        path=str(log.path), agent=agent, role=law.role, law=type(law).__name__, mode=mode, exact=exact,
        steps=int(T), atol=atol, max_abs=max_abs, first_exceed_t=first, notes=notes,
    )


def _mode(mode: str, every_step: bool, log: RunLog, notes: list[str]) -> str:
    """The replay mode ``auto`` stands for (with a note), or ``mode`` (with a note when not exact)."""
    if mode == "auto":
        mode = "free" if every_step else "per-step"
        if not every_step:
            every = log.log_every
            notes.append(
                f"the log did not record every macro step (log_every = {every if every else '?'}): a free re-run "
                "is impossible; per-step check used (internal state set from the log at each recorded step; "
                "checks the command, not the internal dynamics)"
            )
    elif mode == "free" and not every_step:
        notes.append("free re-run on a log that skipped steps: NOT exact (the law advances over recorded steps only, "
                     "with h = the recorded spacing)")
    return mode


def _noop(*_args: Any) -> None:
    return None


def _no_command(_t: float, _y: Any, _V: Any) -> tuple[float, ...]:
    return ()


class _RecordedInputs:
    """The log as :func:`run_steps`' input source: the recorded ``y_i`` of the replayed agent (lane 0) and
    ``v_j`` of its in-neighbours (lanes 1..m, which only hand out their recorded value); in ``per-step``
    mode the law's internal state is set from the log at each step (``int_keys``: the law's internals)."""

    def __init__(self, ctrl: ControllerParticipant, t_ns: np.ndarray, Y: np.ndarray, VN: np.ndarray,
                 Vown: np.ndarray, rec_int: dict[str, np.ndarray], int_keys: list[str] | None) -> None:
        self.ctrl, self.Y, self.VN, self.Vown, self.rec_int, self.int_keys = ctrl, Y, VN, Vown, rec_int, int_keys
        self.t_ns: Sequence[int] = [int(t) for t in t_ns]
        self.j = 0

    def begin(self, j: int) -> None:
        self.j = j
        if self.int_keys is None:
            return
        parts = []
        for key in self.int_keys:
            if key == "v":
                parts.append(self.Vown[j])
            elif key in self.rec_int:
                parts.append([self.rec_int[key][j]])
        if parts:
            self.ctrl.law.set_state(np.concatenate([np.asarray(p, float).ravel() for p in parts]))

    def lanes(self, free: bool) -> list[Lane]:
        ctrl = self.ctrl
        m = self.VN.shape[1]

        def y() -> list[float]:
            return self.Y[self.j].tolist()  # the participants take Python floats, as in every runner

        def neighbour(r: int) -> Callable[[Any], Any]:
            return lambda _y: self.VN[self.j, r].tolist()

        own = Lane(0, gather(list(range(1, m + 1))), y, ctrl.exchanged, ctrl.command, _noop, _noop,
                   ctrl.advance if free else _noop, ctrl)
        return [own] + [Lane(1 + r, gather([]), _noop, neighbour(r), _no_command, _noop, _noop, _noop)
                        for r in range(m)]


class _Replayed:
    """The replayed agent's ``u``, ``v`` and logged internal states at every step (lane 0)."""

    def __init__(self, ctrl: ControllerParticipant, T: int, u_shape: tuple[int, ...], v_shape: tuple[int, ...],
                 logged: list[str]) -> None:
        self.ctrl, self.logged = ctrl, logged
        self.u = np.empty((T, *u_shape))
        self.v = np.empty((T, *v_shape))
        self.internals = {name: np.empty(T) for name in logged}

    def recorded(self, k: int, t_ns: int, t: float, Y: list[Any], V: list[Any], U: list[Any]) -> None:
        self.v[k] = V[0]
        self.u[k] = U[0]
        if self.logged:
            now = self.ctrl.internals()
            for name in self.logged:
                self.internals[name][k] = now[name]


def _differences(checks: list[tuple[str, Any, Any]], t_ns: np.ndarray,
                 atol: float) -> tuple[dict[str, float], dict[str, float | None]]:
    """Per signal: max |replayed - recorded| and the first time it exceeds ``atol``."""
    T = t_ns.size
    max_abs: dict[str, float] = {}
    first: dict[str, float | None] = {}
    for name, rep, rec in checks:
        with np.errstate(invalid="ignore"):
            err = np.abs(np.asarray(rep) - np.asarray(rec))
        err = np.where(np.isnan(err), np.inf, err)
        per = err.reshape(T, -1).max(axis=1) if T else np.zeros(0)
        max_abs[name] = float(per.max()) if T else 0.0
        bad = np.flatnonzero(per > atol)
        first[name] = float(t_ns[bad[0]] * 1e-9) if bad.size else None
    return max_abs, first


def format_text(r: ReplayResult) -> str:
    lines = [
        f"replay of agent {r.agent} ({r.role}, {r.law}) from {r.path}",
        f"  mode {r.mode}{' (exact: every step recorded)' if r.exact else ''}, {r.steps} steps, atol {r.atol:g}",
    ]
    for name, v in r.max_abs.items():
        ft = r.first_exceed_t[name]
        above = f"  (first above atol at t = {ft:.6g} s)" if ft is not None else ""
        lines.append(f"  {name}: max |replayed - recorded| = {v:.3e}" + above)
    for n in r.notes:
        lines.append(f"note: {n}")
    lines.append("MATCH" if r.passed else "DIFFER")
    return "\n".join(lines)
