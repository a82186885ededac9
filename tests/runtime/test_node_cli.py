"""`cosim node plant|controller|worker`: the options they share are defined once and offered by each."""

from __future__ import annotations

import dataclasses

import typer
from typer.main import get_command


def _params(name: str) -> dict[str, tuple[tuple[str, ...], str | None]]:
    from cosim.cli import node_cmd

    app = typer.Typer(add_completion=False)
    node_cmd.register(app)
    group = get_command(app).commands["node"]
    return {p.name: (tuple(p.opts), getattr(p, "help", None)) for p in group.commands[name].params}


def test_every_node_command_offers_every_shared_option_once_defined():
    from cosim.cli import node_cmd

    fields = [f.name for f in dataclasses.fields(node_cmd.NodeArgs)]
    assert list(node_cmd._SHARED) == fields
    plant, controller, worker = _params("plant"), _params("controller"), _params("worker")
    for name in fields:
        assert plant[name] == controller[name] == worker[name], name
    assert set(plant) == set(fields) | {"agent"} and set(controller) == set(plant)
    assert set(worker) == set(fields) | {"name", "plants", "controllers"}
    assert plant["run_id"][0] == ("--run-id",) and plant["connect"][0] == ("--connect",)


def test_shared_options_reach_the_node(monkeypatch):
    """The parsed command line arrives as NodeArgs (a real parse of a worker's command line)."""
    from typer.testing import CliRunner

    from cosim.cli import node_cmd

    seen = {}
    monkeypatch.setattr(node_cmd, "_run", lambda name, a, plants, ctrls: seen.update(name=name, a=a, p=plants, c=ctrls))
    app = typer.Typer(add_completion=False)
    node_cmd.register(app)
    r = CliRunner().invoke(app, ["node", "worker", "--name", "0", "--plants", "1,2", "--controllers", "2",
                                 "--run-id", "R1", "--connect", "tcp/127.0.0.1:7447", "--peer", "--listen",
                                 "tcp/127.0.0.1:7448", "--lease-ms", "5000", "--startup-timeout", "3"])
    assert r.exit_code == 0, r.output
    a = seen["a"]
    assert (seen["name"], seen["p"], seen["c"]) == ("worker 0", ["1", "2"], ["2"])
    assert (a.run_id, a.connect, a.listen, a.peer, a.lease_ms, a.startup_timeout, a.nice) == \
        ("R1", ["tcp/127.0.0.1:7447"], ["tcp/127.0.0.1:7448"], True, 5000, 3.0, 0)


LAUNCHER_LINES = [
    ["node", "plant", "--agent", "3", "--run-id", "R1", "--peer", "--connect", "tcp/127.0.0.1:7447", "--connect",
     "tcp/127.0.0.1:7450", "--listen", "tcp/127.0.0.1:7448", "--startup-timeout", "152", "--parent-pid", "42"],
    ["node", "controller", "--agent", "a b", "--run-id", "R1", "--connect", "tls/127.0.0.1:7447", "--user", "u",
     "--password-env", "PW", "--tls-root-ca", "ca.pem", "--lease-ms", "5000", "--base-dir", "/x", "--parent-pid",
     "42", "--nice", "5"],
    ["node", "worker", "--name", "0", "--plants", "1,2", "--controllers", "", "--run-id", "R1", "--connect",
     "tcp/127.0.0.1:7447", "--secret-file", "s", "--secret-env", "E", "--config-timeout", "3.5", "--parent-pid", "9"],
]


def _typer_parse(argv, monkeypatch):
    from typer.testing import CliRunner

    from cosim.cli import node_cmd

    seen = {}
    monkeypatch.setattr(node_cmd, "_run", lambda name, a, plants, ctrls: seen.update(v=(name, a, plants, ctrls)))
    app = typer.Typer(add_completion=False)
    node_cmd.register(app)
    r = CliRunner().invoke(app, argv)
    assert r.exit_code == 0, r.output
    return seen["v"]


def test_the_launched_node_parser_reads_launcher_lines_as_typer_does(monkeypatch):
    """cosim.runtime.node_main.parse_launched (no typer: 16 processes start per run) against the typer command."""
    from cosim.runtime.node_main import hosted, parse_launched

    for argv in LAUNCHER_LINES:
        role, own, args = parse_launched(argv)
        name, plants, ctrls = hosted(role, own)
        assert (name, args, plants, ctrls) == _typer_parse(argv, monkeypatch), argv


def test_anything_else_goes_to_the_typer_cli():
    """Not launched, --help, an unknown or repeated flag, a missing value or required option: None (typer then
    reports it with its usage message)."""
    from cosim.runtime.node_main import parse_launched

    line = LAUNCHER_LINES[0]
    without = lambda flag, n=2: line[:line.index(flag)] + line[line.index(flag) + n:]  # noqa: E731
    assert parse_launched(without("--parent-pid")) is None
    assert parse_launched(line + ["--help"]) is None
    assert parse_launched(line + ["--bogus", "1"]) is None
    assert parse_launched(line + ["--agent", "4"]) is None
    assert parse_launched(line + ["--lease-ms", "soon"]) is None
    assert parse_launched(line + ["--user"]) is None
    assert parse_launched(without("--run-id")) is None
    assert parse_launched(["node", "scheduler", "x.toml", "--parent-pid", "1"]) is None
    assert parse_launched(["run", "x.toml"]) is None
