"""``cosim protocol check``: does one node (any language) follow docs/PROTOCOL.md?

    cosim protocol check plant SCENARIO --agent 3 [--node-cmd "CMD {run_id} {endpoint}"] [--listen EP]

Without ``--node-cmd`` the checker prints the run id and endpoint and waits for the node to be started
by hand (one session, ended by ``--end stop|vanish``); with it, the checker starts the node once per
session (``stop`` then ``vanish``). Exit status 0: every checked rule passed; 1: a rule failed; 2: bad input.
"""

from __future__ import annotations

import json
from pathlib import Path

import typer

protocol_app = typer.Typer(help="Check a node against the wire protocol (docs/PROTOCOL.md).", no_args_is_help=True,
                           add_completion=False)


@protocol_app.command("check")
def check(
    role: str = typer.Argument(..., help="plant | controller: the role of the node under test"),
    scenario: Path = typer.Argument(..., help="scenario TOML file the run is made of"),
    agent: str = typer.Option(..., "--agent", help="agent name of the node under test"),
    node_cmd: str | None = typer.Option(
        None, "--node-cmd", help="command that starts the node under test; {run_id}, {endpoint}, {agent} and "
        "{secret_file} are replaced. Without it: start the node by hand when told"),
    end: list[str] | None = typer.Option(None, "--end", help="stop | vanish: how each session ends (repeat for "
                                            "several; default: stop and vanish with --node-cmd, else stop)"),
    listen: str | None = typer.Option(None, "--listen", help="the checker's endpoint (default tcp/127.0.0.1:<free>)"),
    connect: list[str] | None = typer.Option(None, "--connect", help="endpoint(s) the checker connects to "
                                                "(e.g. a device's Zenoh router)"),
    t_end: float = typer.Option(0.1, "--t-end", help="horizon of the check run [s]"),
    window: int = typer.Option(16, "--window", help="granted window [steps]"),
    ack_every: int = typer.Option(4, "--ack-every", help="ACK cadence [steps]"),
    startup_timeout: float = typer.Option(60.0, "--startup-timeout",
                                          help="[s] how long to wait for the node to send READY"),
    rtol: float = typer.Option(1e-9, "--rtol", help="relative tolerance of values against the reference"),
    atol: float = typer.Option(1e-12, "--atol", help="absolute tolerance of values against the reference"),
    as_json: bool = typer.Option(False, "--json", help="print the report as JSON"),
) -> None:
    """Play the scheduler and the partner nodes against one node and report rule by rule."""
    from cosim.cli import fail, load_or_exit
    from cosim.runtime.conformance import CheckOptions, check_node

    s = load_or_exit(scenario, t_end)
    ends = tuple(end) if end else (("stop", "vanish") if node_cmd else ("stop",))
    opts = CheckOptions(listen=listen, connect=tuple(connect or ()), window=window, ack_every=ack_every,
                        startup_timeout_s=startup_timeout, rtol=rtol, atol=atol, node_cmd=node_cmd, ends=ends,
                        announce=lambda text: typer.echo(text, err=True))
    try:
        report = check_node(s, role, agent, opts)
    except ValueError as exc:
        fail(f"{scenario}: {exc}")
    typer.echo(json.dumps(report.to_dict()) if as_json else report.text())
    raise typer.Exit(0 if report.passed else 1)


def register(app: typer.Typer) -> None:
    app.add_typer(protocol_app, name="protocol")
