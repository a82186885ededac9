"""Containment analysis of a run, from its MCAP log alone.

Everything here is computed from what the log holds: the recorded signals, the scenario text
(attachment ``scenario.toml``: the agents' roles, the graph) and the design (attachment
``design.json``: ``hull_weights``, ``bounds``, ...). Missing pieces are tolerated and reported.

Quantities (paper: Li, Duan, Ren, Feng):

* the containment error of eq. (change), ``xi = x_f + (L1^{-1} L2 (x) I_n) x_l``; with the hull
  weights ``W = -L1^{-1} L2`` (Lemma 1, rows in the simplex) ``xi_i = x_i - sum_j W_ij x_j``;
* each follower's Euclidean distance to the convex hull of the leaders' states,
  ``min ||x_i - X_l lambda||`` over the simplex (the containment objective itself; ``xi = 0``
  implies distance 0, not conversely);
* the adaptive gains ``d_i`` of law (acons) (final, max), the residual sets of Theorems 2 and 3
  against the observed ``||xi||``, the run's timing and its events.

The *transient* is by default the first 20 % of the horizon (:data:`DEFAULT_TRANSIENT_FRACTION`);
post-transient figures are over ``t >= t0 + transient``. The *tolerance band* (default
:data:`DEFAULT_TOL`) gives the time a follower's hull distance entered ``[0, tol]`` and stayed.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from functools import reduce
from pathlib import Path
from typing import Any

import numpy as np

from cosim.analysis.rates import annotate_followers, mark_bounds, rates_lines, rates_section
from cosim.analysis.textfmt import TEXT_WIDTH
from cosim.analysis.textfmt import table_text as _table_text
from cosim.analysis.textfmt import wrap as _wrap
from cosim.log import RunLog, read_log

# the boundary-layer laws leave a residual (Theorems 2-4): with the paper's kappa = 0.1 it is ~0.01-0.03,
# so a band of 0.05 says 'inside the hull up to the layer'; pass --tol for a stricter question
DEFAULT_TOL = 5e-2
DEFAULT_TRANSIENT_FRACTION = 0.2

__all__ = [
    "DEFAULT_TOL",
    "DEFAULT_TRANSIENT_FRACTION",
    "Analysis",
    "RunData",
    "analyze",
    "containment_error",
    "entered_band",
    "format_text",
    "hull_distance",
    "load_run",
    "segment_distance",
]


# ------------------------------------------------------------------------------------------------
# geometry


def segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance of points ``p`` to the segments ``[a, b]`` (all ``(..., n)``, broadcast)."""
    ab = b - a
    ap = p - a
    den = np.einsum("...i,...i->...", ab, ab)
    num = np.einsum("...i,...i->...", ap, ab)
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.where(den > 0, num / np.where(den > 0, den, 1.0), 0.0)
    s = np.clip(s, 0.0, 1.0)
    return np.linalg.norm(ap - s[..., None] * ab, axis=-1)


