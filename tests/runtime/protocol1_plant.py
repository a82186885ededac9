"""A third party's plant node written against protocol version 1 (kept as it was: the example plant
before protocol 2), for the tests of what a run of protocol 2 says about it. Do not update it.

A cosim plant node written from docs/PROTOCOL.md alone (no cosim import): zenoh, numpy, scipy.

    python examples/nodes/plant.py --agent 3 --run-id RUN --connect tcp/127.0.0.1:7447 [--secret-file F]

It joins run RUN as plant 3: fetches CONFIG, simulates x' = A x + B u, y = C x + D u exactly for
inputs held over each macro step (zero-order hold), and follows the lifecycle of the document.
The run secret (integrity tags) comes from --secret-file or the environment variable COSIM_RUN_SECRET.
"""

import argparse, hashlib, hmac, json, os, signal, struct, sys, threading, time

import numpy as np
import zenoh
from scipy.linalg import expm

HDR = struct.Struct("<2sBBIq")  # magic, version, kind, count, step
DATA, GRANT, STOP, READY, ACK, HEARTBEAT, FAIL, CONFIG = range(1, 9)

ap = argparse.ArgumentParser()
ap.add_argument("--agent", required=True)
ap.add_argument("--run-id", required=True)
ap.add_argument("--connect", required=True)
ap.add_argument("--secret-file")
ap.add_argument("--timeout", type=float, default=60.0, help="seconds to wait for the scheduler and partners")
args = ap.parse_args()
I, R = args.agent, f"cosim/{args.run_id}"
secret_hex = open(args.secret_file).read() if args.secret_file else os.environ.get("COSIM_RUN_SECRET")
SECRET = bytes.fromhex(secret_hex.strip()) if secret_hex else None
PROC = f"plant-{I}"


def tag(key, sender, msg):  # section "Integrity": BLAKE2b tag over key expression || 0x00 || message
    k = hashlib.blake2b(sender.encode(), key=SECRET, digest_size=32, person=b"cosim-node-key1").digest()
    return hashlib.blake2b(key.encode() + b"\0" + msg, key=k, digest_size=16).digest()


def seal(key, sender, msg):
    return msg + tag(key, sender, msg) if SECRET else msg


def unseal(key, sender, buf):  # the message, or None when its tag is wrong (dropped)
    if not SECRET:
        return buf
    msg, t = buf[:-16], buf[-16:]
    return msg if len(buf) >= 16 and hmac.compare_digest(tag(key, sender, msg), t) else None


def header(kind, count, step):
    return HDR.pack(b"cz", 1, kind, count, step)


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


# CONFIGURE: get cosim/R/config (retried); everything a node needs is in its "node" section
cfg, deadline = None, time.monotonic() + args.timeout
while cfg is None and time.monotonic() < deadline:
    for rep in z.get(f"{R}/config", timeout=2.0):
        msg = unseal(f"{R}/config", "scheduler", rep.ok.payload.to_bytes()) if rep.ok else None
        if msg and HDR.unpack_from(msg)[:3] == (b"cz", 1, CONFIG):
            cfg = json.loads(msg[HDR.size:HDR.size + HDR.unpack_from(msg)[3]])["node"]
    time.sleep(0.05)
if cfg is None:
    sys.exit(f"plant {I}: no CONFIG from {R}/config within {args.timeout:g} s")
me = cfg["agents"][I]["plant"]
A, B, C, D = (np.array(me[m], dtype=float) for m in "ABCD")
n, p = B.shape
M = np.zeros((n + p, n + p)); M[:n, :n], M[:n, n:] = A, B  # exact ZOH: expm([[A, B], [0, 0]] h)
E = expm(M * cfg["h_ns"] * 1e-9); PHI, GAM = E[:n, :n], E[:n, n:]
N, EVERY, ACK_EVERY = cfg["steps"], cfg["every"], cfg["ack_every"]
x = np.array(me["x0"], dtype=float); y = C @ x  # y(t_0) = C x_0 (no input applied before step 0)

lock, done = threading.Lock(), threading.Event()
st = {"k": 0, "granted": -1, "published": -1, "timing": [], "rec_steps": [], "recs": [], "exit": 0}
Y_KEY, NODE_KEY = f"{R}/agent/{I}/y", f"{R}/node/plant/{I}"


def publish_y():  # y(t_k) once k is granted, exactly once per step
    k = st["k"]
    if st["published"] < k <= st["granted"] and k <= N:
        put(Y_KEY, f"plant {I}", header(DATA, y.size, k) + y.astype("<f8").tobytes())
        st["published"] = k


def fail(reason):  # once, and never after STOP
    if done.is_set():
        return
    text = f"plant {I} failed at step {st['k']}: {reason}".encode()
    put(NODE_KEY, f"plant {I}", header(FAIL, len(text), st["k"]) + text)
    st["exit"] = 1
    done.set()


def on_u(sample):
    global x, y
    msg = unseal(str(sample.key_expr), f"controller {I}", sample.payload.to_bytes())
    if msg is None:
        return
    _, ver, kind, count, k = HDR.unpack_from(msg)
    u = np.frombuffer(msg, "<f8", count, HDR.size)
    with lock:
        if ver != 1 or kind != DATA or k != st["k"] or k > st["published"]:
            return fail(f"unexpected u message for step {k}")
        t0 = time.time()
        if k % EVERY == 0 or k == N:  # record y(t_k), x(t_k) before stepping
            st["rec_steps"].append(k); st["recs"].append(np.concatenate((y, x)))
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
            put(NODE_KEY, f"plant {I}", header(ACK, len(body), k) + body)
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
subs = [z.declare_subscriber(f"{R}/agent/{I}/u", on_u), z.declare_subscriber(f"{R}/ctl/*", on_ctl)]
tokens = [z.liveliness().declare_token(f"{R}/alive/plant/{I}"), z.liveliness().declare_token(f"{R}/alive/process/{PROC}")]
watch = [z.liveliness().declare_subscriber(f"{R}/alive/scheduler/0", on_scheduler, history=True),
         z.liveliness().declare_subscriber(f"{R}/alive/controller/{I}", lambda s: partner.set(), history=True)]
if not partner.wait(args.timeout):
    fail(f"controller {I} not reachable after {args.timeout:g} s")
else:
    ready = {"role": "plant", "agent": I, "records": [["y", int(y.size)], ["x", n]], "process": PROC,
             "pid": os.getpid(), "subscriptions": [f"{R}/agent/{I}/u"], "publications": [Y_KEY]}
    text = json.dumps(ready).encode()
    put(NODE_KEY, f"plant {I}", header(READY, len(text), -1) + text)
for sig in (signal.SIGTERM, signal.SIGINT):  # ended by hand: tell the scheduler (FAIL), exit 1
    signal.signal(sig, lambda signum, _f: fail(f"interrupted ({signal.Signals(signum).name})"))
while not done.wait(0.1):  # HEARTBEAT every 0.1 s until STOP or failure
    put(f"{R}/node/process/{PROC}", f"process {PROC}", header(HEARTBEAT, 1, st["k"]) + struct.pack("<d", 0.0))
for ent in subs + watch + tokens:
    ent.undeclare()
z.close()
sys.exit(st["exit"])
