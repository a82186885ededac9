"""The ``cosim`` command line (typer). One module per command group; this one holds ``run``."""

from __future__ import annotations

import json
import os
import sys
import time
from enum import StrEnum
from pathlib import Path
from typing import TYPE_CHECKING, Any, NoReturn

from cosim.runtime.launch import BLAS_THREAD_VARS

for _var in BLAS_THREAD_VARS:  # before numpy loads (cosim.runtime.launch says why)
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402
import typer  # noqa: E402

from cosim.cli import option_help  # noqa: E402

if TYPE_CHECKING:
    from cosim.live import LiveView
    from cosim.result import RunResult
    from cosim.scenario import Scenario

# Help texts are plain text (no Rich markup): units are written as "[s]", which Rich would take for a
# markup tag and drop; plain help also shows flags without a "<bool>" value and degrades to any terminal.
HELP_MARKUP = None


def _usage_name(self) -> str:
    """A positional argument in usage lines as the README writes it: ``SCENARIO``, ``[NAME]``, ``FILES...``
    (typer 0.29 writes ``{scenario}``)."""
    name = self.metavar if self.metavar is not None else self.name.upper()
    name = name if self.required else f"[{name}]"
    return name + ("..." if self.nargs != 1 else "")


# a deliberate patch of typer's method (checked with the typer range in pyproject.toml)
typer.core.TyperArgument._usage_display_name = _usage_name  # type: ignore[method-assign]

app = typer.Typer(help="Co-simulation of multi-agent containment control: FMU plants, controllers over "
                       "Zenoh, MCAP logs.", no_args_is_help=True, add_completion=False,
                  pretty_exceptions_enable=False, rich_markup_mode=HELP_MARKUP)


@app.callback()
def _group() -> None:
    """Co-simulation of multi-agent containment control: FMU plants, controllers over Zenoh, MCAP logs."""
    # a callback keeps ``cosim`` a group of commands when only ``run`` is loaded (_register_groups):
    # typer turns an app of one command into that command, and ``cosim run X`` would take "run" for X


class Mode(StrEnum):
    distributed = "distributed"
    inprocess = "inprocess"


def fail(message: str, code: int = 2) -> NoReturn:
    typer.echo(f"cosim: error: {message}", err=True)
    raise typer.Exit(code)


def load_or_exit(path: Path, t_end: float | None = None, step: float | None = None):
    from cosim.scenario import ScenarioError, load_scenario

    try:
        s = load_scenario(path)
        return s.with_overrides(t_end=t_end, step=step) if (t_end or step) else s
    except ScenarioError as exc:
        fail(str(exc))


def default_log_path(name: str) -> Path:
    return Path("logs") / f"{name}-{time.strftime('%Y%m%d-%H%M%S')}.mcap"


def _log_kept(out: Path) -> str:
    """Where the log is -- only if one was written (a run can fail before its log is created)."""
    return f"the log written so far is in {out}" if out.exists() else "no log was written"


def _jsonable(obj):
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    raise TypeError(type(obj).__name__)


def _node_help(knob: str) -> str:
    """The failure-detector options share their help texts with ``cosim node scheduler``."""
    return str(getattr(option_help, f"HELP_{knob}"))


LIVE_DEFAULT = "127.0.0.1:8765"


def _is_live_value(word: str) -> bool:
    """Is the word after ``--live`` its value? ``HOST:PORT``, ``:PORT`` or a bare ``HOST`` are; an option
    (``-...``), a scenario file (``*.toml``) or a path (``/``) are not."""
    if word.startswith("-") or word.lower().endswith(".toml") or "/" in word or "\\" in word:
        return False
    return ":" in word or not Path(word).exists()


def expand_live(args: list[str]) -> list[str]:
    """``--live`` takes an optional value (typer 0.29 has no optional option values without its deprecated
    ``is_flag``/``flag_value`` form): a ``--live`` not followed by a value (:func:`_is_live_value`) gets the
    default address, so ``--live``, ``--live --no-progress``, ``--live SCENARIO`` and ``--live HOST:PORT`` all
    work in any position. Words after ``--`` are left alone."""
    out: list[str] = []
    for i, word in enumerate(args):
        if word == "--":
            return out + args[i:]
        out.append(word)
        if word == "--live" and (i + 1 == len(args) or not _is_live_value(args[i + 1])):
            out.append(LIVE_DEFAULT)
    return out


class RunCommand(typer.core.TyperCommand):
    """``cosim run``: its argument list passes through :func:`expand_live` first."""

    def parse_args(self, ctx, args: list[str]) -> list[str]:
        return super().parse_args(ctx, expand_live(list(args)))