def hull_distance(points: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    """Euclidean distance of ``points`` (``(..., n)``) to conv(``vertices``) (``(..., m, n)``).

    Batch dimensions broadcast (one hull per sample, several followers per hull: pass
    ``points (T, M, n)`` and ``vertices (T, 1, m, n)``). Exact closed forms for one leader (a point)
    and two leaders (projection onto a segment); otherwise the exact vectorised face enumeration of
    :func:`controllers.hull.distance_to_hull` (Caratheodory; a projected-gradient QP beyond 10
    leaders).
    """
    x = np.asarray(points, dtype=float)
    V = np.asarray(vertices, dtype=float)
    m = V.shape[-2]
    if m == 1:
        return np.linalg.norm(x - V[..., 0, :], axis=-1)
    if m == 2:
        return segment_distance(x, V[..., 0, :], V[..., 1, :])
    from controllers.hull import distance_to_hull

    return distance_to_hull(x, V)


def containment_error(W: np.ndarray, Xf: np.ndarray, Xl: np.ndarray) -> np.ndarray:
    """``xi`` of eq. (change): ``xi_i = x_i - sum_j W_ij x_j`` with ``W = -L1^{-1} L2``.

    ``Xf (T, M, n)``, ``Xl (T, N-M, n)``, ``W (M, N-M)``; returns ``(T, M, n)``.
    """
    return Xf - np.einsum("ij,tjn->tin", W, Xl)


def entered_band(t: np.ndarray, values: np.ndarray, tol: float) -> float | None:
    """First time after which ``values <= tol`` holds to the end; None if it never settles."""
    if values.size == 0:
        return None
    outside = np.flatnonzero(~(values <= tol))
    if outside.size == 0:
        return float(t[0])
    last = outside[-1]
    if last == values.size - 1:
        return None
    return float(t[last + 1])


# ------------------------------------------------------------------------------------------------
# the run, as aligned arrays


@dataclass
class RunData:
    """A log's signals aligned on the steps every used channel recorded."""

    log: RunLog
    followers: list[str]
    leaders: list[str]
    t_ns: np.ndarray  # (T,)
    X: np.ndarray  # (T, N, n) followers then leaders; the state signal below
    state_signal: str  # "x" (true state) or "y" (measurement used as the state)
    W: np.ndarray | None  # (M, N-M) hull weights
    W_source: str
    d: dict[str, tuple[np.ndarray, np.ndarray]]  # follower -> (t_ns, d)
    horizon_ns: int | None
    h_ns: int | None
    log_every: int | None
    warnings: list[str] = field(default_factory=list)

    @property
    def t(self) -> np.ndarray:
        return self.t_ns / 1e9  # the nearest doubles (frames.load uses the same index)

    @property
    def M(self) -> int:
        return len(self.followers)

    @property
    def Xf(self) -> np.ndarray:
        return self.X[:, : self.M]

    @property
    def Xl(self) -> np.ndarray:
        return self.X[:, self.M :]

    @property
    def design(self) -> dict[str, Any]:
        return self.log.design or {}


def _parse_scenario(text: str | None) -> dict[str, Any] | None:
    if not text:
        return None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError:
        return None


def roles(log: RunLog) -> tuple[list[str], list[str], list[str]]:
    """``(followers, leaders, warnings)`` in scenario order, from the scenario text in the log
    (agents default to ``follower``), else from the run metadata, else guessed from the channels
    (agents with an adaptive gain ``d`` are followers)."""
    warns: list[str] = []
    scen = _parse_scenario(log.scenario_text)
    if scen is not None and isinstance(scen.get("agents"), list):
        fol: list[str] = []
        lead: list[str] = []
        for a in scen["agents"]:
            name = str(a.get("name"))
            (lead if a.get("role", "follower") == "leader" else fol).append(name)
        if fol and lead:
            return fol, lead, warns
    if log.scenario_text is not None and scen is None:
        warns.append(f"{log.path}: the scenario.toml attachment is not valid TOML")
    mf, ml = log.meta.get("followers"), log.meta.get("leaders")
    if mf and ml:
        return mf.split(","), ml.split(","), warns
    fol = [a for a in log.agents if log.has(a, "d")]
    lead = [a for a in log.agents if a not in fol]
    warns.append(f"{log.path}: no agent roles in the log; guessed followers {fol} (they have a gain d)")
    return fol, lead, warns


def _hull_weights(log: RunLog, followers: list[str], leaders: list[str]) -> tuple[np.ndarray | None, str, list[str]]:
    W = (log.design or {}).get("hull_weights")
    if W is not None:
        W = np.asarray(W, dtype=float)
        if W.shape == (len(followers), len(leaders)):
            return W, "design.hull_weights", []
        warn = [f"{log.path}: design.hull_weights has shape {W.shape}, expected "
                f"({len(followers)}, {len(leaders)}); recomputed from the graph"]
    else:
        warn = []
    scen = _parse_scenario(log.scenario_text)
    if scen and isinstance(scen.get("graph"), dict):
        try:
            from controllers.graph import ContainmentGraph

            g = scen["graph"]
            edges = [(str(a), str(b)) for a, b in g.get("edges", [])]
            for a, b in g.get("undirected", []):
                edges += [(str(a), str(b)), (str(b), str(a))]
            return ContainmentGraph(followers, leaders, edges).hull_weights, "scenario graph", warn
        except Exception as e:  # noqa: BLE001
            warn.append(f"{log.path}: hull weights unavailable ({e}); xi not computed")
            return None, "", warn
    warn.append(f"{log.path}: no hull weights in the design and no graph in the scenario; xi not computed")
    return None, "", warn


def _align(arrays: list[np.ndarray]) -> tuple[np.ndarray, list[np.ndarray]]:
    """Common time stamps of several sorted t_ns arrays, and each array's indices of them."""
    if all(a.shape == arrays[0].shape and np.array_equal(a, arrays[0]) for a in arrays[1:]):
        return arrays[0], [np.arange(arrays[0].size)] * len(arrays)
    common = reduce(np.intersect1d, arrays)
    return common, [np.searchsorted(a, common) for a in arrays]


def load_run(source: str | Path | RunLog) -> RunData:
    """Read a log (or take a :class:`RunLog`) and align the state and gain signals."""
    log = source if isinstance(source, RunLog) else read_log(source)
    warns = list(log.warnings)
    followers, leaders, w = roles(log)
    warns += w
    agents = followers + leaders
    missing = [a for a in agents if not (log.has(a, "x") or log.has(a, "y"))]
    # a log that ends early (a crash, a failed run) lacks channels because they were never written:
    # the graph is not at fault, so it is not checked against what is left
    cut_short = bool(missing) and (not log.complete or str((log.summary or {}).get("status")) in ("failed",
                                                                                                   "interrupted"))
    if cut_short:
        warns.append(f"{log.path}: {log_end(log)}; agents {missing} have no samples in it (left out; xi is not "
                     "computed and the graph is not checked against the agents left)")
    elif missing:
        warns.append(f"{log.path}: agents {missing} have no x or y channel; left out")
    if missing:
        followers = [a for a in followers if a not in missing]
        leaders = [a for a in leaders if a not in missing]
        agents = followers + leaders
    use_x = all(log.has(a, "x") for a in agents)
    sig = "x" if use_x else "y"
    if not use_x:
        warns.append(f"{log.path}: not every agent logged its true state x; the measurement y is used as the state")
    series = [log.signals(a, sig) for a in agents]
    dser = {f: log.signals(f, "d") for f in followers if log.has(f, "d")}
    times = [s[0] for s in series] + [s[0] for s in dser.values()]
    if times:
        t_common, idx = _align(times)
        longest = max(t.size for t in times)
        if t_common.size < longest:
            last = t_common[-1] * 1e-9 if t_common.size else float("nan")
            warns.append(
                f"{log.path}: channels recorded different steps ({longest} vs {t_common.size} in common); "
                f"analysed the common steps, up to t = {last:g} s"
            )
        dims = {s[1].shape[1] for s in series}
        if len(dims) != 1:
            raise ValueError(f"{log.path}: the agents' {sig} signals have different dimensions {sorted(dims)}")
        X = np.stack([s[1][i] for s, i in zip(series, idx[: len(series)], strict=True)], axis=1)
        dd = {f: (t_common, v[1][i][:, 0]) for (f, v), i in zip(dser.items(), idx[len(series) :], strict=True)}
    else:
        t_common, X, dd = np.zeros(0, np.int64), np.zeros((0, 0, 0)), {}
    W, wsrc, w = _hull_weights(log, followers, leaders) if not cut_short else (None, "", [])
    warns += w
    h_ns = log.h_ns
    horizon = None
    try:
        if "t_end" in log.meta:
            horizon = round(float(log.meta["t_end"]) * 1e9)
        elif h_ns and "steps" in log.meta:
            horizon = h_ns * int(log.meta["steps"])
    except ValueError:
        horizon = None
    return RunData(log, followers, leaders, t_common, X, sig, W, wsrc, dd, horizon, h_ns, log.log_every, warns)


# ------------------------------------------------------------------------------------------------
# the analysis


@dataclass
class Analysis:
    """The result of :func:`analyze`; ``to_dict()`` is JSON-ready."""

    path: str
    run: dict[str, Any]
    containment: dict[str, Any]
    followers: dict[str, dict[str, Any]]
    gains: dict[str, dict[str, Any]]
    bounds: list[dict[str, Any]]
    timing: dict[str, Any]
    events: dict[str, Any]
    summary: dict[str, Any] | None
    warnings: list[str]
    # arrays for plots/reports (not in to_dict)
    series: dict[str, np.ndarray] = field(default_factory=dict, repr=False)
    # containment per manipulation window (cosim.analysis.manipulation; empty for an unmanipulated run)
    manipulation: list[dict[str, Any]] = field(default_factory=list)
    # the horizon-independent verdict (cosim.analysis.ultimate.verdict); empty without followers/leaders
    verdict: dict[str, Any] = field(default_factory=dict)
    # multi-rate runs: each agent's period and update instants (cosim.analysis.rates; empty: single rate)
    rates: dict[str, Any] = field(default_factory=dict)

    @property
    def contained(self) -> bool:
        return bool(self.verdict.get("contained", False))

    @property
    def entry_time_s(self) -> float | None:
        return self.verdict.get("entry_time_s")

    def to_dict(self) -> dict[str, Any]:
        return _clean(
            {
                "path": self.path,
                "contained": self.contained,
                "entry_time_s": self.entry_time_s,
                "verdict": self.verdict,
                "run": self.run,
                "containment": self.containment,
                "followers": self.followers,
                "gains": self.gains,
                "bounds": self.bounds,
                "timing": self.timing,
                "events": self.events,
                "summary": self.summary,
                "warnings": self.warnings,
                "manipulation": self.manipulation,
                **({"rates": self.rates} if self.rates else {}),
            }
        )


def _clean(o: Any) -> Any:
    """JSON-ready: numpy to Python, non-finite floats to None."""
    if isinstance(o, dict):
        return {str(k): _clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_clean(v) for v in o]
    if isinstance(o, np.ndarray):
        return _clean(o.tolist())
    if isinstance(o, np.generic):
        o = o.item()
    if isinstance(o, float) and not math.isfinite(o):
        return None
    return o


def _fmax(a: np.ndarray) -> float | None:
    return float(np.max(a)) if a.size else None


def _stats(a: np.ndarray) -> dict[str, float | None]:
    if a.size == 0:
        return {"mean": None, "p50": None, "p99": None, "max": None}
    q = np.percentile(a, [50, 99])
    return {"mean": float(a.mean()), "p50": float(q[0]), "p99": float(q[1]), "max": float(a.max())}


def measured(values: np.ndarray) -> bool:
    """Whether a timing field holds measurements: a runner writes NaN (or, in older logs, 0) for what
    it does not measure (the in-process runner has no deadlines, hence no lateness)."""
    v = values[np.isfinite(values)]
    return bool(v.size) and bool(np.any(v != 0))


def _timing(log: RunLog) -> dict[str, Any]:
    """Timing figures of ``/run/timing``; ``compute_s`` / ``lateness_s`` only where measured."""
    tm = log.timing
    k = tm["step"].size
    out: dict[str, Any] = {"records": int(k)}
    if k == 0:
        return out
    wall, step, t = tm["wall"], tm["step"], tm["t"]
    dw = float(wall[-1] - wall[0]) if k > 1 else 0.0
    steps = int(step[-1] - step[0]) if k > 1 else 0
    out["wall_s"] = float(wall[-1])
    out["steps_per_s"] = steps / dw if dw > 0 else None
    out["realtime_factor"] = float(t[-1] - t[0]) / dw if dw > 0 else None
    if measured(tm["compute"]):
        c = tm["compute"]
        out["compute_s"] = _stats(c[np.isfinite(c)])
    late = tm["lateness"]
    if measured(late):
        out["lateness_s"] = _stats(late[np.isfinite(late)])
        out["overruns"] = int(np.count_nonzero(late > 0))
        out["overrun_fraction"] = float(np.count_nonzero(late > 0)) / k
    if k > 1:
        per = np.diff(wall) / np.maximum(np.diff(step), 1)
        out["slowest_step_s"] = float(per.max())
    return out


def _events(log: RunLog) -> dict[str, Any]:
    counts: dict[str, int] = {}
    for e in log.events:
        counts[str(e.get("kind"))] = counts.get(str(e.get("kind")), 0) + 1
    stop = [e for e in log.events if e.get("kind") == "stop"]
    notable = [e for e in log.events if e.get("kind") in ("fault", "error", "warning", "interrupted")]
    return {
        "counts": counts,
        "stop_reason": (stop[-1].get("reason") or stop[-1].get("message")) if stop else None,
        "faults": [
            {k: e.get(k) for k in ("t", "kind", "node", "message", "agent") if k in e} for e in notable[:100]
        ],
    }


def log_end(log: RunLog) -> str:
    """Where a log's record ends: ``the log ends at step k (t = ... s)`` (its last timing record, else its
    last sample), or ``the log holds no samples``."""
    steps = log.timing.get("step")
    if steps is not None and steps.size:
        return f"the log ends at step {int(steps[-1])} (t = {int(log.timing['t_ns'][-1]) * 1e-9:.9g} s)"
    last = [int(t[-1]) for a in log.agents for sig in log.agent_signals(a) for t in (log.signals(a, sig)[0],)
            if t.size]
    if not last:
        return "the log holds no samples"
    t_ns = max(last)
    step = f"step {t_ns // log.h_ns} " if log.h_ns else ""
    return f"the log ends at {step}(t = {t_ns * 1e-9:.9g} s)"


def _outcome(log: RunLog) -> dict[str, Any]:
    """``status`` (completed | failed | interrupted | unknown: no summary, the writer did not finish)
    and, for a run that did not complete, the ``banner`` a report puts first."""
    summ = log.summary or {}
    status = str(summ.get("status") or "unknown")
    out: dict[str, Any] = {"status": status, "banner": None}
    if status in ("failed", "interrupted"):
        step = summ.get("failed_step")
        err = str(summ.get("error") or "").strip()
        last = summ.get("last_complete_step")
        text = f"run {status}" + (f" at step {step}" if step not in (None, "") else "")
        text += f": {err}" if err else ""
        if last not in (None, ""):
            text += f" (the log holds every step up to {last})"
        out["banner"] = text
    elif status == "unknown" and not log.complete:
        out["banner"] = (f"run did not finish: the log is incomplete (the writer was stopped); {log_end(log)}; "
                         "analysed up to its last complete record")
    elif not log.complete:  # the summary is written before the last chunk: a cut there keeps the status
        out["banner"] = (f"the log is truncated: {log_end(log)} (the run {status}); analysed up to its last "
                         "complete record")
    return out


def _num(v: Any) -> float | None:
    if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v):
        return float(v)
    return None


