"""``cosim node ...`` (one participant of a distributed run) and ``cosim scenario generate``.

    cosim node plant      --agent 3 --run-id ID --connect tcp/HOST:PORT [auth/TLS flags]
    cosim node controller --agent 3 --run-id ID --connect tcp/HOST:PORT [auth/TLS flags]
    cosim node worker     --name 0 --plants 1,2 --controllers 1,2 --run-id ID --connect ...
    cosim node scheduler  SCENARIO --listen tcp/0.0.0.0:7447 [--external] [--run-id ID] [-o LOG]
    cosim scenario generate --followers N --leaders M --seed S -o FILE

A node fetches everything else (scenario, design, step, window) from the scheduler of its run.
See ``docs/DISTRIBUTED.md``.
"""

from __future__ import annotations

import functools
import inspect
import os
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import typer

from cosim.runtime.node_main import SHARED_FLAGS, NodeArgs, run_node

if TYPE_CHECKING:
    from cosim.runtime.execution import DistributedOptions
    from cosim.scenario import Scenario

from cosim.cli.option_help import HELP_HEARTBEAT, HELP_LEASE, HELP_STALL, HELP_STEP, HELP_ZENOH_AUTH

node_app = typer.Typer(help="Run one participant (plant, controller, worker, scheduler) of a distributed run.",
                       no_args_is_help=True, add_completion=False)
scenario_app = typer.Typer(help="Scenario tools.", no_args_is_help=True, add_completion=False)


# the help texts of the options every node command shares; their flags, types and defaults are
# cosim.runtime.node_main.SHARED_FLAGS (which a launched node's fast parser reads too)
SHARED_HELP: dict[str, str] = {
    "run_id": "the run id the scheduler printed",
    "connect": "Zenoh endpoint of the run's scheduler, e.g. tcp/HOST:7447",
    "listen": "Zenoh endpoint(s) this node listens on, e.g. tcp/127.0.0.1:7448 (with --peer)",
    "user": "Zenoh user name (user/password authentication, with --password-env)",
    "password_env": "name of the environment variable that holds the Zenoh password (never given on the command "
                    "line)",
    "tls_root_ca": "PEM file of the CA that signed the scheduler's TLS certificate (for tls/ endpoints)",
    "tls_certificate": "PEM certificate of this node (mutual TLS)",
    "tls_private_key": "PEM private key of --tls-certificate",
    "lease_ms": "Zenoh session lease [ms]: a session silent this long is dropped (default: the run's)",
    "peer": "join as a Zenoh peer listening on --listen (mesh topology, started by the launcher) instead of a "
            "client of the hub",
    "base_dir": "directory the scenario's relative FMU paths are resolved against (default: the scenario file's)",
    "startup_timeout": "[s] how long to keep trying to reach the scheduler, get the run configuration and see the "
                       "partner nodes (default 600; launched nodes get the scheduler's start-up time-out)",
    # issue 9: the run secret (message integrity, docs/DISTRIBUTED.md); never on the command line itself
    "secret_file": "file holding the run secret (64 hex digits, mode 0600) that the scheduler wrote",
    "secret_env": "environment variable holding the run secret (default: COSIM_RUN_SECRET, which the launcher sets)",
    "auth_from_secret": "Zenoh user/password authentication derived from the run secret (a run started with "
                        "--zenoh-auth secret; launched runs always use it)",
}


_OPTIONS = {f.field: typer.Option(f.default, f.flag, help=SHARED_HELP.get(f.field), hidden=f.hidden)
            for f in SHARED_FLAGS}
_USER, _PASSWORD_ENV = _OPTIONS["user"], _OPTIONS["password_env"]  # `cosim node scheduler` offers these too

#: NodeArgs field -> (type, typer option): the command-line definition of each shared option
_SHARED: dict[str, tuple[Any, Any]] = {f.field: (f.annotation, _OPTIONS[f.field]) for f in SHARED_FLAGS}


