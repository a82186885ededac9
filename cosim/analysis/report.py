"""One self-contained HTML page per run: the analysis tables and the figures (base64 PNG)."""

from __future__ import annotations

import base64
import html
import io
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from matplotlib.figure import Figure

from .containment import Analysis, RunData, analyze, load_run

__all__ = ["render_html", "write_html"]

_CSS = """
body{font-family:system-ui,sans-serif;max-width:1100px;margin:2em auto;color:#222;padding:0 1em}
h1{font-size:1.4em} h2{font-size:1.15em;border-bottom:1px solid #ccc;padding-bottom:.2em;margin-top:1.6em}
table{border-collapse:collapse;margin:.5em 0;font-size:.9em;max-width:100%}
td,th{border:1px solid #ddd;padding:.25em .6em;text-align:left;vertical-align:top;overflow-wrap:anywhere}
th{background:#f4f4f4} td.n{text-align:right;white-space:nowrap;font-variant-numeric:tabular-nums}
.warn{color:#a40;} .bad{color:#b00;font-weight:bold} .ok{color:#070}
.banner{background:#fde8e8;border:2px solid #b00;color:#800;padding:.6em 1em;font-weight:bold}
details{margin:.5em 0} summary{cursor:pointer;color:#555}
img{max-width:100%;border:1px solid #eee;margin:.4em 0} code{background:#f6f6f6;padding:0 .2em}
"""


# column and row names of the report for people: words and units (keys of Analysis.to_dict());
# a key not listed is shown as words with its unit suffix ("_s" -> "[s]"), never as snake_case
LABELS: dict[str, str] = {
    "run_id": "run id", "name": "name", "mode": "mode", "law": "law", "h_s": "macro step h [s]",
    "steps_planned": "steps planned", "log_every": "logged every (steps)", "horizon_s": "horizon t_end [s]",
    "samples": "samples", "t_first_s": "first sample [s]", "t_last_s": "last sample [s]",
    "complete": "log complete", "followers": "followers", "leaders": "leaders",
    "state_signal": "state signal", "hull_weights_from": "hull weights from", "transient_s": "transient [s]",
    "tol": "tolerance (state units)", "status": "status",
    "hull_distance_final_max": "hull distance at the end, worst follower",
    "hull_distance_post_max": "hull distance, post-transient max", "hull_distance_ultimate": "ultimate band",
    "all_entered_tol_at_s": "last entry into tol (depends on the horizon) [s]",
    "contained_at_end": "within tol at the last sample", "xi_norm_final": "||ξ|| at the end",
    "xi_norm_max": "||ξ|| max", "xi_norm_post_max": "||ξ|| post-transient max",
    "xi_entered_tol_at_s": "||ξ|| last entry into tol [s]", "follower": "follower",
    "hull_distance_final": "hull distance at the end", "hull_distance_max": "hull distance max",
    "entered_tol_at_s": "last entry into tol [s]", "entry_time_s": "entry time [s]",
    "d_initial": "d_i(0)", "d_final": "d_i at the end", "d_max": "d_i max", "d_post_max": "d_i post-transient max",
    "d_growth_last_10pct": "d_i growth over the last 10 %", "bound_xi_norm": "bound on ||ξ||",
    "observed_post_max": "observed ||ξ||, post-transient max", "observed_final": "observed ||ξ|| at the end",
    "holds": "holds", "ratio": "observed / bound", "formula": "formula", "judged_by": "judged by",
    "reason": "reason", "records": "records", "wall_s": "wall time [s]", "steps_per_s": "steps per second",
    "realtime_factor": "real-time factor", "slowest_step_s": "slowest step [s]", "overruns": "overruns",
    "overrun_fraction": "overrun fraction", "index": "#", "description": "manipulator",
    "t_start_s": "window start [s]", "t_end_s": "window end [s]", "recovered_after_s": "recovered after [s]",
    "recovery_until_s": "judged until [s]", "steps": "steps", "stop reason": "stop reason", "key": "",
    "value": "", "t": "t [s]", "kind": "kind", "node": "node", "message": "message", "agent": "agent",
    "error": "error", "failed_step": "failed at step", "last_complete_step": "last complete step",
}
_STATS = {"mean": "mean", "p50": "median", "p99": "99th percentile", "max": "max"}


def label(key: str) -> str:
    """The report's name of a key (:data:`LABELS`; else words, with ``_s`` as ``[s]``)."""
    if key in LABELS:
        return LABELS[key]
    base, _, stat = key.partition(".")
    if stat in _STATS and base in ("compute_s", "lateness_s"):
        return f"{'compute time per step' if base == 'compute_s' else 'lateness'}, {_STATS[stat]} [s]"
    words = key[:-2] + " [s]" if key.endswith("_s") else key
    return words.replace("_", " ")