def _bound_rows(bounds: dict[str, Any]) -> list[tuple[str, str, float | None, dict[str, Any]]]:
    """``(name, theorem key, bound on ||xi||, extra)`` rows of ``design['bounds']``.

    The format of :meth:`controllers.design.Design.to_dict` (``theorem1``, ``theorem2_D1``,
    ``theorem3_D2`` with ``paper`` / ``rigorous``, ``theorem4`` with ``asymptotic_xi_norm_*``),
    read tolerantly: a bound is ``xi_norm`` or the square root of ``radius_sq``; a bare number is
    taken as a bound on ``||xi||``.
    """
    rows = []

    def norm_of(entry: Any) -> float | None:
        if _num(entry) is not None:
            return _num(entry)
        if isinstance(entry, dict):
            if _num(entry.get("xi_norm")) is not None:
                return _num(entry["xi_norm"])
            if _num(entry.get("radius_sq")) is not None:
                return math.sqrt(entry["radius_sq"])
        return None

    for key, entry in bounds.items():
        if not str(key).startswith("theorem"):
            continue
        extra: dict[str, Any] = {}
        if isinstance(entry, dict):
            for k in ("formula", "reason", "rate"):
                if isinstance(entry.get(k), (str, int, float)):
                    extra[k] = entry[k]
        if norm_of(entry) is not None or not isinstance(entry, dict):
            rows.append((str(key), str(key), norm_of(entry), extra))
        if isinstance(entry, dict):
            for sub in ("paper", "rigorous"):
                if sub in entry:
                    sub_e = entry[sub]
                    ex = {k: sub_e[k] for k in ("formula", "rate") if isinstance(sub_e, dict) and k in sub_e}
                    if sub_e is None and entry.get(f"{sub}_reason"):
                        ex["reason"] = entry[f"{sub}_reason"]
                    rows.append((f"{key}.{sub}", str(key), norm_of(sub_e), ex))
            for k, v in entry.items():
                if str(k).startswith("asymptotic_xi_norm"):
                    sub = str(k)[len("asymptotic_xi_norm_"):] or "asymptotic"
                    ex = {"reason": entry["reason"]} if entry.get("reason") else {}
                    base = _THEOREM4_BASE.get(sub)
                    if base is not None:
                        f = _formula_of(bounds, *base)
                        if f:
                            ex["formula"] = f"limsup {f}  (Theorem 4 with the observer; derived)"
                    rows.append((f"{key}.{sub}", str(key), _num(v), ex))
            if not any(r[0].startswith(f"{key}.") for r in rows) and norm_of(entry) is None:
                rows.append((str(key), str(key), None, extra))
    return rows


