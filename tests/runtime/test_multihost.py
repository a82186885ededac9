"""Nodes started by hand on two "hosts" (two network namespaces joined by a veth pair), with Zenoh
user/password authentication; a stranger with a wrong password is kept out.

The namespaces, the veth pair and its link-local addresses (169.254.x.y/30) are created by this test
and removed in ``finally``; no traffic leaves them. Without ``ip netns`` (no root, no iproute2) the
test skips with the reason; ``test_auth_rejects_a_wrong_password`` still covers authentication on
127.0.0.1.
"""

from __future__ import annotations

import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time

import pytest

from runtime_helpers import EXAMPLES, ROOT, assert_no_leftovers

sys.path.insert(0, str(ROOT / "bench"))
from netns_hosts import netns_unavailable  # noqa: E402  (one probe for every namespace test)

pytestmark = pytest.mark.distributed


def test_auth_rejects_a_wrong_password():
    from cosim.runtime.transport import NetworkOptions, Transport, TransportError, free_tcp_port

    port = free_tcp_port()
    ep = f"tcp/127.0.0.1:{port}"
    with tempfile.TemporaryDirectory() as d:
        users = os.path.join(d, "users.txt")
        with open(users, "w") as f:
            f.write("alice:s3cret\n")
        hub = Transport("scheduler", NetworkOptions(mode="peer", listen=(ep,), user="alice", password="s3cret",
                                                    auth_dictionary=users))
        try:
            hub.queryable("cosim/authtest/config", lambda _k: b"ok")
            good = Transport("plant 1", NetworkOptions(mode="client", connect=(ep,), user="alice",
                                                       password="s3cret", connect_timeout_ms=3000))
            assert good.get("cosim/authtest/config", 2.0) == b"ok"
            good.close()
            for user, pw in (("alice", "wrong"), (None, None)):
                with pytest.raises(TransportError, match="plant 2: zenoh open failed"):
                    Transport("plant 2", NetworkOptions(mode="client", connect=(ep,), user=user, password=pw,
                                                        connect_timeout_ms=800))
        finally:
            hub.close()


