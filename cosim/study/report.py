"""A study's table summarised: per-factor statistics, the step map's verdict, figures, one HTML page.

* :func:`factor_summary` -- for every factor and each of its values: runs, share contained, share
  diverged/failed, mean and worst ultimate ||xi||, hull distance and band-entry time;
* :func:`step_map` -- the (h, kappa) divergence map: each run is *faithful* (its final ||xi|| within
  ``rtol`` of the run with the finest h at the same kappa and other factors), *deviates*, or
  *diverged* (non-finite, or ||xi|| above ``study.diverge_above``, or failed); per kappa the
  observed boundary (between the largest faithful h and the smallest h that is not) against the
  macro-step advisor's ``h_faithful`` and ``h_unstable`` (:mod:`controllers.advisor`);
* figures (matplotlib ``Figure``, no pyplot): ultimate ||xi|| against kappa with the bound of the
  run's theorem (Theorem 2 for the static law, Theorem 3 for the adaptive law, Theorem 4 for the
  observer laws) drawn per law; the divergence map with the advisor's limits; the distribution of
  band-entry times over random initial states;
* :func:`write_html` -- one self-contained page (the table helpers of :mod:`cosim.analysis.report`).
"""

from __future__ import annotations

import html
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from cosim.analysis.report import _CSS, _png, _table

from .table import read_manifest, read_table

H, KAPPA = "run.step", "law.kappa"
FAITHFUL_RTOL = 0.1
SEED_FACTORS = ("sample", "x0_seed", "graph_seed")


# the HTML tables' column names for people (words and units; cosim.analysis.report.label for the rest)
LABELS = {
    "factor": "factor", "value": "value", "runs": "runs", "contained": "contained (share / verdict)",
    "diverged": "diverged", "failed": "failed", "xi_ultimate_mean": "||ξ|| post-transient max, mean",
    "xi_ultimate_worst": "||ξ|| post-transient max, worst",
    "hull_ultimate_mean": "hull distance post-transient max, mean",
    "hull_ultimate_worst": "hull distance post-transient max, worst", "band_mean": "ultimate band, mean",
    "band_worst": "ultimate band, worst", "entry_time_mean": "entry time, mean [s]",
    "entry_time_worst": "entry time, worst [s]", "bound_holds": "within the theorem's bound (share)",
    "d_max_worst": "d_i max, worst", "run_id": "run id", "status": "status",
    "xi_ultimate": "||ξ|| post-transient max", "hull_distance_ultimate": "hull distance post-transient max",
    "ultimate_band": "ultimate band", "band_window_s": "band window [s]", "entry_time_s": "entry time [s]",
    "d_max": "d_i max", "bound_name": "bound", "bound_xi_norm": "bound on ||ξ||", "diverged_at_s": "diverged at [s]",
    "step_advice": "step advice", "wall_s": "wall time [s]", "error": "error",
}


def _f(x: Any) -> float | None:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def factor_value(v: Any) -> Any:
    """A factor's value as a hashable, printable key: a matrix (``design.L``, ``design.K``; read back from
    Parquet as nested arrays) becomes its JSON text, ``[[-6.0], [-11.0]]``."""
    if isinstance(v, (np.ndarray, list, tuple)):
        import json

        def plain(x: Any) -> Any:
            return [plain(y) for y in x] if isinstance(x, (np.ndarray, list, tuple)) else _f(x)

        return json.dumps(plain(v))
    return v


def hashable_factors(df: pd.DataFrame, factors: list[str]) -> pd.DataFrame:
    """``df`` with every factor column made of hashable values (:func:`factor_value`), for ``groupby``."""
    out = df.copy()
    for fac in factors:
        if fac in out and out[fac].dtype == object:
            out[fac] = out[fac].map(factor_value)
    return out


