"""``cosim analyze | export | compare | replay``: post analysis from an MCAP log alone.

Exit codes: 0 success / match, 1 differ (compare, replay), 2 error (unreadable log, bad options).
Warnings (e.g. a truncated log) go to stderr; ``--json`` output on stdout stays clean.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import NoReturn

import typer

from cosim.analysis.containment import DEFAULT_TOL


def _fail(message: str, code: int = 2) -> NoReturn:
    typer.echo(f"cosim: error: {message}", err=True)
    raise typer.Exit(code)


def _warn(messages) -> None:
    for w in messages:
        typer.echo(f"cosim: warning: {w}", err=True)


def _read(path: Path):
    from cosim.log import LogError, read_log

    try:
        return read_log(path)
    except LogError as exc:
        _fail(str(exc))
    except OSError as exc:
        _fail(f"{path}: {exc.strerror or exc}")


def analyze_cmd(
    log: Path = typer.Argument(..., help="MCAP run log"),
    as_json: bool = typer.Option(False, "--json", help="print the analysis as JSON"),
    plots: Path | None = typer.Option(None, "--plots", help="write the figures (PNG) into this directory"),
    html: Path | None = typer.Option(None, "--html", help="write a self-contained HTML report"),
    tol: float = typer.Option(DEFAULT_TOL, "--tol",
                              help="tolerance band for the hull distance and ||xi|| (in the state's units)"),
    transient: float | None = typer.Option(
        None, "--transient", help="time excluded from the post-transient maxima [s] (default: 20 % of the horizon)"
    ),
    window: float | None = typer.Option(
        None, "--window", help="window of the ultimate band and the verdict [s] (default: the leaders' common "
        "input period; docs/STUDIES.md, The containment verdict)"),
    write_back: bool = typer.Option(False, "--write-back",
                                    help="add the containment metrics to the log as /metrics/... channels"),
) -> None:
    """The containment verdict (contained: yes/no, ultimate band, entry time), containment error, hull
    distances, gains, bounds, timing and events of a run."""
    from cosim.analysis.containment import analyze, format_text, load_run
    from cosim.paths import OutputPathError, check_output_dir, check_output_file

    try:
        if plots is not None:
            check_output_dir(plots, "PLOTS")
        if html is not None:
            check_output_file(html, "HTML")
        if write_back:
            check_output_file(log, "LOG", create_parents=False)
    except OutputPathError as exc:
        _fail(str(exc))
    rl = _read(log)
    try:
        run = load_run(rl)
        a = analyze(run, tol=tol, transient=transient, window=window)
    except ValueError as exc:
        _fail(f"{log}: {exc}")
    _warn(a.warnings)
    if plots is not None or html is not None:
        from cosim.analysis.plots import make_figures, render_png, save_figures

        pngs = render_png(make_figures(run, a))
        if plots is not None:
            for p in save_figures(pngs, plots):
                typer.echo(f"wrote {p}", err=True)
        if html is not None:
            from cosim.analysis.report import write_html

            typer.echo(f"wrote {write_html(run, html, a, pngs)}", err=True)
    if write_back:
        from cosim.analysis.metrics import write_back as add_metrics
        from cosim.log import LogError

        try:
            topics = add_metrics(log)
        except (LogError, ValueError) as exc:
            _fail(str(exc))
        typer.echo(f"wrote {len(topics)} metric channels into {log}", err=True)
    if as_json:
        typer.echo(json.dumps(a.to_dict()))
    else:
        typer.echo(format_text(a))


def export_cmd(
    log: Path = typer.Argument(..., help="MCAP run log"),
    csv: Path | None = typer.Option(None, "--csv", help="write one CSV per signal family into this directory"),
    parquet: Path | None = typer.Option(None, "--parquet", help="write one Parquet file per signal family"),
) -> None:
    """Export the log's signals as DataFrames (index: t in seconds; columns like 1.x[1], components from 1) to CSV or
    Parquet."""
    from cosim.analysis.frames import export

    if csv is not None and parquet is None:
        target, fmt = csv, "csv"
    elif parquet is not None and csv is None:
        target, fmt = parquet, "parquet"
    else:
        _fail("give exactly one of --csv DIR or --parquet DIR")
    from cosim.paths import OutputPathError, check_output_dir

    try:
        check_output_dir(target, fmt.upper())
    except OutputPathError as exc:
        _fail(str(exc))
    rl = _read(log)
    _warn(rl.warnings)
    try:
        paths = export(rl, target, fmt)
    except ImportError as exc:
        _fail(str(exc))
    for p in paths:
        typer.echo(str(p))


def compare_cmd(
    a: Path = typer.Argument(..., help="first MCAP log"),
    b: Path = typer.Argument(..., help="second MCAP log"),
    atol: float = typer.Option(1e-9, "--atol", help="absolute tolerance (in each signal's units)"),
    rtol: float = typer.Option(1e-9, "--rtol", help="relative tolerance (a fraction of max(|a|, |b|))"),
    as_json: bool = typer.Option(False, "--json", help="print the comparison as JSON"),
    common_times: bool = typer.Option(
        False, "--common-times", help="compare only the common time stamps (do not fail on the others)"
    ),
) -> None:
    """Maximum deviation per signal between two logs; exit 0 match, 1 differ, 2 error."""
    from cosim.analysis.compare import compare_logs, format_text

    la, lb = _read(a), _read(b)
    r = compare_logs(la, lb, atol=atol, rtol=rtol, common_times=common_times)
    _warn(r.warnings)
    typer.echo(json.dumps(r.to_dict()) if as_json else format_text(r))
    raise typer.Exit(0 if r.passed else 1)


def replay_cmd(
    log: Path = typer.Argument(..., help="MCAP run log"),
    agent: str = typer.Option(..., "--agent", help="the agent whose controller is replayed"),
    as_json: bool = typer.Option(False, "--json", help="print the result as JSON"),
    mode: str = typer.Option("auto", "--mode", help="auto | free (the law runs on its own state) | per-step "
                             "(restarted from the recorded state at every step)"),
    atol: float = typer.Option(1e-9, "--atol", help="absolute tolerance for a match (in the command's units)"),
) -> None:
    """Re-run one agent's law on the recorded inputs; exit 0 match, 1 differ, 2 error."""
    from cosim.analysis.replay import ReplayError, format_text, replay

    rl = _read(log)
    try:
        r = replay(rl, agent, mode=mode, atol=atol)
    except ReplayError as exc:
        _fail(str(exc))
    except ValueError as exc:  # bad mode, design errors
        _fail(f"{log}: {exc}")
    typer.echo(json.dumps(r.to_dict()) if as_json else format_text(r))
    raise typer.Exit(0 if r.passed else 1)


def register(app: typer.Typer) -> None:
    """Add the analysis commands to the ``cosim`` app."""
    app.command("analyze")(analyze_cmd)
    app.command("export")(export_cmd)
    app.command("compare")(compare_cmd)
    app.command("replay")(replay_cmd)