# Theorem 4's derived bounds are those of Theorem 2 (static) and Theorem 3 rigorous (adaptive)
_THEOREM4_BASE = {"static": ("theorem2_D1",), "adaptive": ("theorem3_D2", "rigorous")}


def _formula_of(bounds: dict[str, Any], *path: str) -> str | None:
    e: Any = bounds
    for k in path:
        e = e.get(k) if isinstance(e, dict) else None
    return e.get("formula") if isinstance(e, dict) and isinstance(e.get("formula"), str) else None


def _bounds(design: dict[str, Any], law: str | None, xi_post_max: float | None,
            xi_final: float | None, tol: float) -> list[dict[str, Any]]:
    raw = design.get("bounds")
    if not isinstance(raw, dict):
        return []
    applies = raw.get("applies")
    out = []
    for name, key, value, extra in _bound_rows(raw):
        row: dict[str, Any] = {"name": name, "bound_xi_norm": value, "observed_post_max": xi_post_max,
                               "observed_final": xi_final, **extra}
        rel = applies == key
        if rel and key == "theorem4" and law:
            rel = name.endswith("adaptive") == ("adaptive" in law)
        row["applies"] = bool(rel)
        if value is None or xi_post_max is None:
            row["holds"] = None
        elif value == 0.0:  # Theorem 1: xi -> 0 asymptotically; judged by the final value
            row["holds"] = bool(xi_final is not None and xi_final <= tol)
            row["judged_by"] = f"final ||xi|| <= tol ({tol:g})"
        else:
            row["holds"] = bool(xi_post_max <= value)
            row["ratio"] = xi_post_max / value
            row["judged_by"] = "post-transient max ||xi|| <= bound (an ultimate bound)"
        out.append(row)
    out.sort(key=lambda r: not r["applies"])
    return out


