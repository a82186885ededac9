"""Figures of a run, from its log (matplotlib, no pyplot: ``Figure`` objects rendered with Agg,
so nothing global is touched and no display is needed).

* :func:`fig_states` -- the paper's Figure 2: state components over time, one subplot per
  component, leaders solid, followers dash-dotted;
* :func:`fig_gains` -- Figure 3: the coupling gains ``d_i`` of the adaptive law (acons), with a panel
  of the first instants (``d_1`` rises to 14.5 in 0.03 s in the paper's example);
* :func:`fig_phase` -- phase plane (first two state components) with the leaders' convex hull
  (a segment for two leaders, a polygon otherwise) at several instants and the followers' paths;
* :func:`fig_containment` -- ``||xi||`` and each follower's hull distance on a log scale;
* :func:`fig_timing` -- histograms of the step compute time and of the real-time lateness.

Long runs are decimated for drawing (at most :data:`MAX_POINTS` points per line). Figures are
:data:`WIDTH_IN` inches wide, rendered at :data:`DPI` (1300 px); curves that may overlap (followers with
the same gain) get distinct dash patterns and widths, so the one beneath stays visible.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from .containment import Analysis, RunData, analyze, load_run, measured

MAX_POINTS = 4000
WIDTH_IN = 10.0  # figure width [in]; at DPI this is 1300 px
DPI = 130

# the law kinds as the paper names them (figure titles)
LAW_NAMES = {
    "discontinuous": "discontinuous law (Theorem 1)", "static": "static continuous law (ssc, Theorem 2)",
    "adaptive": "adaptive law (acons, Theorem 3)", "observer": "observer-based law (sdc, Theorem 4)",
    "observer_adaptive": "adaptive observer-based law (Theorem 4)",
}
# dash patterns and widths of overlapping curves: the earlier curve is wider, the later dashed over it
_STYLES = ["-", (0, (6, 2)), (0, (3, 1.5, 1, 1.5)), (0, (1, 1.2)), (0, (8, 2, 2, 2, 2, 2)), (0, (4, 4))]

__all__ = [
    "MAX_POINTS",
    "fig_containment",
    "fig_gains",
    "fig_phase",
    "fig_states",
    "fig_timing",
    "law_name",
    "make_figures",
    "render_png",
    "save_figures",
]


def _stride(T: int) -> int:
    return max(1, -(-T // MAX_POINTS))


def _colors(n: int):
    from matplotlib import colormaps

    cmap = colormaps["tab10" if n <= 10 else "tab20"]
    return [cmap(i % cmap.N) for i in range(n)]


def fig_states(run: RunData) -> Figure:
    """Figure 2 of the paper: ``x_ij(t)``; leaders solid, followers dash-dot."""
    n = run.X.shape[2] if run.X.ndim == 3 else 0
    fig = Figure(figsize=(WIDTH_IN, 3.0 * max(n, 1) + 0.6), layout="constrained")
    axes = fig.subplots(max(n, 1), 1, sharex=True, squeeze=False)[:, 0]
    s = _stride(run.t.size)
    t = run.t[::s]
    names = run.followers + run.leaders
    colors = _colors(len(names))
    for c, ax in enumerate(axes[:n]):
        for i, name in enumerate(names):
            leader = i >= run.M
            ax.plot(t, run.X[::s, i, c], "-" if leader else "-.", color=colors[i],
                    lw=1.6 if leader else 1.1, label=f"{'leader' if leader else 'follower'} {name}")
        ax.set_ylabel(f"$x_{{i{c + 1}}}$")
        ax.grid(alpha=0.3)
    axes[0].set_title(f"state trajectories ({run.state_signal}) under the {law_name(run)}; leaders solid, "
                      "followers dash-dot")
    axes[-1].set_xlabel("t [s]")
    axes[0].legend(fontsize=9, ncol=4, loc="best")
    return fig


def law_name(run: RunData) -> str:
    """The run's law for people: ``adaptive law (acons, Theorem 3)``."""
    kind = run.log.meta.get("law") or run.design.get("law_kind") or ""
    return LAW_NAMES.get(str(kind), f"{kind} law" if kind else "the law")