@app.command(cls=RunCommand)
def run(
    scenario: Path = typer.Argument(..., help="scenario TOML file"),
    mode: Mode = typer.Option(Mode.distributed, help="distributed: one process per plant and controller "
                              "over Zenoh; inprocess: everything in this process"),
    out: Path | None = typer.Option(None, "--out", "-o", help="MCAP log (default logs/NAME-TIME.mcap)"),
    as_json: bool = typer.Option(False, "--json", help="print the run summary as JSON on stdout"),
    t_end: float | None = typer.Option(None, "--t-end", help="override the scenario's horizon [s]"),
    step: float | None = typer.Option(None, "--step", help="override the scenario's macro step [s]"),
    progress: bool | None = typer.Option(None, "--progress/--no-progress",
                                            help="progress bar (default: only on a terminal; without one, a line "
                                                 "at the start, every 10 % and at the end)"),
    connect: list[str] | None = typer.Option(None, "--connect", help="Zenoh endpoint(s) to connect to, e.g. "
                                                "tcp/HOST:7447"),
    listen: list[str] | None = typer.Option(None, "--listen", help="Zenoh endpoint(s) the scheduler listens "
                                               "on (default: the scenario's [network] listen)"),
    group_size: int | None = typer.Option(None, "--group-size", help="plant and controller nodes hosted per "
                                             "worker process (default: the scenario's, 1 = a process each)"),
    pacing: str | None = typer.Option(None, "--pacing", help="asap (as fast as the slowest node) | realtime"),
    rt_factor: float | None = typer.Option(None, "--rt-factor", help="with --pacing realtime: simulated "
                                              "seconds per wall-clock second (2 = twice as fast)"),
    heartbeat_timeout: float | None = typer.Option(None, "--heartbeat-timeout", help=_node_help("HEARTBEAT")),
    lease: float | None = typer.Option(None, "--lease", help=_node_help("LEASE")),
    step_timeout: float | None = typer.Option(None, "--step-timeout", help=_node_help("STEP")),
    stall_timeout: float | None = typer.Option(None, "--stall-timeout", help=_node_help("STALL")),
    startup_timeout: float | None = typer.Option(None, "--startup-timeout",
                                                 help="[s] how long to wait for every node to be alive and ready "
                                                      "(default: the scenario's network.startup_timeout, else "
                                                      "120 + 2 per process)"),
    live: str | None = typer.Option(None, "--live", metavar="[HOST:PORT]",
                                       help="serve the run to Foxglove over WebSocket while it runs; the "
                                            f"value is optional, in any position (default {LIVE_DEFAULT}; "
                                            "docs/FOXGLOVE.md)"),
    live_rate: float = typer.Option(50.0, "--live-rate", help="live view: steps served per second"),
    topology: str | None = typer.Option(None, "--topology", help="mesh (nodes linked directly; the default "
                                           "without authentication or TLS) | hub (every node a client of the "
                                           "scheduler's session, which routes all messages)"),
    cluster: str | None = typer.Option(None, "--cluster", metavar="ADDRESS",
                                          help="run the nodes on the workers of the running Dask scheduler at "
                                               "ADDRESS, e.g. tcp://HOST:8786 (default: the scenario's [network] "
                                               "cluster; docs/DISTRIBUTED.md)"),
    zenoh_auth: str | None = typer.Option(None, "--zenoh-auth", help=_node_help("ZENOH_AUTH")),
) -> None:
    """Run a scenario end to end and write its MCAP log."""
    from cosim.build import StepSizeError
    from cosim.errors import ControlError, CosimError
    from cosim.paths import OutputPathError, check_output_file

    s = load_or_exit(scenario, t_end, step)
    out = out or default_log_path(s.name)
    try:
        check_output_file(out, "LOG")
    except OutputPathError as exc:
        fail(str(exc))
    from cosim import runstop

    runstop.handle_sigterm()  # issue 9: SIGTERM ends the run like Ctrl-C (exit 143)
    view = _start_live(s, live, live_rate) if live is not None else None
    try:
        result = _run_scenario(s, mode, out, progress, view, dict(
            connect=connect, listen=listen, group_size=group_size, pacing=pacing, rt_factor=rt_factor,
            heartbeat_timeout=heartbeat_timeout, lease=lease, step_timeout=step_timeout, stall_timeout=stall_timeout,
            startup_timeout=startup_timeout, cluster=cluster, topology=topology, zenoh_auth=zenoh_auth))
    except StepSizeError as exc:
        fail(str(exc))
    except runstop.Terminated:
        fail(f"terminated (SIGTERM); the log written so far is in {out}", 143)
    except runstop.LogWriteError as exc:
        fail(str(exc), 1)
    except KeyboardInterrupt as exc:
        at = getattr(exc, "step", None)  # the in-process runner says where it stopped
        fail(f"interrupted{'' if at is None else f' at step {at}'}; {_log_kept(out)}", 130)
    except CosimError as exc:  # every error of the framework: a scenario, a plant, a node, the log
        where = f"{scenario}: " if isinstance(exc, ControlError) else ""  # the graph or design: the file's
        fail(f"{where}{exc} ({_log_kept(out)})", 1)
    finally:
        if view is not None:
            view.stop()
    echo_result(result, as_json)