def analyze(
    source: str | Path | RunLog | RunData,
    *,
    tol: float = DEFAULT_TOL,
    transient: float | None = None,
    window: float | None = None,
) -> Analysis:
    """Analyse a run log.

    Parameters
    ----------
    source
        A log path, a :class:`~cosim.log.RunLog` or a :class:`RunData`.
    tol
        Tolerance band for the hull distance (and ``||xi||``): the settling time is when the value
        entered ``[0, tol]`` and stayed.
    transient
        Seconds from the start excluded from the post-transient maxima (default: 20 % of the
        horizon, the scenario's ``t_end`` when the log has it, else the recorded span).
    window
        Seconds of the window of the ultimate band and the verdict (default: the leaders' common
        period, :func:`cosim.analysis.ultimate.leader_window`).
    """
    run = source if isinstance(source, RunData) else load_run(source)
    log = run.log
    T = run.t.size
    warns = list(run.warnings)
    tr = _transient_s(run, transient)
    # in integer nanoseconds: 20 % of 3 s is 0.6000000000000001 in floats, and the sample at 0.6 s belongs in
    post = run.t_ns >= (int(run.t_ns[0]) if T else 0) + round(tr * 1e9)
    n_post = int(post.sum())
    if T and n_post == 0:
        warns.append(f"{log.path}: no samples after the transient ({tr:g} s); post-transient figures omitted")
    run_info = _run_info(run, tr, tol)
    series, followers, cont = _containment(run, post, tol)
    gains = _gains(run, post, series)
    bounds = _bounds(run.design, run_info["law"], cont.get("xi_norm_post_max"), cont.get("xi_norm_final"), tol)
    verdict = _verdict(run, series, bounds, tol, window, run_info["banner"] is None)
    manipulation = _manipulation(run, series, verdict, tol)
    _follower_verdicts(run, series, verdict, followers, tol)
    rates = rates_section(log, run.h_ns, run_info["steps_planned"])
    mark_bounds(bounds, rates)
    annotate_followers(followers, rates)
    return Analysis(
        path=str(log.path),
        run=run_info,
        containment=cont,
        followers=followers,
        gains=gains,
        bounds=bounds,
        timing=_timing(log),
        events=_events(log),
        summary=log.summary,
        warnings=warns,
        series=series,
        manipulation=manipulation,
        verdict=verdict,
        rates=rates,
    )