def _style(i: int) -> dict:
    return {"ls": _STYLES[i % len(_STYLES)], "lw": 2.6 - 1.6 * (i % len(_STYLES)) / (len(_STYLES) - 1)}


def fig_gains(run: RunData) -> Figure:
    """Figure 3 of the paper: the coupling gains ``d_i``; when the largest gain peaks early (in the
    paper's example d_1 reaches 14.5 at t = 0.03 s, a vertical line at t = 0 on the run's scale), a
    left panel shows the first instants on their own time scale."""
    series = [(i, f, *run.d[f]) for i, f in enumerate(run.followers) if f in run.d]
    t_zoom = None
    if series:
        span = max(float(td[-1] - td[0]) * 1e-9 for _, _, td, _ in series)
        pk = max(series, key=lambda s_: float(np.max(s_[3])))
        t_pk = float(pk[2][int(np.argmax(pk[3]))] - pk[2][0]) * 1e-9
        if span > 0 and t_pk < 0.05 * span and pk[2].size > 20:
            t_zoom = max(5 * t_pk, 20 * float(np.median(np.diff(pk[2]))) * 1e-9)
    fig = Figure(figsize=(WIDTH_IN, 4.6), layout="constrained")
    if t_zoom is not None:
        zoom, ax = fig.subplots(1, 2, sharey=True, gridspec_kw={"width_ratios": [1, 2.4]})
    else:
        zoom, ax = None, fig.subplots()
    colors = _colors(run.M)
    for i, f, td, dv in series:
        s = _stride(td.size)
        ax.plot(td[::s] * 1e-9, dv[::s], color=colors[i], label=f"$d_{{{f}}}$", **_style(i))
        if zoom is not None and t_zoom is not None:  # a zoom panel is there only with a zoom span
            k = td <= td[0] + round(t_zoom * 1e9)
            zoom.plot(td[k] * 1e-9, dv[k], color=colors[i], **_style(i))
    if zoom is not None:
        zoom.set_title(f"the first {t_zoom:.3g} s", fontsize=10)
        zoom.set_xlabel("t [s]")
        zoom.set_ylabel("$d_i$")
        zoom.grid(alpha=0.3)
        ax.set_title(f"the whole run: coupling gains $d_i$ of the {law_name(run)}", fontsize=10)
    else:
        ax.set_ylabel("$d_i$")
        ax.set_title(f"coupling gains $d_i$ of the {law_name(run)}")
    if not run.d:
        ax.text(0.5, 0.5, "no adaptive gains in this log", ha="center", va="center", transform=ax.transAxes)
    ax.set_xlabel("t [s]")
    ax.grid(alpha=0.3)
    if run.d:
        ax.legend(fontsize=9, ncol=3, loc="best")
    return fig


def _hull_polygon(P: np.ndarray) -> np.ndarray:
    """Vertices (closed) of the 2-D convex hull of points ``P (m, 2)``."""
    if P.shape[0] <= 2:
        return P
    try:
        from scipy.spatial import ConvexHull

        h = ConvexHull(P)
        v = P[h.vertices]
        return np.vstack([v, v[:1]])
    except Exception:  # noqa: BLE001 - collinear leaders: draw the extreme segment
        d = P - P.mean(axis=0)
        u = np.linalg.svd(d)[2][0]
        proj = d @ u
        return P[[np.argmin(proj), np.argmax(proj)]]