def _run_scenario(s: Scenario, mode: Mode, out: Path, progress: bool | None, view: LiveView | None,
                  distributed: dict[str, Any]) -> RunResult:
    """The run of ``cosim run``, in process or distributed (``distributed``: the rest of its
    :class:`~cosim.runtime.execution.DistributedOptions`); the metrics channels are added to its log."""
    from cosim.analysis.metrics import write_metrics
    from cosim.fmu.stdio import StdoutToStderr

    with StdoutToStderr():  # what FMUs print goes to stderr: stdout is the run's summary (--json) only
        if mode is Mode.inprocess:
            from cosim.inprocess import run_inprocess

            return run_inprocess(s, out=out, progress=progress, live=view, log_finish=[write_metrics])
        from cosim.runtime.execution import DistributedOptions, run_distributed

        return run_distributed(s, DistributedOptions(out=out, progress=progress, live=view,
                                                     log_finish=[write_metrics], **distributed))


def echo_result(result, as_json: bool = False) -> None:
    """What ``cosim run`` (and ``cosim node scheduler``) print at the end: warnings, then the summary line and
    each follower's distance to the leaders' hull (or the JSON summary)."""
    for w in result.warnings:
        typer.echo(f"cosim: warning: {w}", err=True)
    if as_json:
        typer.echo(json.dumps(result.to_json(), default=_jsonable))
    else:
        stats = getattr(result, "stats", None)  # distributed: start-up and stepping apart
        if stats is not None:
            first = stats.first_step_since_process_start_s
            since = f"first step {first:.1f} s after the command started, " if first == first else ""
            rate = f"{since}nodes ready in {stats.startup_s:.1f} s, then {stats.steps_per_s:,.0f} steps/s"
        else:
            rate = f"{result.steps / max(result.wall_s, 1e-9):,.0f} steps/s"
        typer.echo(f"{result.steps} steps in {result.wall_s:.2f} s ({rate}), log {result.log_path}")
        for name, dist in result.hull_distance_final.items():
            typer.echo(f"  follower {name}: distance to the leaders' hull at t_end = {dist:.3e}")


def _start_live(s, address: str, rate: float):
    """The live view of ``cosim run --live`` (cosim/live), started before the run; exit 2 if it cannot."""
    from cosim.live import LiveView, LiveViewError, parse_address

    try:
        host, port = parse_address(address)
        view = LiveView.for_scenario(s, host, port, rate_hz=rate)
    except LiveViewError as exc:
        fail(str(exc))
    typer.echo(f"cosim: live view on {view.url} (Foxglove: Open connection > Foxglove WebSocket)", err=True)
    return view


#: the first word of a command line -> the module that defines that command (or group)
COMMAND_MODULES: dict[str, str] = {
    "fmu": "fmu_cmd", "analyze": "analysis_cmd", "export": "analysis_cmd", "compare": "analysis_cmd",
    "replay": "analysis_cmd", "node": "node_cmd", "scenario": "node_cmd", "layout": "live_cmd",
    "serve": "live_cmd", "study": "study_cmd", "protocol": "protocol_cmd", "design": "design_cmd",
}
OWN_COMMANDS = ("run",)  # defined in this module


def _register_groups(argv: list[str]) -> None:
    """Command groups live in their own modules; each adds itself to ``app``. When this process is the ``cosim``
    program, only the module of the command being run is loaded (all of them for ``--help`` or an unknown
    command): ``cosim run`` starts a scheduler and ``cosim node ...`` a node, and neither should pay for pandas
    and the analysis (~0.5 s of CPU). Imported by anything else (a test, a notebook), ``app`` has every command."""
    import importlib

    program = Path(argv[0]) if argv else Path()
    is_cosim = program.name == "cosim" or program.parts[-2:] == ("cosim", "__main__.py")
    first = next((a for a in argv[1:] if not a.startswith("-")), None) if is_cosim else None
    if first in OWN_COMMANDS:
        modules: tuple[str, ...] = ()
    elif first in COMMAND_MODULES:
        modules = (COMMAND_MODULES[first],)
    else:
        modules = tuple(dict.fromkeys(COMMAND_MODULES.values()))
    for module in modules:
        try:
            mod = importlib.import_module(f"cosim.cli.{module}")
        except ModuleNotFoundError as exc:
            if exc.name != f"cosim.cli.{module}":
                raise
            continue
        mod.register(app)


_register_groups(sys.argv)


def main() -> None:
    """Run the CLI; the process ends with its exit status through the ordinary interpreter exit."""
    import atexit
    import gc

    # issue 21: the exit does not collect the command's objects one by one (after a distributed run
    # 0.7 s of CPU, seconds on a loaded machine, measured); every log and file is closed explicitly
    # before, and the OS frees the memory. Registered first, so it runs after every other atexit hook.
    atexit.register(gc.freeze)
    app()


if __name__ == "__main__":
    main()