def _transient_s(run: RunData, transient: float | None) -> float:
    """The transient excluded from the post-transient maxima: given, else 20 % of the horizon (or span)."""
    t = run.t
    T = t.size
    t0 = float(t[0]) if T else 0.0
    span = (run.horizon_ns * 1e-9) if run.horizon_ns else (float(t[-1]) - t0 if T else 0.0)
    return DEFAULT_TRANSIENT_FRACTION * span if transient is None else float(transient)


def _run_info(run: RunData, tr: float, tol: float) -> dict[str, Any]:
    """The ``run`` section of an :class:`Analysis`: what the log says about the run, and the options used."""
    log = run.log
    t = run.t
    T = t.size
    t0 = float(t[0]) if T else 0.0
    decim = run.log_every
    if decim is None and run.h_ns and T > 1:
        decim = int(round(np.median(np.diff(run.t_ns)) / run.h_ns))
    return {
        "run_id": log.meta.get("run_id"),
        "name": log.meta.get("name"),
        "mode": log.meta.get("mode"),
        "law": log.meta.get("law") or run.design.get("law_kind")
        or (_parse_scenario(log.scenario_text) or {}).get("law", {}).get("kind"),
        "h_s": run.h_ns * 1e-9 if run.h_ns else None,
        "steps_planned": int(log.meta["steps"]) if log.meta.get("steps", "").isdigit() else None,
        "log_every": decim,
        "horizon_s": run.horizon_ns * 1e-9 if run.horizon_ns else None,
        "samples": T,
        "t_first_s": t0 if T else None,
        "t_last_s": float(t[-1]) if T else None,
        "complete": log.complete,
        # issue 9: how the distributed run was protected (the secrets are never in the log)
        "security": {k: log.meta[k] for k in ("integrity", "zenoh_auth", "tls") if k in log.meta} or None,
        "followers": run.followers,
        "leaders": run.leaders,
        "state_signal": run.state_signal,
        "hull_weights_from": run.W_source or None,
        "transient_s": tr,
        "tol": tol,
        **_outcome(log),
    }


def _containment(run: RunData, post: np.ndarray, tol: float
                 ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]], dict[str, Any]]:
    """``(series, followers, containment)``: the hull distance and ``||xi||`` over time, per follower and for
    the worst one (empty without samples, followers or leaders)."""
    t = run.t
    series: dict[str, np.ndarray] = {"t": t}
    followers: dict[str, dict[str, Any]] = {}
    cont: dict[str, Any] = {}
    if not (t.size and run.M and run.leaders):
        return series, followers, cont
    dist = hull_distance(run.Xf, run.Xl[:, None, :, :])  # (T, M)
    series["hull_distance"] = dist
    xi = containment_error(run.W, run.Xf, run.Xl) if run.W is not None else None
    if xi is not None:
        xin = np.linalg.norm(xi, axis=2)  # (T, M)
        xi_tot = np.sqrt(np.sum(xin**2, axis=1))
        series["xi_norm_i"] = xin
        series["xi_norm"] = xi_tot
    for i, f in enumerate(run.followers):
        row: dict[str, Any] = {
            "hull_distance_final": float(dist[-1, i]),
            "hull_distance_max": float(dist[:, i].max()),
            "hull_distance_post_max": _fmax(dist[post, i]),
            "entered_tol_at_s": entered_band(t, dist[:, i], tol),
        }
        if xi is not None:
            row.update(
                xi_norm_final=float(xin[-1, i]),
                xi_norm_post_max=_fmax(xin[post, i]),
                xi_entered_tol_at_s=entered_band(t, xin[:, i], tol),
            )
        followers[f] = row
    worst = dist.max(axis=1)
    cont = {
        "hull_distance_final_max": float(worst[-1]),
        "hull_distance_post_max": _fmax(worst[post]),
        "all_entered_tol_at_s": entered_band(t, worst, tol),
        "contained_at_end": bool(worst[-1] <= tol),
    }
    if xi is not None:
        cont.update(
            xi_norm_final=float(xi_tot[-1]),
            xi_norm_max=float(xi_tot.max()),
            xi_norm_post_max=_fmax(xi_tot[post]),
            xi_entered_tol_at_s=entered_band(t, xi_tot, tol),
        )
    return series, followers, cont


def _gains(run: RunData, post: np.ndarray, series: dict[str, np.ndarray]) -> dict[str, dict[str, Any]]:
    """The adaptive gains' figures per follower; each gain's samples go into ``series`` as ``d:NAME``."""
    gains: dict[str, dict[str, Any]] = {}
    for f, (_td, dv) in run.d.items():
        if dv.size:
            gains[f] = {
                "d_initial": float(dv[0]),
                "d_final": float(dv[-1]),
                "d_max": float(dv.max()),
                "d_post_max": _fmax(dv[post]) if dv.size == run.t.size else None,
                "d_growth_last_10pct": float(dv[-1] - dv[int(0.9 * (dv.size - 1))]),
            }
            series[f"d:{f}"] = dv
    return gains


def _manipulation(run: RunData, series: dict[str, np.ndarray], verdict: dict[str, Any],
                  tol: float) -> list[dict[str, Any]]:
    """Containment per manipulation window of the log (:func:`cosim.analysis.manipulation.per_window`)."""
    from cosim.analysis.manipulation import log_windows, per_window

    windows = log_windows(run.log.events)
    level = verdict["entry_level"] if verdict.get("settled") else tol  # recovery into the run's own band
    if not (windows and "hull_distance" in series):
        return []
    return per_window(run.t, series["hull_distance"], series.get("xi_norm_i"), run.followers, windows, level)


