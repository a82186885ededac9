"""``cosim run --live`` in every position (its value is optional), and which WebSocket subprotocol names
the live view's server accepts (docs/FOXGLOVE.md, "Which viewers connect")."""

from __future__ import annotations

import socket
import subprocess
import sys
from pathlib import Path

import pytest

from cosim.cli import LIVE_DEFAULT, expand_live

pytest.importorskip("websockets")

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = str(ROOT / "examples" / "paper_observer.toml")
HANG_GUARD_S = 600

# the subprotocol names docs/FOXGLOVE.md lists as accepted, and as refused
ACCEPTED = ["foxglove.sdk.v1"]
REFUSED = ["foxglove.websocket.v1"]


@pytest.mark.parametrize("args, live", [
    ([SCENARIO, "--live"], LIVE_DEFAULT),
    ([SCENARIO, "--live", "--no-progress"], LIVE_DEFAULT),
    ([SCENARIO, "--live", "--mode", "inprocess"], LIVE_DEFAULT),
    (["--live", SCENARIO, "--mode", "inprocess"], LIVE_DEFAULT),
    ([SCENARIO, "--live", "127.0.0.1:9100", "--no-progress"], "127.0.0.1:9100"),
    ([SCENARIO, "--live", ":9100"], ":9100"),
    ([SCENARIO, "--live=127.0.0.1:9100"], "127.0.0.1:9100"),
    ([SCENARIO, "--live", "localhost"], "localhost"),
])
def test_live_value_is_optional_in_every_position(args, live, monkeypatch):
    """Through the typer app: the address the run would serve on, every other option still parsed."""
    from typer.testing import CliRunner

    import cosim.cli as cli

    seen = {}

    def fake_start(s, address, rate):
        seen["address"] = address
        raise cli.typer.Exit(0)  # stop before the run

    monkeypatch.setattr(cli, "_start_live", fake_start)
    r = CliRunner().invoke(cli.app, ["run", *args, "--t-end", "0.1"])
    assert r.exit_code == 0, r.output
    assert seen["address"] == live


def test_expand_live_leaves_values_and_other_words():
    assert expand_live(["a.toml", "--live", "-o", "x.mcap"]) == ["a.toml", "--live", LIVE_DEFAULT, "-o", "x.mcap"]
    assert expand_live(["a.toml", "--live", "0.0.0.0:9000"]) == ["a.toml", "--live", "0.0.0.0:9000"]
    assert expand_live(["a.toml", "--", "--live"]) == ["a.toml", "--", "--live"]


def test_a_bad_live_address_is_a_clear_error():
    from typer.testing import CliRunner

    from cosim.cli import app

    r = CliRunner().invoke(app, ["run", SCENARIO, "--live", "127.0.0.1:http", "--t-end", "0.1"])
    assert r.exit_code == 2
    assert "cosim: error: live view address '127.0.0.1:http': the port 'http' is not a number" in r.output


def _connect(url: str, subprotocol: str):
    from cosim.live.client import FoxgloveClient

    client = FoxgloveClient(url, open_timeout=60.0, subprotocols=[subprotocol])
    assert client.ws.subprotocol == subprotocol
    return client


@pytest.mark.parametrize("subprotocol", ACCEPTED)
def test_live_server_accepts_the_documented_subprotocols(subprotocol):
    from cosim.live import LiveView

    with LiveView("127.0.0.1", 0) as view, _connect(view.url, subprotocol) as client:
        for _ in range(100):  # the server's first message names it
            if client.server_info is not None:
                break
            client.receive(timeout=0.1)
        assert client.server_info is not None and client.server_info["op"] == "serverInfo"


@pytest.mark.parametrize("subprotocol", REFUSED)
def test_live_server_refuses_the_documented_old_name(subprotocol):
    from websockets.exceptions import InvalidStatus

    from cosim.live import LiveView

    with LiveView("127.0.0.1", 0) as view, pytest.raises(InvalidStatus) as err:
        _connect(view.url, subprotocol)
    assert err.value.response.status_code == 400


def _free(port: int) -> bool:
    with socket.socket() as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


@pytest.mark.parametrize("mode", ["inprocess", pytest.param("distributed", marks=pytest.mark.distributed)])
def test_run_with_bare_live_serves_on_the_default_address(mode, tmp_path):
    """``cosim run SCENARIO --live --mode M --t-end 0.5``: the run ends normally, serving on 127.0.0.1:8765."""
    if not _free(8765):
        pytest.skip("127.0.0.1:8765 is in use (another live view on this machine)")
    out = tmp_path / "live.mcap"
    r = subprocess.run([sys.executable, "-m", "cosim", "run", SCENARIO, "--live", "--mode", mode, "--t-end", "0.5",
                        "--out", str(out), "--no-progress"], capture_output=True, text=True, timeout=HANG_GUARD_S,
                       cwd=ROOT, stdin=subprocess.DEVNULL)
    assert r.returncode == 0, r.stderr
    assert "cosim: live view on ws://127.0.0.1:8765" in r.stderr
    assert out.is_file()