def factor_summary(df: pd.DataFrame, factors: list[str]) -> list[dict[str, Any]]:
    """One row per (factor, value): runs, shares, mean and worst metrics over the runs with that value."""
    rows = []
    df = hashable_factors(df, factors)
    for fac in factors:
        if fac not in df:
            continue
        # seeds and random samples are replicates, not levels: one row over all of them
        groups = ([(f"all {df[fac].nunique()}", df)] if fac in SEED_FACTORS
                  else df.groupby(fac, sort=True, dropna=False))
        for value, g in groups:
            ok = g[g["status"] == "ok"]
            entry = ok["entry_time_s"]
            rows.append({
                "factor": fac, "value": value, "runs": len(g),
                "contained": float(g["contained"].fillna(False).astype(bool).mean()),
                "diverged": float(g["diverged"].fillna(False).astype(bool).mean()),
                "failed": float((g["status"] == "failed").mean()),
                "xi_ultimate_mean": _f(ok["xi_ultimate"].mean()), "xi_ultimate_worst": _f(ok["xi_ultimate"].max()),
                "hull_ultimate_mean": _f(ok["hull_distance_ultimate"].mean()),
                "hull_ultimate_worst": _f(ok["hull_distance_ultimate"].max()),
                "band_mean": _f(ok["ultimate_band"].mean()) if "ultimate_band" in ok else None,
                "band_worst": _f(ok["ultimate_band"].max()) if "ultimate_band" in ok else None,
                "entry_time_mean": _f(entry.mean()),
                "entry_time_worst": (None if entry.isna().any() and len(entry) else _f(entry.max())),
                "bound_holds": _f(ok["bound_holds"].dropna().astype(bool).mean()) if len(ok) else None,
                "d_max_worst": _f(ok["d_max"].max()),
            })
    return rows


@dataclass
class StepMap:
    """The classified (h, kappa) grid and, per kappa, the observed boundary vs the advisor."""

    runs: pd.DataFrame  # h, kappa, cls (faithful | deviates | diverged), h_faithful_s, h_unstable_s
    boundaries: list[dict[str, Any]] = field(default_factory=list)

    def statement(self) -> str:
        lines = []
        for b in self.boundaries:
            k = b["kappa"]
            if b["h_first_bad"] is None:
                lines.append(f"kappa = {k:g}: every h up to {b['h_last_ok']:g} s is faithful; the advisor's "
                             f"h_faithful = {b['h_faithful']:.3g} s (grid ends at "
                             f"{b['h_last_ok'] / b['h_faithful']:.2g} x h_faithful)")
                continue
            if b["h_last_ok"] is None:
                lines.append(f"kappa = {k:g}: no h of the grid is faithful (the finest, {b['h_first_bad']:g} s, is "
                             f"the reference and already {b['first_bad_class']}); advisor h_faithful = "
                             f"{b['h_faithful']:.3g} s")
                continue
            lines.append(
                f"kappa = {k:g}: faithful up to h = {b['h_last_ok']:g} s, {b['first_bad_class']} from "
                f"h = {b['h_first_bad']:g} s (boundary ~ {b['h_boundary']:.3g} s); advisor h_faithful = "
                f"{b['h_faithful']:.3g} s, h_unstable = {b['h_unstable']:.3g} s: observed boundary / h_faithful = "
                f"{b['ratio_faithful']:.2f} (bracket {b['h_last_ok'] / b['h_faithful']:.2f}.."
                f"{b['h_first_bad'] / b['h_faithful']:.2f}), / h_unstable = {b['ratio_unstable']:.2f}")
        return "\n".join(lines)