def _follower_verdicts(run: RunData, series: dict[str, np.ndarray], verdict: dict[str, Any],
                       followers: dict[str, dict[str, Any]], tol: float) -> None:
    """Each follower's ultimate hull distance and entry time, from the verdict, into its ``followers`` row."""
    ultimate = verdict.get("followers_ultimate")
    if ultimate:  # one per follower column of the hull distance, as the rows
        for f, u in zip(followers, ultimate, strict=True):
            followers[f]["hull_distance_ultimate"] = u
    if verdict:
        from cosim.analysis.ultimate import follower_entry

        for i, f in enumerate(run.followers):
            followers[f]["entry_time_s"] = follower_entry(run.t, series["hull_distance"][:, i], verdict.get("window_s"),
                                                          tol)[1]


def _verdict(run: RunData, series: dict[str, np.ndarray], bounds: list[dict[str, Any]], tol: float,
             window: float | None, finished: bool) -> dict[str, Any]:
    """:func:`cosim.analysis.ultimate.verdict` of the run (window: given, else the leaders' period)."""
    from cosim.analysis.ultimate import leader_window, verdict

    if "hull_distance" not in series:
        return {}
    t = series["t"]
    span = float(t[-1] - t[0])
    if window is not None:
        src = "given (--window)"
    else:
        window, src = leader_window(_parse_scenario(run.log.scenario_text), span)
    own = [b for b in bounds if b.get("applies") and b.get("bound_xi_norm") is not None]
    own.sort(key=lambda b: not b["name"].endswith("rigorous"))  # Theorem 3: the rigorous bound is the claim
    return verdict(t, series["hull_distance"], series.get("xi_norm"), tol, window, src, finished,
                   own[0] if own else None)


def _f(v: Any, fmt: str = ".3e") -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return format(v, fmt)
    return str(v)


def verdict_lines(v: dict[str, Any]) -> list[str]:
    """The verdict of :mod:`cosim.analysis.ultimate` as text lines (``contained: yes/no`` first)."""
    if "ultimate_band" not in v:
        return [f"contained: no ({v.get('reason')})"]
    out = [f"contained: {'yes' if v['contained'] else 'no'} ({v['reason']})"]
    out += _wrap(f"ultimate band: max hull distance of the worst follower over the last {v['window_s']:.4g} s "
                 f"({v['window_from_s']:.4g} .. {v['window_to_s']:.4g} s; window: {v['window_source']}) = "
                 f"{v['ultimate_band']:.4g}; the window before: {_f(v['band_previous_window'], '.4g')}", "  ")
    if v.get("entry_time_s") is not None:
        out += _wrap(f"entry time: {v['entry_time_s']:.4g} s (from then on the hull distance stays <= "
                     f"{v['entry_level']:.4g} = max(tol, band + {v['margin']:g} x tol))", "  ")
    else:
        out.append("  entry time: - (the band has not settled)")
    if v.get("bound_name"):
        out += _wrap(f"||xi|| ultimate band {v['xi_ultimate_band']:.4g} vs the bound of {v['bound_name']} "
                     f"{v['bound_xi_norm']:.4g}: {'within' if v['within_bound'] else 'ABOVE'}", "  ")
    return out


def format_text(a: Analysis) -> str:
    """A human-readable report of an :class:`Analysis`: a failed or interrupted run's banner first,
    left-aligned tables within :data:`TEXT_WIDTH` columns, only the bounds of the run's own law."""
    lines = _header_lines(a)
    if a.verdict:
        lines += verdict_lines(a.verdict)
    if a.rates:
        lines += rates_lines(a.rates)
    lines += _containment_lines(a) + _bounds_lines(a) + _timing_lines(a) + _manipulation_lines(a)
    lines += _event_lines(a)
    for w in a.warnings:
        lines += _wrap(f"warning: {w}", "")
    out = []
    for line in lines:  # any line still too long (a long path, a long header) wraps at its own indent
        ind = line[: len(line) - len(line.lstrip())]
        out += _wrap(line.strip(), ind) if len(line) > TEXT_WIDTH else [line]
    return "\n".join(out)


def _header_lines(a: Analysis) -> list[str]:
    """The banner of a failed or interrupted run, the log, the run and the analysis options."""
    r = a.run
    lines: list[str] = []
    if r.get("banner"):
        lines += _wrap(f"*** {r['banner']} ***", "")
    lines += [
        f"log {a.path}  ({'complete' if r['complete'] else 'INCOMPLETE'})",
        f"  run {r.get('run_id') or '-'}  law {r.get('law') or '-'}  mode {r.get('mode') or '-'}  "
        f"h {_f(r.get('h_s'), 'g')} s  log every {_f(r.get('log_every'))}",
        f"  {r['samples']} samples, t = {_f(r.get('t_first_s'), 'g')} .. {_f(r.get('t_last_s'), 'g')} s; "
        f"transient {r['transient_s']:g} s; tol {r['tol']:g}; state signal {r['state_signal']}",
    ]
    if r.get("security"):  # issue 9
        sec = r["security"]
        lines.append(f"  authentication: messages {sec.get('integrity', '-')}; zenoh user/password "
                     f"{'on' if sec.get('zenoh_auth', 'none') != 'none' else 'off'}; tls {sec.get('tls', '-')}")
    return lines


