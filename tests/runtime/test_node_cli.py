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
