"""A cosim plant node written from docs/PROTOCOL.md alone (no cosim import): zenoh and numpy.

    python examples/nodes/plant.py --agent 3 --run-id RUN --connect tcp/127.0.0.1:7447 [--secret-file F]

It joins run RUN as plant 3: fetches CONFIG, simulates x' = A x + B u, y = C x + D u exactly for
inputs held over each macro step (zero-order hold, with the step map [Phi, Gamma] that CONFIG carries:
no matrix exponential here), and follows the lifecycle of the document.
The run secret (integrity tags) comes from --secret-file or the environment variable COSIM_RUN_SECRET.
Protocol version 2: tags bound to the session nonce of CONFIG, a challenge in the CONFIG request,
a sequence number in every heartbeat.
"""

import argparse
import hashlib
import hmac
import json
import os
import signal
import struct
import sys
import threading
import time

import numpy as np
import zenoh

HDR = struct.Struct("<2sBBIq")  # magic, version, kind, count, step
DATA, GRANT, STOP, READY, ACK, HEARTBEAT, FAIL, CONFIG = range(1, 9)

ap = argparse.ArgumentParser()
ap.add_argument("--agent", required=True)
ap.add_argument("--run-id", required=True)
ap.add_argument("--connect", required=True)
ap.add_argument("--secret-file")
ap.add_argument("--timeout", type=float, default=60.0, help="seconds to wait for the scheduler and partners")
args = ap.parse_args()
AGENT, R = args.agent, f"cosim/{args.run_id}"
secret_hex = open(args.secret_file).read() if args.secret_file else os.environ.get("COSIM_RUN_SECRET")
SECRET = bytes.fromhex(secret_hex.strip()) if secret_hex else None
PROC = f"plant-{AGENT}"
VERSION = 2
SESSION = bytes(16)  # the session nonce, from CONFIG (16 zero bytes: the salt of the CONFIG reply's key)


def node_key(sender, salt):  # section "Integrity": per-sender key, bound to the session nonce
    return hashlib.blake2b(sender.encode(), key=SECRET, digest_size=32, person=b"cosim-node-key2", salt=salt).digest()


def tag(key, sender, msg):  # BLAKE2b tag over key expression || 0x00 || message
    return hashlib.blake2b(key.encode() + b"\0" + msg, key=node_key(sender, SESSION), digest_size=16).digest()


def seal(key, sender, msg):
    return msg + tag(key, sender, msg) if SECRET else msg


def unseal(key, sender, buf):  # the message, or None when its tag is wrong (dropped)
    if not SECRET:
        return buf
    msg, t = buf[:-16], buf[-16:]
    return msg if len(buf) >= 16 and hmac.compare_digest(tag(key, sender, msg), t) else None


def header(kind, count, step):
    return HDR.pack(b"cz", VERSION, kind, count, step)


conf = zenoh.Config()
for k, v in {"mode": "client", "connect/endpoints": [args.connect], "scouting/multicast/enabled": False,
             "connect/timeout_ms": int(args.timeout * 1000), "connect/exit_on_failure": True,
             "connect/retry": {"period_init_ms": 50, "period_max_ms": 1000, "period_increase_factor": 2.0}}.items():
    conf.insert_json5(k, json.dumps(v))
z = zenoh.open(conf)
BLOCK = dict(congestion_control=zenoh.CongestionControl.BLOCK, reliability=zenoh.Reliability.RELIABLE)
pubs = {}


def put(key, sender, msg):
    if key not in pubs:
        pubs[key] = z.declare_publisher(key, **BLOCK)
    pubs[key].put(seal(key, sender, msg))


def config_reply(buf, challenge):  # the CONFIG message if the reply is sealed for our challenge
    if not SECRET:
        return buf
    key, msg = f"{R}/config", buf[:-16]
    want = hashlib.blake2b(key.encode() + b"\0" + challenge + msg, key=node_key("scheduler", bytes(16)),
                           digest_size=16).digest()
    return msg if len(buf) >= 16 and hmac.compare_digest(want, buf[-16:]) else None


# CONFIGURE: get cosim/R/config with a 16-byte challenge (retried); the "node" section has what a node needs
cfg, deadline = None, time.monotonic() + args.timeout
while cfg is None and time.monotonic() < deadline:
    challenge = os.urandom(16)
    for rep in z.get(f"{R}/config", payload=challenge, timeout=2.0):
        msg = config_reply(rep.ok.payload.to_bytes(), challenge) if rep.ok else None
        if msg and HDR.unpack_from(msg)[:3] == (b"cz", VERSION, CONFIG):
            top = json.loads(msg[HDR.size:HDR.size + HDR.unpack_from(msg)[3]])
            cfg, SESSION = top["node"], bytes.fromhex(top["session"])
    time.sleep(0.05)
if cfg is None:
    sys.exit(f"plant {AGENT}: no CONFIG from {R}/config within {args.timeout:g} s")
me = cfg["agents"][AGENT]["plant"]
A, B, C, D = (np.array(me[m], dtype=float) for m in "ABCD")
n, p = B.shape
ZOH = np.array(me["zoh"], dtype=float)  # [Phi, Gamma] = the top rows of expm([[A, B], [0, 0]] h), from CONFIG
PHI, GAM = ZOH[:, :n], ZOH[:, n:]
N, EVERY, ACK_EVERY = cfg["steps"], cfg["every"], cfg["ack_every"]
x = np.array(me["x0"], dtype=float)
y = C @ x  # y(t_0) = C x_0 (no input applied before step 0)