def step_map(df: pd.DataFrame, factors: list[str], rtol: float = FAITHFUL_RTOL) -> StepMap | None:
    """Classify the runs of an (h, kappa) grid (module docstring); None without both factors."""
    if H not in factors or KAPPA not in factors or df.empty:
        return None
    others = [f for f in factors if f not in (H, KAPPA)]
    d = hashable_factors(df, others)
    d["h"] = d[H].astype(float)
    d["kappa_v"] = d[KAPPA].astype(float)
    bad = d["diverged"].fillna(False).astype(bool) | (d["status"] != "ok")
    d["cls"] = np.where(bad, "diverged", "faithful")
    for _, g in d.groupby(["kappa_v", *others], dropna=False):
        g = g.sort_values("h")
        ref = g[~bad[g.index]].head(1)
        if ref.empty or g.index[0] != ref.index[0]:
            continue  # the finest step itself failed: no reference (all stay 'diverged')
        xref = float(ref["xi_final"].iloc[0])
        dev = (g["xi_final"].astype(float) - xref).abs() > rtol * max(abs(xref), 1e-12)
        d.loc[g.index[dev & ~bad[g.index]], "cls"] = "deviates"
    bounds = []
    for k, g in d.groupby("kappa_v"):
        g = g.sort_values("h")
        # a kappa's h is 'bad' when any run at it (over the other factors) is not faithful
        per_h = g.groupby("h")["cls"].agg(lambda c: next((x for x in ("diverged", "deviates") if (c == x).any()),
                                                         "faithful"))
        hs = list(per_h.index)
        first_bad = next((h for h in hs if per_h[h] != "faithful"), None)
        last_ok = None if first_bad == hs[0] else (hs[-1] if first_bad is None else hs[hs.index(first_bad) - 1])
        hf = _f(g["h_faithful_s"].median())
        hu = _f(g["h_unstable_s"].median())
        b = {"kappa": float(k), "h_last_ok": last_ok, "h_first_bad": first_bad,
             "first_bad_class": None if first_bad is None else per_h[first_bad], "h_faithful": hf, "h_unstable": hu}
        if last_ok is not None and first_bad is not None:
            hb = math.sqrt(last_ok * first_bad)
            b.update(h_boundary=hb, ratio_faithful=hb / hf if hf else None, ratio_unstable=hb / hu if hu else None)
        bounds.append(b)
    return StepMap(d[["run_id", "h", "kappa_v", "cls", "h_faithful_s", "h_unstable_s", "xi_final"]], bounds)


# ------------------------------------------------------------------------------------------------
# figures


def fig_kappa(df: pd.DataFrame) -> Figure | None:
    """Ultimate ||xi|| against kappa per law (mean over the other factors, bars to the worst run),
    with the bound of the law's theorem at each kappa (dashed)."""
    ok = df[(df["status"] == "ok") & df["xi_ultimate"].notna()]
    if ok.empty or ok["kappa"].nunique() < 2:
        return None
    fig = Figure(figsize=(7.0, 4.2), layout="constrained")
    ax = fig.subplots()
    from matplotlib import colormaps

    cmap = colormaps["tab10"]
    for i, (law, g) in enumerate(ok.groupby("law")):
        s = g.groupby("kappa").agg(mean=("xi_ultimate", "mean"), worst=("xi_ultimate", "max"),
                                   best=("xi_ultimate", "min"), bound=("bound_xi_norm", "median"))
        c = cmap(i)
        ax.errorbar(s.index, s["mean"], yerr=[s["mean"] - s["best"], s["worst"] - s["mean"]], fmt="o-", color=c,
                    capsize=3, label=f"{law}: observed ultimate ||xi||")
        name = g["bound_name"].mode()
        if s["bound"].notna().any():
            ax.plot(s.index, s["bound"], "--", color=c, label=f"{law}: bound ({name.iloc[0] if len(name) else '-'})")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("boundary-layer width kappa")
    ax.set_ylabel("post-transient max ||xi||")
    ax.set_title("ultimate ||xi|| vs kappa (bounds: Theorem 2 static, Theorem 3 adaptive)", fontsize=10)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    return fig


def fig_step_map(sm: StepMap) -> Figure:
    """The (h, kappa) map: faithful / deviates / diverged, with the advisor's h_faithful and h_unstable."""
    fig = Figure(figsize=(7.0, 4.6), layout="constrained")
    ax = fig.subplots()
    style = {"faithful": ("o", "#2a8"), "deviates": ("s", "#e90"), "diverged": ("X", "#c22")}
    r = sm.runs
    for cls, (m, c) in style.items():
        g = r[r["cls"] == cls]
        if not g.empty:
            ax.scatter(g["h"], g["kappa_v"], marker=m, color=c, s=60, label=cls, zorder=3)
    adv = r.groupby("kappa_v")[["h_faithful_s", "h_unstable_s"]].median().sort_index()
    if adv["h_faithful_s"].notna().any():
        ax.plot(adv["h_faithful_s"], adv.index, "-", color="k", label="advisor h_faithful")
        ax.plot(adv["h_unstable_s"], adv.index, ":", color="k", label="advisor h_unstable")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("macro step h [s]")
    ax.set_ylabel("kappa")
    ax.set_title("divergence map: sampled runs vs the macro-step advisor")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8, loc="best")
    return fig