def _node_command(func: Callable[..., None]) -> Callable[..., None]:
    """``func(own options..., shared: NodeArgs)`` as a typer command whose signature lists its own options
    and then every shared option of :data:`_SHARED`."""
    own = [prm for prm in inspect.signature(func).parameters.values() if prm.name != "shared"]
    shared = [inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY, default=opt, annotation=typ)
              for name, (typ, opt) in _SHARED.items()]

    @functools.wraps(func)
    def command(**kwargs: Any) -> None:
        args = NodeArgs(**{name: kwargs.pop(name) for name in _SHARED})
        func(**kwargs, shared=args)

    command.__signature__ = inspect.Signature(own + shared)  # type: ignore[attr-defined]
    command.__annotations__ = {**{k: v for k, v in func.__annotations__.items() if k != "shared"},
                               **{name: typ for name, (typ, _) in _SHARED.items()}}
    del command.__wrapped__  # typer must read the signature above, not func's
    return command


def _run(name: str, a: NodeArgs, plants: list[str], controllers: list[str]) -> None:
    raise typer.Exit(run_node(name, a, plants, controllers))


@node_app.command()
@_node_command
def plant(agent: str = typer.Option(..., "--agent", help="agent name"), *, shared: NodeArgs) -> None:
    """One plant node: owns the agent's plant, publishes only y_i."""
    _run(f"plant {agent}", shared, [agent], [])


@node_app.command()
@_node_command
def controller(agent: str = typer.Option(..., "--agent", help="agent name"), *, shared: NodeArgs) -> None:
    """One controller node: owns the agent's law; hears only y_i and its neighbours' v_j."""
    _run(f"controller {agent}", shared, [], [agent])


@node_app.command()
@_node_command
def worker(
    name: str = typer.Option(..., "--name", help="worker name (unique in the run)"),
    plants: str = typer.Option("", "--plants", help="comma-separated agents whose plants this worker hosts"),
    controllers: str = typer.Option("", "--controllers", help="comma-separated agents whose controllers it hosts"),
    *,
    shared: NodeArgs,
) -> None:
    """Several plant and controller nodes in one process (same keys and messages)."""
    _run(f"worker {name}", shared, [a for a in plants.split(",") if a], [a for a in controllers.split(",") if a])


