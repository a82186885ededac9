"""``cosim study run | scenario | report``: sweeps and Monte Carlo over scenarios on Dask.

    cosim study run STUDY.toml [--scheduler ADDRESS] [--workers N] [--out DIR] [--limit N] [--set KEY=VALUE]
    cosim study scenario DIR RUN_ID > run.toml
    cosim study report DIR [--html FILE] [--json]

Exit codes: 0 success (diverged runs are results), 1 some runs failed (``run``: their rows hold the
errors), 2 error
(bad study file, unknown folder or run id).
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path
from typing import Any, NoReturn

import typer

study_app = typer.Typer(help="Studies: parameter sweeps and Monte Carlo over scenarios, run on Dask "
                             "(docs/STUDIES.md).", no_args_is_help=True)


def _fail(message: str, code: int = 2) -> NoReturn:
    typer.echo(f"cosim: error: {message}", err=True)
    raise typer.Exit(code)


def parse_sets(items: list[str] | None) -> dict[str, Any]:
    """``KEY=VALUE`` pairs; VALUE is read as TOML (``0.5``, ``"static"``, ``[1, 2]``), else kept as text."""
    out: dict[str, Any] = {}
    for item in items or []:
        key, sep, raw = item.partition("=")
        if not sep or not key.strip():
            _fail(f"--set {item!r}: write KEY=VALUE, e.g. --set run.t_end=1.0")
        try:
            value = tomllib.loads(f"v = {raw}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw
        out[key.strip()] = value
    return out


@study_app.command("run")
def run_cmd(
    study: Path = typer.Argument(..., help="study TOML file"),
    scheduler: str | None = typer.Option(None, "--scheduler",
                                            help="address of a running Dask scheduler (default: a LocalCluster "
                                                 "on 127.0.0.1)"),
    workers: int | None = typer.Option(None, "--workers", min=1,
                                          help="LocalCluster worker processes (default: one per core)"),
    out: Path | None = typer.Option(None, "--out", "-o", help="study folder (default logs/studies/NAME)"),
    limit: int | None = typer.Option(None, "--limit", min=1, help="run only N runs spread over the study"),
    sets: list[str] | None = typer.Option(None, "--set", help="KEY=VALUE override of every run's scenario, "
                                             "e.g. --set run.t_end=1.0, or of the [study] table, e.g. "
                                             "--set study.transient=0.5 (repeatable)"),
    progress: bool | None = typer.Option(None, "--progress/--no-progress",
                                            help="progress bar (default: on a terminal; else a line every 5 %)"),
    retry_failed: bool = typer.Option(False, "--retry-failed", help="run the failed runs again (diverged runs "
                                      "are results and stay)"),
) -> None:
    """Run a study: one Dask task per run, one Parquet row per run as it finishes; resumable."""
    from cosim.study import StudyError, run_study
    from cosim.study.runner import default_out
    from cosim.study.spec import load_study

    try:
        st = load_study(study)
        out_dir = out or default_out(st)
        table = run_study(st, out_dir, scheduler=scheduler, workers=workers, limit=limit,
                          overrides=parse_sets(sets), progress=progress,
                          retry_failed=retry_failed)
    except StudyError as exc:
        _fail(str(exc))
    except OSError as exc:
        _fail(f"{exc}")
    counts = table["status"].value_counts().to_dict()
    typer.echo(f"study {st.name}: {len(table)} runs in {out_dir} ("
               + ", ".join(f"{k} {v}" for k, v in sorted(counts.items())) + ")")
    bad = table[table["status"] != "ok"]
    for _, row in bad.head(5).iterrows():
        typer.echo(f"  {row['status']}: {row['run_id']}: {str(row['error'])[:200]}", err=True)
    if counts.get("failed"):
        raise typer.Exit(1)


@study_app.command("scenario")
def scenario_cmd(
    directory: Path = typer.Argument(..., help="study folder"),
    run_id: str = typer.Argument(..., help="run id (the table's run_id column)"),
) -> None:
    """Print the scenario TOML of one run (``cosim run`` it to reproduce the run)."""
    from cosim.study import scenario_text

    try:
        typer.echo(scenario_text(directory, run_id), nl=False)
    except KeyError as exc:
        _fail(str(exc.args[0]))
    except FileNotFoundError as exc:
        _fail(str(exc))


@study_app.command("report")
def report_cmd(
    directory: Path = typer.Argument(..., help="study folder"),
    html: Path | None = typer.Option(None, "--html", help="write a self-contained HTML report"),
    as_json: bool = typer.Option(False, "--json", help="print the summary as JSON"),
) -> None:
    """Per-factor summary (mean / worst / share contained), the step map's verdict, and figures."""
    from cosim.study.report import build_report, format_text, write_html

    try:
        r = build_report(directory)
    except FileNotFoundError as exc:
        _fail(str(exc))
    if as_json:
        typer.echo(json.dumps(r.to_dict()))
    else:
        typer.echo(format_text(r))
    if html is not None:
        write_html(r, html)
        if not as_json:
            typer.echo(f"HTML report: {html}")


def register(app: typer.Typer) -> None:
    """Add ``cosim study`` to the ``cosim`` app."""
    app.add_typer(study_app, name="study")