def _sh(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(list(args), capture_output=True, text=True, check=check, timeout=20)


def test_nodes_on_two_hosts_with_auth(tmp_path, paper_observer):
    why = netns_unavailable()
    if why:
        pytest.skip(f"no network namespaces here ({why}); test_auth_rejects_a_wrong_password covers auth")
    tag = f"{os.getpid() % 10000}{random.randint(0, 99)}"
    ns_a, ns_b = f"cosimA{tag}", f"cosimB{tag}"
    veth_a, veth_b = f"cva{tag}", f"cvb{tag}"
    net = random.randint(1, 254)
    ip_a, ip_b = f"169.254.{net}.1", f"169.254.{net}.2"
    port = 17000 + random.randint(0, 2000)
    run_id = f"netns-{tag}"
    out = tmp_path / "multihost.mcap"
    env = dict(os.environ, PYTHONPATH=str(ROOT), COSIM_TEST_PW="s3cret", COSIM_TEST_BAD="nope")
    procs: list[subprocess.Popen] = []

    def start(ns: str, *args: str) -> subprocess.Popen:
        p = subprocess.Popen(["ip", "netns", "exec", ns, sys.executable, "-m", "cosim", *args], env=env,
                             cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             start_new_session=True)
        procs.append(p)
        return p

    try:
        _sh("ip", "netns", "add", ns_a)
        _sh("ip", "netns", "add", ns_b)
        _sh("ip", "link", "add", veth_a, "type", "veth", "peer", "name", veth_b)
        _sh("ip", "link", "set", veth_a, "netns", ns_a)
        _sh("ip", "link", "set", veth_b, "netns", ns_b)
        for ns, dev, ip in ((ns_a, veth_a, ip_a), (ns_b, veth_b, ip_b)):
            _sh("ip", "netns", "exec", ns, "ip", "addr", "add", f"{ip}/30", "dev", dev)
            _sh("ip", "netns", "exec", ns, "ip", "link", "set", dev, "up")
            _sh("ip", "netns", "exec", ns, "ip", "link", "set", "lo", "up")
        hub = f"tcp/{ip_a}:{port}"
        # the run secret (issue 9): made before, so every hand-started node can read it at once
        from cosim.runtime.integrity import new_secret, write_secret_file

        secret = str(write_secret_file(tmp_path / "run.secret", new_secret()))
        sched = start(ns_a, "node", "scheduler", str(EXAMPLES / "paper_observer.toml"), "--external",
                      "--secret-file", secret,
                      "--listen", hub, "--run-id", run_id, "--t-end", "0.3", "--out", str(out),
                      "--user", "alice", "--password-env", "COSIM_TEST_PW", "--startup-timeout", "120",
                      "--no-progress")
        time.sleep(0.5)
        auth = ["--run-id", run_id, "--connect", hub, "--user", "alice", "--secret-file", secret]
        # a stranger on host B with a wrong password never gets in
        stranger = start(ns_b, "node", "controller", "--agent", "1", *auth, "--password-env", "COSIM_TEST_BAD",
                         "--config-timeout", "5")
        for i in range(1, 9):  # plants on host A, controllers on host B
            start(ns_a, "node", "plant", "--agent", str(i), *auth, "--password-env", "COSIM_TEST_PW")
            start(ns_b, "node", "controller", "--agent", str(i), *auth, "--password-env", "COSIM_TEST_PW")
        so, se = sched.communicate(timeout=180)
        assert sched.returncode == 0, se[-3000:]
        assert stranger.wait(30) != 0
        assert "open failed" in stranger.stderr.read()
        for p in procs:
            assert p.wait(30) == (0 if p is not stranger else p.returncode), p.args
    finally:
        for p in procs:
            if p.poll() is None:
                try:
                    os.killpg(p.pid, signal.SIGKILL)
                except OSError:
                    pass
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                pass
        for ns in (ns_a, ns_b):
            _sh("ip", "netns", "del", ns, check=False)
    assert_no_leftovers(run_id)
    from cosim.analysis.compare import compare_logs
    from cosim.inprocess import run_inprocess

    s = paper_observer.with_overrides(t_end=0.3)
    run_inprocess(s, out=tmp_path / "ref.mcap", progress=False)
    c = compare_logs(out, tmp_path / "ref.mcap")
    assert c.passed, [(f.agent, f.signal, f.max_abs) for f in c.failures]


def test_tls_endpoint(tmp_path):
    """A `tls/` hub endpoint with a certificate: a client trusting the CA gets in; plain TCP does not."""
    if shutil.which("openssl") is None:
        pytest.skip("openssl is not installed (needed to make a test certificate)")
    from cosim.runtime.transport import NetworkOptions, Transport, TransportError, free_tcp_port

    d = tmp_path
    cmds = [
        ["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", "ca.key", "-out", "ca.pem",
         "-days", "2", "-subj", "/CN=cosim-test-ca"],
        ["openssl", "req", "-newkey", "rsa:2048", "-nodes", "-keyout", "srv.key", "-out", "srv.csr",
         "-subj", "/CN=localhost"],
        ["openssl", "x509", "-req", "-in", "srv.csr", "-CA", "ca.pem", "-CAkey", "ca.key", "-CAcreateserial",
         "-out", "srv.pem", "-days", "2", "-extfile", "ext.cnf"],
    ]
    (d / "ext.cnf").write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\n")
    for c in cmds:
        subprocess.run(c, cwd=d, check=True, capture_output=True, timeout=60)
    port = free_tcp_port()
    hub = Transport("scheduler", NetworkOptions(mode="peer", listen=(f"tls/localhost:{port}",),
                                                tls_root_ca=str(d / "ca.pem"), tls_certificate=str(d / "srv.pem"),
                                                tls_private_key=str(d / "srv.key")))
    try:
        hub.queryable("cosim/tlstest/config", lambda _k: b"ok")
        c = Transport("plant 1", NetworkOptions(mode="client", connect=(f"tls/localhost:{port}",),
                                                tls_root_ca=str(d / "ca.pem"), connect_timeout_ms=3000))
        assert c.get("cosim/tlstest/config", 2.0) == b"ok"
        c.close()
        with pytest.raises(TransportError):
            Transport("plant 2", NetworkOptions(mode="client", connect=(f"tcp/127.0.0.1:{port}",),
                                                connect_timeout_ms=800))
    finally:
        hub.close()