def fig_phase(run: RunData, instants: int = 5) -> Figure:
    """Phase plane ``(x_1, x_2)``: followers' paths and the leaders' hull at ``instants`` times."""
    fig = Figure(figsize=(WIDTH_IN, 8.0), layout="constrained")
    ax = fig.subplots()
    if run.X.ndim != 3 or run.X.shape[2] < 2 or run.t.size == 0:
        ax.text(0.5, 0.5, "phase plane needs 2 state components", ha="center", va="center", transform=ax.transAxes)
        return fig
    s = _stride(run.t.size)
    T = run.t.size
    ks = np.unique(np.linspace(0, T - 1, instants).round().astype(int))
    grey = [str(0.75 - 0.6 * i / max(len(ks) - 1, 1)) for i in range(len(ks))]
    colors = _colors(run.M + len(run.leaders))
    for j, name in enumerate(run.leaders):
        ax.plot(run.Xl[::s, j, 0], run.Xl[::s, j, 1], "-", color=colors[run.M + j], lw=0.8, alpha=0.6,
                label=f"leader {name}")
    for c, k in enumerate(ks):
        poly = _hull_polygon(run.Xl[k, :, :2])
        # the instant goes in the legend: labels at the hulls overlap where the hulls come close
        ax.plot(poly[:, 0], poly[:, 1], "-", color=grey[c], lw=2.4, zorder=3,
                label=f"hull and followers at t = {run.t[k]:.3g} s")
        if poly.shape[0] > 3:
            ax.fill(poly[:, 0], poly[:, 1], color=grey[c], alpha=0.15, zorder=2)
        ax.plot(run.Xf[k, :, 0], run.Xf[k, :, 1], "o", ms=4, color=grey[c], zorder=4)
    for i, f in enumerate(run.followers):
        ax.plot(run.Xf[::s, i, 0], run.Xf[::s, i, 1], "-.", color=colors[i], lw=1.0, label=f"follower {f}")
        ax.plot(run.Xf[0, i, 0], run.Xf[0, i, 1], "x", color=colors[i])
    ax.set_xlabel("$x_{i1}$")
    ax.set_ylabel("$x_{i2}$")
    ax.set_title("phase plane: the leaders' hull (grey, darker = later) and the followers (x: start)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, ncol=2, loc="best")
    return fig


def fig_containment(run: RunData, analysis: Analysis | None = None) -> Figure:
    """``||xi(t)||`` (eq. (change)) and the followers' hull distances, log scale."""
    a = analysis or analyze(run)
    fig = Figure(figsize=(WIDTH_IN, 6.2), layout="constrained")
    ax = fig.subplots()
    t = a.series.get("t", run.t)
    s = _stride(t.size)
    inside = 1e-12  # distances below this are "inside the hull" (round-off): not drawn on the log scale
    colors = _colors(run.M)
    if "xi_norm" in a.series:
        ax.semilogy(t[::s], np.where(a.series["xi_norm"][::s] > inside, a.series["xi_norm"][::s], np.nan), "k-",
                    lw=1.6, label=r"$\|\xi\|$")
    if "hull_distance" in a.series:
        for i, f in enumerate(run.followers):
            dist = a.series["hull_distance"][::s, i]
            ax.semilogy(t[::s], np.where(dist > inside, dist, np.nan), color=colors[i], alpha=0.9,
                        label=f"dist({f}, hull)", **{**_style(i), "lw": _style(i)["lw"] * 0.6})
    tol = a.run.get("tol")
    if tol:
        ax.axhline(tol, color="tab:green", ls=":", lw=1, label=f"tol {tol:g}")
    own = [b for b in a.bounds if b.get("applies") and b.get("bound_xi_norm")]
    for j, b in enumerate(own):  # Theorem 3 has two bounds (the paper's and the rigorous): a style each
        ls, col = [("--", "tab:red"), ("-.", "tab:purple"), (":", "tab:brown")][j % 3]
        ax.axhline(b["bound_xi_norm"], color=col, ls=ls, lw=1.4,
                   label=f"bound on $\\|\\xi\\|$: {_bound_label(b['name'])} = {b['bound_xi_norm']:.3g}")
    v = a.verdict
    if v.get("ultimate_band") is not None and np.isfinite(v["ultimate_band"]):
        ax.axvspan(v["window_from_s"], v["window_to_s"], color="navy", alpha=0.06)
        ax.hlines(v["ultimate_band"], v["window_from_s"], v["window_to_s"], color="navy", lw=2.6,
                  label=f"ultimate band {v['ultimate_band']:.3g} (last {v['window_s']:.3g} s)")
        if v.get("entry_time_s") is not None:
            ax.axvline(v["entry_time_s"], color="navy", ls="--", lw=1,
                       label=f"entry time {v['entry_time_s']:.3g} s")
    tr = a.run.get("transient_s")
    if tr and t.size:
        ax.axvline(float(t[0]) + tr, color="0.5", ls=":", lw=1, label="end of transient")
    for k, w in enumerate(a.manipulation):  # the manipulators' windows (docs/MANIPULATORS.md)
        ax.axvspan(w["t_start_s"], w["t_end_s"], color="tab:orange", alpha=0.12,
                   label="manipulator window" if k == 0 else None)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("containment error")
    verdict = "contained" if a.contained else "not contained"
    ax.set_title(r"containment error $\|\xi\|$ and distance to the leaders' hull"
                 f" ({verdict}; a gap in a curve: that follower is inside the hull)", fontsize=10)
    ax.grid(alpha=0.3, which="both")
    fig.legend(fontsize=8, ncol=4, loc="outside lower center")  # below the axes: the curves stay visible
    return fig


def _bound_label(name: str) -> str:
    """``theorem3_D2.rigorous`` -> ``Theorem 3 (rigorous)``."""
    import re

    m = re.match(r"theorem(\d)(?:_\w+)?(?:\.(\w+))?$", name)
    if not m:
        return name
    return f"Theorem {m.group(1)}" + (f" ({m.group(2)})" if m.group(2) else "")


def fig_timing(run: RunData) -> Figure:
    """Histograms of the per-step compute time and the real-time lateness: only of what the run
    measured (an in-process run has no deadlines, so no lateness panel)."""
    tm = run.log.timing
    panels = [(key, label) for key, label in (("compute", "compute time per step [s]"), ("lateness", "lateness [s]"))
              if measured(tm.get(key, np.zeros(0)))]
    fig = Figure(figsize=(WIDTH_IN, 4.0), layout="constrained")
    axes = fig.subplots(1, max(len(panels), 1), squeeze=False)[0]
    if not panels:
        axes[0].text(0.5, 0.5, "no timing measured", ha="center", va="center", transform=axes[0].transAxes)
    for ax, (key, label) in zip(axes[: len(panels)], panels, strict=True):  # one axis is there without panels
        v = tm.get(key, np.zeros(0))
        v = v[np.isfinite(v)]
        if v.size and np.ptp(v) > 0:
            ax.hist(v, bins=60, color="tab:blue", alpha=0.8)
            ax.set_yscale("log")
        elif v.size:
            ax.text(0.5, 0.5, f"all {v.size} values = {v[0]:g}", ha="center", va="center", transform=ax.transAxes)
        else:
            ax.text(0.5, 0.5, "no timing records", ha="center", va="center", transform=ax.transAxes)
        ax.set_xlabel(label)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("count")
    fig.suptitle("timing (/run/timing)")
    return fig


def make_figures(source, analysis: Analysis | None = None) -> dict[str, Figure]:
    """All figures of a run (``source``: a log path, RunLog or RunData)."""
    run = source if isinstance(source, RunData) else load_run(source)
    a = analysis or analyze(run)
    figs = {
        "states": fig_states(run),
        "containment": fig_containment(run, a),
        "phase": fig_phase(run),
    }
    if run.d:
        figs["gains"] = fig_gains(run)
    tm = run.log.timing
    if tm["step"].size and (measured(tm["compute"]) or measured(tm["lateness"])):
        figs["timing"] = fig_timing(run)
    return figs


def render_png(figs: dict[str, Figure], dpi: int = DPI) -> dict[str, bytes]:
    """Each figure rendered once as PNG bytes (for files and the HTML report alike)."""
    import io

    out = {}
    for name, fig in figs.items():
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=dpi)
        out[name] = buf.getvalue()
    return out


def save_figures(figs: dict[str, Figure] | dict[str, bytes], directory: str | Path, dpi: int = DPI) -> list[Path]:
    """Write ``directory/<name>.png`` for each figure (or pre-rendered PNG bytes)."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    out = []
    for name, fig in figs.items():
        p = d / f"{name}.png"
        if isinstance(fig, bytes):
            p.write_bytes(fig)
        else:
            fig.savefig(p, dpi=dpi)
        out.append(p)
    return out