def _containment_lines(a: Analysis) -> list[str]:
    """``||xi||`` and the hull distance of the worst follower, a table per follower, the adaptive gains."""
    c = a.containment
    lines: list[str] = []
    if c:
        lines.append("containment")
        if "xi_norm_final" in c:
            lines.append(f"  ||xi||: final {_f(c['xi_norm_final'])}  post-transient max {_f(c['xi_norm_post_max'])}  "
                         f"ultimate band {_f(a.verdict.get('xi_ultimate_band'))}")
        lines.append(
            f"  hull distance (worst follower): final {_f(c['hull_distance_final_max'])}  "
            f"post-transient max {_f(c['hull_distance_post_max'])}  ultimate band {_f(a.verdict.get('ultimate_band'))}"
        )
        rows = [[f, _f(row["hull_distance_final"]), _f(row["hull_distance_post_max"]),
                 _f(row.get("hull_distance_ultimate")), _f(row.get("entry_time_s"), ".4g"),
                 _f(row.get("xi_norm_final"))] for f, row in a.followers.items()]
        lines += _table_text(["follower", "dist final", "dist post", "dist ultimate", "in band from [s]",
                              "|xi_i| final"], rows)
    if a.gains:
        lines.append("adaptive gains d_i")
        rows = [[f, f"{g['d_initial']:.4g}", f"{g['d_final']:.4g}", f"{g['d_max']:.4g}"] for f, g in a.gains.items()]
        lines += _table_text(["follower", "d(0)", "final", "max"], rows)
    return lines


def _bounds_lines(a: Analysis) -> list[str]:
    """The bounds of the run's own law against the observed ``||xi||``; the other laws' bounds by name only."""
    lines: list[str] = []
    own = [b for b in a.bounds if b["applies"]]
    other = [b for b in a.bounds if not b["applies"]]
    if own:
        law = a.run.get("law") or "this run's law"
        lines.append(f"bound of the {law} law (design) vs observed post-transient ||xi||")
        rows = [[b["name"], _f(b.get("bound_xi_norm")), _f(b.get("observed_post_max")), _f(b.get("holds"))]
                for b in own]
        lines += _table_text(["bound", "||xi|| <=", "observed", "holds"], rows)
        for b in own:
            if b.get("formula"):
                lines += _wrap(f"{b['name']}: {b['formula']}", "  ")
            if b.get("judged_by"):
                lines += _wrap(f"judged by: {b['judged_by']}", "  ")
            if b.get("assumes"):
                lines += _wrap(f"assumes: {b['assumes']}", "  ")
    if other:
        lines += _wrap("bounds of other laws (not this run's; --json or --html shows them): "
                       + ", ".join(b["name"] for b in other), "")
    return lines


def _timing_lines(a: Analysis) -> list[str]:
    """Records, wall time, steps per second, compute time per step and overruns."""
    tm = a.timing
    if not tm.get("records"):
        return []
    lines = ["timing"]
    text = (f"{tm['records']} records, wall {_f(tm.get('wall_s'), '.3f')} s, "
            f"{_f(tm.get('steps_per_s'), ',.0f')} steps/s, real-time factor {_f(tm.get('realtime_factor'), '.3g')}")
    lines += _wrap(text, "  ")
    more = []
    if "compute_s" in tm:
        more.append(f"compute per step: median {_f(tm['compute_s']['p50'], '.3g')} s, "
                    f"max {_f(tm['compute_s']['max'], '.3g')} s")
    if "lateness_s" in tm:
        more.append(f"overruns {tm['overruns']} (max lateness {_f(tm['lateness_s']['max'], '.3g')} s)")
    if more:
        lines += _wrap("; ".join(more), "  ")
    return lines


def _manipulation_lines(a: Analysis) -> list[str]:
    """Containment per manipulation window, as a table."""
    if not a.manipulation:
        return []
    from cosim.analysis.manipulation import format_rows

    lvl = a.manipulation[0].get("recovery_level", a.run["tol"])
    lines = _wrap("containment per manipulation window (worst concerned follower; recovery: back within "
                  f"{lvl:.4g} until the next window or the end)", "")
    header, rows = format_rows(a.manipulation, _f)
    return lines + _table_text(header, rows)


def _event_lines(a: Analysis) -> list[str]:
    """The event counts, the stop reason and the first ten faults."""
    ev = a.events
    if not ev["counts"]:
        return []
    lines = _wrap("events " + ", ".join(f"{k}: {v}" for k, v in ev["counts"].items())
                  + (f"; stop reason: {ev['stop_reason']}" if ev["stop_reason"] else ""), "")
    for e in ev["faults"][:10]:
        who = f" [{e['node']}]" if e.get("node") else ""
        lines += _wrap(f"t={_f(e.get('t'), 'g')} {e.get('kind')}{who}: {e.get('message')}", "  ")
    return lines