@node_app.command()
def scheduler(
    scenario: Path = typer.Argument(..., help="scenario TOML file"),
    out: Path | None = typer.Option(None, "--out", "-o", help="MCAP log (default logs/NAME-TIME.mcap)"),
    listen: list[str] | None = typer.Option(None, "--listen", help="Zenoh endpoint(s) to listen on, e.g. "
                                               "tcp/0.0.0.0:7447 (default: the scenario's [network] listen)"),
    connect: list[str] | None = typer.Option(None, "--connect", help="Zenoh endpoint(s) to connect to"),
    external: bool = typer.Option(False, "--external/--launch",
                                  help="wait for nodes started by hand instead of launching them"),
    run_id: str | None = typer.Option(None, "--run-id", help="run id (default: NAME-random)"),
    t_end: float | None = typer.Option(None, "--t-end", help="override the scenario's horizon [s]"),
    step: float | None = typer.Option(None, "--step", help="override the scenario's macro step [s]"),
    group_size: int | None = typer.Option(None, "--group-size", help="plant and controller nodes hosted per "
                                             "worker process (default: the scenario's, 1 = a process each)"),
    pacing: str | None = typer.Option(None, "--pacing", help="asap (as fast as the slowest node) | realtime"),
    rt_factor: float | None = typer.Option(None, "--rt-factor", help="with --pacing realtime: simulated "
                                              "seconds per wall-clock second (2 = twice as fast)"),
    user: str | None = _USER,
    password_env: str | None = _PASSWORD_ENV,
    startup_timeout: float | None = typer.Option(None, "--startup-timeout",
                                                 help="[s] how long to wait for every node to be alive and ready "
                                                      "(default: the scenario's network.startup_timeout, else 600 "
                                                      "with --external)"),
    heartbeat_timeout: float | None = typer.Option(None, "--heartbeat-timeout", help=HELP_HEARTBEAT),
    lease: float | None = typer.Option(None, "--lease", help=HELP_LEASE),
    step_timeout: float | None = typer.Option(None, "--step-timeout", help=HELP_STEP),
    stall_timeout: float | None = typer.Option(None, "--stall-timeout", help=HELP_STALL),
    progress: bool | None = typer.Option(None, "--progress/--no-progress", help="progress bar (default: only "
                                            "on a terminal; without one, a line at the start, every 10 % and at "
                                            "the end)"),
    secret_file: Path | None = typer.Option(None, "--secret-file", help="the run secret for hand-started nodes: "
                                               "read if the file exists, else written there (mode 0600; default "
                                               "RUN_ID.secret here, removed at the end)"),
    zenoh_auth: str | None = typer.Option(None, "--zenoh-auth", help=HELP_ZENOH_AUTH),
) -> None:
    """The master scheduler (+ recorder) of one run; prints the run id and how to start nodes."""
    from cosim.runtime.execution import DistributedOptions, _run_id

    s = _scheduler_scenario(scenario, t_end, step)
    password = os.environ.get(password_env) if password_env else None
    rid = run_id or _run_id(s.name)
    out = _scheduler_log(out, s.name)
    if external and secret_file is None:
        secret_file = Path(f"{rid}.secret")
    on_listening = _listening_hint(external, rid, secret_file, zenoh_auth)
    _run_scheduler(s, DistributedOptions(
        out=out, listen=listen, connect=connect, external=external, run_id=rid, group_size=group_size,
        pacing=pacing, rt_factor=rt_factor, user=user, password=password, startup_timeout=startup_timeout,
        progress=progress, heartbeat_timeout=heartbeat_timeout, lease=lease, step_timeout=step_timeout,
        stall_timeout=stall_timeout, on_listening=on_listening, secret_file=secret_file, zenoh_auth=zenoh_auth), out)


def _scheduler_scenario(scenario: Path, t_end: float | None, step: float | None) -> Scenario:
    """The scenario of ``cosim node scheduler``, with its overrides; exit 2 on a bad one."""
    from cosim.cli import fail
    from cosim.scenario import ScenarioError, load_scenario

    try:
        s = load_scenario(scenario)
        if t_end or step:
            s = s.with_overrides(t_end=t_end, step=step)
    except ScenarioError as exc:
        fail(str(exc))
    return s


def _scheduler_log(out: Path | None, name: str) -> Path:
    """The log ``cosim node scheduler`` writes (default logs/NAME-TIME.mcap); exit 2 if it cannot be written."""
    import time as _time

    from cosim.cli import fail
    from cosim.paths import OutputPathError, check_output_file

    out = out or Path("logs") / f"{name}-{_time.strftime('%Y%m%d-%H%M%S')}.mcap"
    try:
        check_output_file(out, "LOG")
    except OutputPathError as exc:
        fail(str(exc))
    return out


def _listening_hint(external: bool, rid: str, secret_file: Path | None,
                    zenoh_auth: str | None) -> Callable[[list[str]], None]:
    """What the scheduler prints once the hub accepts connections: with ``--external``, how to start nodes."""

    def on_listening(eps: list[str]) -> None:  # called once the hub accepts connections
        if external:
            here, there = _connect_hint(eps)
            typer.echo(f"run id: {rid}", err=True)
            typer.echo(f"listening on: {' '.join(eps)}", err=True)
            typer.echo(f"run secret in: {secret_file} (copy it, mode 0600, to every node's host)", err=True)
            auth = " --auth-from-secret" if zenoh_auth == "secret" else ""
            typer.echo(f"start nodes with: cosim node plant|controller --agent NAME --run-id {rid} --connect {here} "
                       f"--secret-file {secret_file}{auth}", err=True)
            if there != here:
                typer.echo(f"  (from another host: --connect {there})", err=True)

    return on_listening