def fig_entry_times(df: pd.DataFrame, tol: float) -> Figure | None:
    """Distribution of the entry time (cosim.analysis.ultimate: the worst hull distance stays within
    ``max(tol, ultimate band + 0.1 tol)`` from then on) over the random initial states; an empty
    histogram says why."""
    if "x0_seed" not in df:
        return None
    ok = df[df["status"] == "ok"]
    t = ok["entry_time_s"].dropna().astype(float)
    never = int(ok["entry_time_s"].isna().sum())
    fig = Figure(figsize=(8.0, 4.0), layout="constrained")
    ax = fig.subplots()
    if len(t):
        ax.hist(t, bins=min(30, max(5, len(t) // 3)), color="#48c", edgecolor="white")
        ax.axvline(float(t.median()), color="k", ls="--", label=f"median {t.median():.3g} s")
        ax.legend(fontsize=9)
    else:
        why = ("no run finished" if ok.empty else
               "no run's band settled: the last two windows (each the leaders' common period) differ by more "
               "than 0.1 tol; a longer horizon is needed")
        ax.text(0.5, 0.5, f"no entry times: {why}", ha="center", va="center", wrap=True, transform=ax.transAxes)
    ax.set_xlabel(f"entry time [s]: the hull distance stays within max(tol, ultimate band + 0.1 tol), tol = {tol:g}")
    ax.set_ylabel("runs")
    contained = int(ok["contained"].fillna(False).astype(bool).sum()) if "contained" in ok else 0
    ax.set_title(f"entry time over {len(ok)} random initial states ({contained} contained"
                 + (f", {never} not settled" if never else "") + ")")
    return fig


def make_figures(df: pd.DataFrame, factors: list[str], tol: float) -> dict[str, Figure]:
    figs: dict[str, Figure] = {}
    fk = fig_kappa(df)
    if fk is not None:
        figs["ultimate ||xi|| vs kappa"] = fk
    sm = step_map(df, factors)
    if sm is not None:
        figs["divergence map over (h, kappa)"] = fig_step_map(sm)
    fe = fig_entry_times(df, tol)
    if fe is not None:
        figs["entry time over random initial states"] = fe
    from cosim.study.rates import fig_period, period_sweep  # issue 27: a sweep over an agent's period

    ps = period_sweep(df, factors)
    if ps is not None:
        figs[f"ultimate hull band vs the period of agent {ps.agent}"] = fig_period(ps)
    return figs


# ------------------------------------------------------------------------------------------------
# text and HTML


@dataclass
class StudyReport:
    name: str
    table: pd.DataFrame
    factors: list[str]
    summary: list[dict[str, Any]]
    step_map: StepMap | None
    tol: float
    planned: int = 0  # runs of the study's last `cosim study run` (the table may still lack some)

    @property
    def counts(self) -> dict[str, int]:
        return {k: int(v) for k, v in self.table["status"].value_counts().items()}

    def to_dict(self) -> dict[str, Any]:
        from cosim.analysis.containment import _clean

        return _clean({"name": self.name, "runs": len(self.table), "status": self.counts, "factors": self.factors,
                       "summary": self.summary,
                       "step_map": None if self.step_map is None else self.step_map.boundaries,
                       **_period_sweep_dict(self)})


def _period_sweep_dict(r: StudyReport) -> dict[str, Any]:
    from cosim.study.rates import period_sweep

    ps = period_sweep(r.table, r.factors)
    return {} if ps is None else {"period_sweep": ps.to_dict()}


def build_report(directory: str | Path) -> StudyReport:
    """The report of a study folder (its table and manifest)."""
    man = read_manifest(directory)
    df = read_table(directory)
    ids = set(man.get("run_ids") or [])
    if ids:
        df = df[df["run_id"].isin(ids)].reset_index(drop=True)
    factors = [f for f in man.get("factors", []) if f in df]
    return StudyReport(man.get("name", "study"), df, factors, factor_summary(df, factors), step_map(df, factors),
                       float(man.get("tol", 0.05)), len(ids) or len(df))


def _fmt_cell(v: Any) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def format_text(r: StudyReport) -> str:
    lines = [f"study {r.name}: {len(r.table)} of {r.planned} planned runs in the table; "
             + ", ".join(f"{k} {v}" for k, v in sorted(r.counts.items()))]
    if r.summary:
        cols = ["factor", "value", "runs", "contained", "band_worst", "entry_time_mean", "entry_time_worst",
                "diverged", "failed", "xi_ultimate_mean", "xi_ultimate_worst", "hull_ultimate_worst", "bound_holds"]
        frame = pd.DataFrame([{c: _fmt_cell(row.get(c)) for c in cols} for row in r.summary])
        lines += ["per-factor summary (shares of runs; mean/worst over the runs that finished)",
                  frame.to_string(index=False)]
    if r.step_map is not None:
        lines += ["step map: divergence boundary vs the macro-step advisor "
                  f"(faithful = final ||xi|| within {FAITHFUL_RTOL:.0%} of the finest step's)", r.step_map.statement()]
    from cosim.study.rates import period_sweep

    ps = period_sweep(r.table, r.factors)
    if ps is not None:
        lines.append(ps.statement())
    failed = r.table[r.table["status"] != "ok"]
    for _, row in failed.head(10).iterrows():
        lines.append(f"  {row['status']}: {row['run_id']}: {str(row['error'])[:200]}")
    return "\n".join(lines)


def render_html(r: StudyReport) -> str:
    figs = make_figures(r.table, r.factors, r.tol)
    parts = [
        "<!DOCTYPE html><html><head><meta charset='utf-8'>",
        f"<title>cosim study {html.escape(r.name)}</title><style>{_CSS}</style></head><body>",
        f"<h1>cosim study report: <code>{html.escape(r.name)}</code></h1>",
        f"<p>{len(r.table)} of {r.planned} planned runs: "
        + ", ".join(f"{html.escape(k)} {v}" for k, v in sorted(r.counts.items()))
        + f"; tolerance band {r.tol:g}; factors: {html.escape(', '.join(r.factors) or 'none')}</p>",
    ]
    if r.summary:
        parts += ["<h2>Per-factor summary</h2>",
                  "<p>Shares of runs; mean and worst over the runs that finished. "
                  "Ultimate = post-transient maximum.</p>",
                  _table(r.summary, labels=LABELS)]
    if r.step_map is not None:
        parts += ["<h2>Step map: divergence boundary vs the macro-step advisor</h2>",
                  f"<p>faithful: final ||&xi;|| within {FAITHFUL_RTOL:.0%} of the run with the finest h at the same "
                  "kappa; deviates: further; diverged: non-finite, above study.diverge_above, or failed.</p>",
                  "<ul>" + "".join(f"<li>{html.escape(s)}</li>" for s in r.step_map.statement().splitlines()) + "</ul>"]
    from cosim.study.rates import period_sweep

    ps = period_sweep(r.table, r.factors)
    if ps is not None:
        lines = ps.statement().splitlines()
        parts += [f"<h2>{html.escape(lines[0])}</h2>",
                  "<ul>" + "".join(f"<li>{html.escape(s.strip())}</li>" for s in lines[1:]) + "</ul>"]
    parts.append("<h2>Figures</h2>")
    for name, fig in figs.items():
        parts.append(f"<h3>{html.escape(name)}</h3>"
                     f"<img alt='{html.escape(name)}' src='data:image/png;base64,{_png(fig)}'>")
    cols = ["run_id", *r.factors, "status", "contained", "ultimate_band", "entry_time_s", "xi_ultimate",
            "hull_distance_ultimate",
            "d_max", "bound_name", "bound_xi_norm", "bound_holds", "diverged_at_s", "step_advice", "wall_s", "error"]
    table = hashable_factors(r.table, r.factors)
    rows = [{c: (None if (isinstance(v, float) and not math.isfinite(v)) or v is pd.NA else
                 (v.item() if isinstance(v, np.generic) else v)) for c, v in rec.items()}
            for rec in table[[c for c in cols if c in table]].to_dict("records")]
    parts += ["<h2>Runs</h2>", _table(rows, judge=("contained",), labels=LABELS)]
    parts.append("</body></html>")
    return "\n".join(parts)


def write_html(r: StudyReport, path: str | Path) -> Path:
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(render_html(r), encoding="utf-8")
    return p


__all__ = ["FAITHFUL_RTOL", "StepMap", "StudyReport", "build_report", "factor_summary", "fig_entry_times",
           "fig_kappa", "fig_step_map", "format_text", "make_figures", "render_html", "step_map", "write_html"]