def _plain(v: Any) -> Any:
    """A value of the run summary as people read it: a stored Python/JSON mapping as ``k: v, ...``."""
    if isinstance(v, str) and v[:1].isdigit() and len(v) > 8:  # a stored float: 1.2457254640000883
        try:
            return f"{float(v):.4g}"
        except ValueError:
            return v
    if isinstance(v, str) and v[:1] in "{[":
        import ast

        try:
            v = ast.literal_eval(v)
        except (ValueError, SyntaxError):
            return v
    if isinstance(v, dict):
        return ", ".join(f"{k}: {_fmt_num(x)}" for k, x in v.items())
    if isinstance(v, list):
        return ", ".join(str(_fmt_num(x)) for x in v)
    return v


def _fmt_num(v: Any) -> Any:
    return f"{v:.4g}" if isinstance(v, float) else v


def _fmt(v: Any, judge: bool = False) -> str:
    """A cell's HTML; booleans are coloured only where they are a verdict (``judge``)."""
    if v is None:
        return "&ndash;"
    if isinstance(v, bool):
        if not judge:
            return "yes" if v else "no"
        return '<span class="ok">yes</span>' if v else '<span class="bad">no</span>'
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, (list, dict)):
        return html.escape(str(_plain(v)))
    return html.escape(str(v))


def _table(rows: list[dict[str, Any]], cols: list[str] | None = None, judge: tuple[str, ...] = (),
           labels: dict[str, str] | None = None) -> str:
    """Text left-aligned, numbers right-aligned; the columns in ``judge`` are coloured verdicts; headers
    are ``labels[key]``, else :func:`label`."""
    if not rows:
        return "<p>&ndash;</p>"
    cols = cols or list(dict.fromkeys(k for r in rows for k in r))
    head = "".join(f"<th>{html.escape((labels or {}).get(c) or label(c))}</th>" for c in cols)
    body = []
    for r in rows:
        cells = "".join(
            f'<td{_num_class(r.get(c))}>{_fmt(r.get(c), c in judge)}</td>' for c in cols
        )
        body.append(f"<tr>{cells}</tr>")
    return f"<table><tr>{head}</tr>{''.join(body)}</table>"


def _num_class(v: Any) -> str:
    return ' class="n"' if isinstance(v, (int, float)) and not isinstance(v, bool) else ""


def _kv(d: dict[str, Any]) -> str:
    """A two-column table of a mapping: a row per key (named by :func:`label`), nested mappings left out."""
    return _table([{"key": label(k), "value": _plain(v)} for k, v in d.items()
                   if not isinstance(v, dict) and k != "banner"])


def _verdict(v: dict[str, Any]) -> str:
    """The verdict section (:mod:`cosim.analysis.ultimate`): ``contained: yes/no`` and how it was judged."""
    if not v:
        return ""
    yes = bool(v.get("contained"))
    out = [(f'<p style="font-size:1.15em">contained: <span class="{"ok" if yes else "bad"}">{"yes" if yes else "no"}'
            f"</span> &mdash; {html.escape(str(v.get('reason')))}</p>")]
    if "ultimate_band" in v:
        rows = {
            "ultimate band (max hull distance of the worst follower over the last window)": v["ultimate_band"],
            "the same over the window before": v.get("band_previous_window"),
            "window [s]": f"{v['window_s']:.4g} ({v['window_from_s']:.4g} .. {v['window_to_s']:.4g} s): "
                          f"{v['window_source']}",
            "band settled (the two windows within 0.1 tol)": bool(v.get("settled")),
            "entry level: max(tol, band + 0.1 tol)": v.get("entry_level"),
            "entry time: the hull distance stays within the entry level from [s]": v.get("entry_time_s"),
            "||ξ|| ultimate band": v.get("xi_ultimate_band"),
        }
        if v.get("bound_name"):
            rows[f"bound on ||ξ|| of {v['bound_name']}"] = v.get("bound_xi_norm")
            rows["||ξ|| band within the bound"] = bool(v.get("within_bound"))
        out.append(_table([{"key": k, "value": x} for k, x in rows.items()]))
    return "".join(out)


def _rates_html(rates: dict[str, Any]) -> list[str]:
    """The agent-periods section of a multi-rate run (:mod:`cosim.analysis.rates`)."""
    rows = [{"agent": a, **r} for a, r in rates["agents"].items()]
    return ["<h2>Agent periods (multi-rate run)</h2>",
            f"<p class=\"warn\">{html.escape(rates['note'])}.</p>",
            f"<p>Held values: {html.escape(rates['held_values'])}.</p>",
            "<p>Macro-step advisor per agent: "
            f"{html.escape(str((rates.get('advisor') or {}).get('message', '-')))}</p>",
            _table(rows, ["agent", "period", "period_s", "phase", "updates", "u_samples", "u_changes",
                          "u_changes_between_updates"])]