lock, done = threading.Lock(), threading.Event()
st = {"k": 0, "granted": -1, "published": -1, "timing": [], "rec_steps": [], "recs": [], "exit": 0}
Y_KEY, NODE_KEY = f"{R}/agent/{AGENT}/y", f"{R}/node/plant/{AGENT}"


def publish_y():  # y(t_k) once k is granted, exactly once per step
    k = st["k"]
    if st["published"] < k <= st["granted"] and k <= N:
        put(Y_KEY, f"plant {AGENT}", header(DATA, y.size, k) + y.astype("<f8").tobytes())
        st["published"] = k


def fail(reason, kind="error"):  # once, and never after STOP; FAIL's payload: section 6a
    if done.is_set():
        return
    text = json.dumps({"kind": kind, "node": f"plant {AGENT}", "message": reason, "t": None}).encode()
    put(NODE_KEY, f"plant {AGENT}", header(FAIL, len(text), st["k"]) + text)
    st["exit"] = 1
    done.set()


def on_u(sample):
    global x, y
    msg = unseal(str(sample.key_expr), f"controller {AGENT}", sample.payload.to_bytes())
    if msg is None:
        return
    _, ver, kind, count, k = HDR.unpack_from(msg)
    u = np.frombuffer(msg, "<f8", count, HDR.size)
    with lock:
        if ver == VERSION and kind == DATA and k < st["k"]:  # a copy for an executed step: dropped (section 3a)
            return
        if ver != VERSION or kind != DATA or k != st["k"] or k > st["published"]:
            return fail(f"unexpected u message for step {k}", "protocol")
        t0 = time.time()
        if k % EVERY == 0 or k == N:  # record y(t_k), x(t_k) before stepping
            st["rec_steps"].append(k)
            st["recs"].append(np.concatenate((y, x)))
        if k < N:
            x = PHI @ x + GAM @ u
            y = C @ x + D @ u  # feedthrough: y(t_{k+1}) = C x_{k+1} + D u_k (input held)
        st["timing"].append((time.time(), time.time() - t0))
        st["k"] = k + 1
        publish_y()
        if (k + 1) % ACK_EVERY == 0 or k == N:
            tm, rs, rc = np.array(st["timing"]), np.array(st["rec_steps"], "<i8"), np.array(st["recs"])
            body = struct.pack("<IIII", len(tm), len(rs), rc.shape[1] if len(rs) else 0, 0)
            body += tm.astype("<f8").tobytes() + rs.tobytes() + rc.astype("<f8").tobytes()
            put(NODE_KEY, f"plant {AGENT}", header(ACK, len(body), k) + body)
            st["timing"], st["rec_steps"], st["recs"] = [], [], []


def on_ctl(sample):
    key = str(sample.key_expr)
    msg = unseal(key, "scheduler", sample.payload.to_bytes())
    if msg is None:
        return
    _, ver, kind, count, step = HDR.unpack_from(msg)
    with lock:
        if kind == GRANT and step > st["granted"]:
            st["granted"] = step
            publish_y()
        elif kind == STOP:
            done.set()


def on_scheduler(sample):  # a node never outlives its scheduler
    if sample.kind == zenoh.SampleKind.DELETE:
        with lock:
            fail("the scheduler is gone")


partner = threading.Event()
subs = [z.declare_subscriber(f"{R}/agent/{AGENT}/u", on_u), z.declare_subscriber(f"{R}/ctl/*", on_ctl)]
tokens = [z.liveliness().declare_token(f"{R}/alive/plant/{AGENT}"), z.liveliness().declare_token(f"{R}/alive/process/{PROC}")]
watch = [z.liveliness().declare_subscriber(f"{R}/alive/scheduler/0", on_scheduler, history=True),
         z.liveliness().declare_subscriber(f"{R}/alive/controller/{AGENT}", lambda s: partner.set(), history=True)]
if not partner.wait(args.timeout):
    fail(f"controller {AGENT} not reachable after {args.timeout:g} s")
else:
    ready = {"role": "plant", "agent": AGENT, "records": [["y", int(y.size)], ["x", n]], "process": PROC,
             "pid": os.getpid(), "subscriptions": [f"{R}/agent/{AGENT}/u"], "publications": [Y_KEY]}
    text = json.dumps(ready).encode()
    put(NODE_KEY, f"plant {AGENT}", header(READY, len(text), -1) + text)
for sig in (signal.SIGTERM, signal.SIGINT):  # ended by hand: tell the scheduler (FAIL), exit 1
    signal.signal(sig, lambda signum, _f: fail(f"interrupted ({signal.Signals(signum).name})", "interrupted"))
seq = 0
while not done.wait(0.1):  # HEARTBEAT every 0.1 s until STOP or failure: last completed step, busy s, seq
    seq += 1
    put(f"{R}/node/process/{PROC}", f"process {PROC}", header(HEARTBEAT, 2, st["k"] - 1) + struct.pack("<dQ", 0.0, seq))
for ent in subs + watch + tokens:
    ent.undeclare()
z.close()
sys.exit(st["exit"])
