"""Secrets never reach a log or the CONFIG message (issue 9); ``cosim analyze`` still says what
protected the run."""

from __future__ import annotations

import pytest

from runtime_helpers import EXAMPLES, assert_no_leftovers

PASSWORD = "hunter2-s3cret"


def _with_auth(tmp_path):
    from cosim.scenario import load_scenario

    text = (EXAMPLES / "paper_observer.toml").read_text() + (
        f'\n[network]\nusername = "alice"\npassword = "{PASSWORD}"   # never logged\n')
    p = tmp_path / "auth.toml"
    p.write_text(text)
    return load_scenario(p).with_overrides(t_end=0.05)


def _attachment_and_meta(path):
    from cosim.log import read_log

    log = read_log(path)
    return log.scenario_text, log.meta


def test_inprocess_log_has_no_password(tmp_path):
    from cosim.inprocess import run_inprocess

    s = _with_auth(tmp_path)
    run_inprocess(s, out=tmp_path / "a.mcap", progress=False)
    text, _ = _attachment_and_meta(tmp_path / "a.mcap")
    assert PASSWORD not in text and 'password = "<redacted>"' in text and 'username = "alice"' in text
    assert PASSWORD.encode() not in (tmp_path / "a.mcap").read_bytes()


@pytest.mark.distributed
def test_distributed_log_and_config_have_no_secret(tmp_path):
    from cosim.analysis import analyze
    from cosim.runtime import protocol as P
    from cosim.runtime import run_distributed
    from cosim.runtime.nodes import RunConfig
    from cosim.runtime.transport import NetworkOptions, Transport

    s = _with_auth(tmp_path)
    out = tmp_path / "d.mcap"
    seen: dict = {}

    def on_started(info):
        # a participant with the Zenoh credentials reads the CONFIG as every node does
        z = Transport("reader", NetworkOptions(mode="client", connect=tuple(info["connect"]), user="alice",
                                               password=PASSWORD))
        try:
            # protocol 2: the request carries a 16-byte challenge (docs/PROTOCOL.md, section 3a)
            oks = [r.ok for r in z.session.get(info["keys"].config, payload=bytes(16), timeout=10.0) if r.ok]
            seen["config"] = oks[0].payload.to_bytes() if oks else None
        finally:
            z.close()
        seen["run_id"] = info["run_id"]

    run_distributed(s, out=out, progress=False, on_started=on_started)
    assert_no_leftovers(seen["run_id"])
    raw = seen["config"]
    assert raw is not None and PASSWORD.encode() not in raw
    kind, _, body = P.decode_text(raw[:-16])  # the sealed CONFIG: message + 16-byte tag
    cfg = RunConfig.from_json(body)
    assert kind == P.Kind.CONFIG and cfg.spec["network"]["password"] == "<redacted>"
    assert PASSWORD not in cfg.source_text
    assert PASSWORD.encode() not in out.read_bytes()
    text, meta = _attachment_and_meta(out)
    assert 'password = "<redacted>"' in text
    sec = analyze(out).to_dict()["run"]["security"]
    assert sec["zenoh_auth"] == "usrpwd" and "blake2b" in sec["integrity"]