def _png(fig: Figure | bytes, dpi: int = 130) -> str:
    if not isinstance(fig, bytes):
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=dpi)
        fig = buf.getvalue()
    return base64.b64encode(fig).decode("ascii")


def render_html(source, analysis: Analysis | None = None, figures: Mapping[str, Figure | bytes] | None = None) -> str:
    """The report page as a string (``source``: log path, RunLog or RunData; ``figures``:
    matplotlib figures or PNG bytes, default :func:`cosim.analysis.plots.make_figures`)."""
    from .plots import make_figures

    run = source if isinstance(source, RunData) else load_run(source)
    a = analysis or analyze(run)
    figs: Mapping[str, Figure | bytes] = figures if figures is not None else make_figures(run, a)
    d = a.to_dict()
    parts = [
        "<!DOCTYPE html><html><head><meta charset='utf-8'>",
        f"<title>cosim run {html.escape(str(d['run'].get('run_id') or Path(a.path).name))}</title>",
        f"<style>{_CSS}</style></head><body>",
        f"<h1>cosim run report: <code>{html.escape(Path(a.path).name)}</code></h1>",
    ]
    if d["run"].get("banner"):  # a failed or interrupted run says so before anything else
        parts.append(f'<p class="banner">{html.escape(d["run"]["banner"])}</p>')
    elif not d["run"]["complete"]:
        parts.append('<p class="bad">The log is incomplete (truncated or damaged); analysed up to its last complete '
                     'record.</p>')
    if d["warnings"]:
        parts.append("<ul>" + "".join(f'<li class="warn">{html.escape(w)}</li>' for w in d["warnings"]) + "</ul>")
    parts += ["<h2>Verdict</h2>", _verdict(d.get("verdict") or {})]
    parts += ["<h2>Run</h2>", _kv(d["run"])]
    if d.get("rates"):  # issue 27: a multi-rate run shows each agent's period
        parts += _rates_html(d["rates"])
    if d["containment"]:
        parts += ["<h2>Containment</h2>", _kv(d["containment"])]
        rows = [{"follower": f, **r} for f, r in d["followers"].items()]
        parts.append(_table(rows))
    if d["gains"]:
        parts += ["<h2>Adaptive gains d<sub>i</sub></h2>",
                  _table([{"follower": f, **g} for f, g in d["gains"].items()])]
    own = [b for b in d["bounds"] if b.get("applies")]
    other = [b for b in d["bounds"] if not b.get("applies")]
    if own:
        law = d["run"].get("law") or "this run's"
        parts += [
            f"<h2>Residual-set bound of the {html.escape(law)} law (design) vs observed ||&xi;||</h2>",
            _table(own, ["name", "bound_xi_norm", "observed_post_max", "observed_final", "holds", "ratio",
                         "formula", "judged_by"] + (["assumes"] if d.get("rates") else []), judge=("holds",)),
        ]
    if other:
        parts += [
            f"<details><summary>Bounds of the other laws ({len(other)}; they do not apply to this run)</summary>",
            _table(other, ["name", "bound_xi_norm", "formula", "reason"]),
            "</details>",
        ]
    if d["timing"].get("records"):
        tm = dict(d["timing"])
        flat = {k: v for k, v in tm.items() if not isinstance(v, dict)}
        for k in ("compute_s", "lateness_s"):  # present only where the runner measured them
            for s, v in (tm.get(k) or {}).items():
                flat[f"{k}.{s}"] = v
        parts += ["<h2>Timing</h2>", _kv(flat)]
    if d.get("manipulation"):
        parts += ["<h2>Containment per manipulation window</h2>",
                  _table(d["manipulation"], ["index", "description", "t_start_s", "t_end_s", "followers",
                                             "hull_distance_max", "xi_norm_max", "hull_distance_end",
                                             "recovered_after_s", "recovery_until_s"])]
    ev = d["events"]
    parts += ["<h2>Events</h2>", _kv({**ev["counts"], "stop reason": ev["stop_reason"]})]
    if ev["faults"]:
        parts.append(_table(ev["faults"]))
    if d["summary"]:
        parts += ["<h2>Run summary (cosim.summary)</h2>", _kv(d["summary"])]
    parts.append("<h2>Figures</h2>")
    for name, fig in figs.items():
        parts.append(f"<h3>{html.escape(name)}</h3>"
                     f"<img alt='{html.escape(name)}' src='data:image/png;base64,{_png(fig)}'>")
    parts.append("</body></html>")
    return "\n".join(parts)


def write_html(source, path: str | Path, analysis: Analysis | None = None,
               figures: Mapping[str, Figure | bytes] | None = None) -> Path:
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(render_html(source, analysis, figures), encoding="utf-8")
    return p