def _run_scheduler(s: Scenario, options: DistributedOptions, out: Path) -> None:
    """Run the scheduler (SIGTERM ends it like Ctrl-C) and print the result; exit 1, 130 or 143 on a failure."""
    from cosim.cli import echo_result, fail
    from cosim.errors import CosimError
    from cosim.runstop import Terminated, handle_sigterm
    from cosim.runtime.execution import run_distributed

    handle_sigterm()
    try:
        result = run_distributed(s, options)
    except (CosimError, OSError) as exc:
        fail(f"{exc} (the log written so far is in {out})", 1)
    except Terminated:  # issue 9: SIGTERM like Ctrl-C
        fail(f"terminated (SIGTERM); the log written so far is in {out}", 143)
    except KeyboardInterrupt:
        fail(f"interrupted; the log written so far is in {out}", 130)
    echo_result(result)


def _connect_hint(eps: list[str]) -> tuple[str, str]:
    """The ``--connect`` endpoint of the hub's first listen endpoint for a node on this host, and for one on
    another host (a wildcard address becomes 127.0.0.1 here and this host's name there)."""
    import re
    import socket

    m = re.match(r"^([a-z-]+)/(\[[^\]]+\]|[^:/]+):(\d+)", eps[0]) if eps else None
    if not m:
        return (eps[0] if eps else "ENDPOINT"), (eps[0] if eps else "ENDPOINT")
    proto, host, port = m.groups()
    if host in ("0.0.0.0", "[::]"):
        return f"{proto}/127.0.0.1:{port}", f"{proto}/{socket.gethostname()}:{port}"
    return f"{proto}/{host}:{port}", f"{proto}/{host}:{port}"


@scenario_app.command("generate")
def generate(
    followers: int = typer.Option(..., "--followers", min=1, help="number of followers"),
    leaders: int = typer.Option(..., "--leaders", min=1, help="number of leaders"),
    seed: int = typer.Option(0, "--seed", help="random seed"),
    out: Path = typer.Option(..., "--out", "-o", help="scenario TOML to write"),
    law: str = typer.Option("observer", "--law", help="law kind (observer, static, adaptive, ...)"),
    t_end: float = typer.Option(10.0, "--t-end", help="horizon [s]"),
    step: float | None = typer.Option(None, "--step", help="macro step [s] (default: the law's usual)"),
    extra_edges: float = typer.Option(1.0, "--extra-edges", help="random extra follower edges per follower"),
    kappa: float = typer.Option(0.1, "--kappa", help="boundary-layer width of the law"),
    step_check: str = typer.Option("warn", "--step-check", help="law.step_check: refuse | warn | off"),
) -> None:
    """Write a scenario of the paper's agents (A, B of the example) on a random graph satisfying Assumption 1."""
    from cosim.generate import generate_scenario
    from cosim.paths import OutputPathError, check_output_file

    try:
        check_output_file(out, "SCENARIO")
    except OutputPathError as exc:
        typer.echo(f"cosim: error: {exc}", err=True)
        raise typer.Exit(2) from None
    text = generate_scenario(followers, leaders, seed=seed, law=law, t_end=t_end, step=step,
                             extra_edges=extra_edges, kappa=kappa, step_check=step_check)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    typer.echo(f"wrote {out} ({followers} followers, {leaders} leaders, seed {seed})")


def register(app: typer.Typer) -> None:
    app.add_typer(node_app, name="node")
    app.add_typer(scenario_app, name="scenario")


if __name__ == "__main__":  # python -m cosim.cli.node_cmd node plant ...
    _app = typer.Typer(add_completion=False)
    register(_app)
    _app()
