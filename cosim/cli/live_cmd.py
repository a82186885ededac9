"""``cosim layout`` and ``cosim serve``: Foxglove layouts for cosim logs, and a log played to Foxglove.

Exit codes: 0 success, 2 error (unreadable input, unwritable output, address in use).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import NoReturn

import typer


def _fail(message: str, code: int = 2) -> NoReturn:
    typer.echo(f"cosim: error: {message}", err=True)
    raise typer.Exit(code)


def layout_cmd(
    source: Path = typer.Argument(..., help="scenario TOML file or MCAP run log"),
    out: Path = typer.Option(..., "--out", "-o", help="layout JSON file to write"),
) -> None:
    """Write a Foxglove layout (Layouts > Import from file...) for a scenario's runs or a log."""
    from cosim.live.layout import layout_for_log, layout_for_scenario
    from cosim.log import LogError
    from cosim.paths import OutputPathError, check_output_file

    try:
        check_output_file(out, "LAYOUT")
    except OutputPathError as exc:
        _fail(str(exc))
    if not source.is_file():
        _fail(f"{source}: no such file")
    try:
        if source.suffix.lower() == ".toml":
            from cosim.cli import load_or_exit

            layout = layout_for_scenario(load_or_exit(source))
        else:
            layout = layout_for_log(source)
    except LogError as exc:
        _fail(str(exc))
    except ValueError as exc:
        _fail(f"{source}: {exc}")
    out.write_text(json.dumps(layout, indent=1) + "\n")
    typer.echo(f"wrote {out} ({len(layout['configById'])} panels)", err=True)


def serve_cmd(
    log: Path = typer.Argument(..., help="MCAP run log"),
    address: str = typer.Option("127.0.0.1:8765", "--live", "--address", metavar="HOST:PORT",
                                help="where to serve (loopback unless another address is given)"),
    speed: float = typer.Option(1.0, "--speed", help="simulation seconds per wall second (0: as fast as possible)"),
    rate: float = typer.Option(50.0, "--rate", help="recorded steps served per second"),
    wait: float = typer.Option(60.0, "--wait", help="seconds to wait for a viewer to subscribe before playing"),
) -> None:
    """Play a finished log to Foxglove over WebSocket at a chosen speed."""
    from cosim.errors import CosimError
    from cosim.live import parse_address, serve_log

    if not log.is_file():
        _fail(f"{log}: no such file")
    try:
        host, port = parse_address(address)
        stats = serve_log(log, host=host, port=port, speed=speed, rate_hz=rate, wait_s=wait,
                          on_ready=lambda v: typer.echo(f"cosim: serving {log} on {v.url}", err=True))
    except CosimError as exc:  # the live view (address, port) or the log
        _fail(str(exc))
    except KeyboardInterrupt:
        _fail("interrupted", 130)
    typer.echo(f"served {stats['steps']} steps ({stats['messages']} messages) in {stats['wall_s']:.1f} s")


def register(app: typer.Typer) -> None:
    """Add the Foxglove commands to the ``cosim`` app."""
    app.command("layout")(layout_cmd)
    app.command("serve")(serve_cmd)
