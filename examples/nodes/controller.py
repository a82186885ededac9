"""A cosim controller node written from docs/PROTOCOL.md alone (no cosim import): zenoh and numpy.

    python examples/nodes/controller.py --agent 3 --run-id RUN --connect tcp/127.0.0.1:7447 [--secret-file F]

It joins run RUN as controller 3: fetches CONFIG, applies its agent's law as section 3b of the document
writes it (every law kind; the maps and gains all come from CONFIG's node section, so no matrix
exponential is computed here) and follows the lifecycle of section 4. The run secret (integrity tags)
comes from --secret-file or the environment variable COSIM_RUN_SECRET. Protocol version 2.
"""

import argparse
import hashlib
import hmac
import json
import math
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
PROC, ME = f"controller-{AGENT}", f"controller {AGENT}"
VERSION = 2
SESSION = bytes(16)  # the session nonce, from CONFIG (16 zero bytes: the salt of the CONFIG reply's key)


def node_key(sender, salt):  # section 3a: the per-sender key, bound to the session nonce
    return hashlib.blake2b(sender.encode(), key=SECRET, digest_size=32, person=b"cosim-node-key2", salt=salt).digest()


def tag(key, sender, msg):  # section 3a: BLAKE2b tag over key expression || 0x00 || message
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


def put(key, msg, sender=ME):
    if key not in pubs:
        pubs[key] = z.declare_publisher(key, **BLOCK)
    pubs[key].put(seal(key, sender, msg))


def config_reply(buf, challenge):  # the CONFIG message if the reply is sealed for our challenge (section 3a)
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
    sys.exit(f"controller {AGENT}: no CONFIG from {R}/config within {args.timeout:g} s")
me = cfg["agents"][AGENT]
law = me["law"]
KIND, N, EVERY, ACK_EVERY, WINDOW = law["kind"], cfg["steps"], cfg["every"], cfg["ack_every"], cfg["window"]
H_NS, EARLY = cfg["h_ns"], cfg["early_exchange"]
n, p = me["n_states"], me["n_inputs"]
K = np.array(law["K"], dtype=float)
NBRS = [j for j, _ in me["in_neighbors"]]
A_IJ = np.array([a for _, a in me["in_neighbors"]], dtype=float)
OBSERVER = law["observer_zoh"] is not None  # observer laws (and their leaders): v is the observer state
M_OBS = np.array(law["observer_zoh"], dtype=float) if OBSERVER else None
ADAPTIVE = law["d_zoh"] is not None
v = np.array(law["v0"], dtype=float)  # observer state v_i(t_0)
d = law["d0"] if ADAPTIVE else None  # adaptive gain d_i(t_0)
PERIOD, PHASE = me.get("period", 1), me.get("phase", 0)  # section 3b, Multi-rate controllers (absent: 1, 0)
if me.get("rate_maps"):  # section 3b: a rate window's steps come from spec.manipulators, not applied here
    sys.exit(f"controller {AGENT}: this node applies no manipulators, and its agent has rate windows (rate_maps)")
held = {"v": None, "u": np.zeros(p), "d": d}  # what the controller holds between its steps


def acts(k):  # the controller computes at step k (else it holds its last values)
    return k >= PHASE and (k - PHASE) % PERIOD == 0


def value(k, y):  # v_i(t_k): fresh at the controller's steps, else the last value sent
    if held["v"] is None or acts(k):
        held["v"] = v.copy() if OBSERVER else np.array(y, dtype=float)
    return held["v"]


def command(k, y, V):
    """u_i(t_k) (section 3b); returns (u, s_k) with s_k the adaptive law's held input (else None)."""
    if KIND == "leader":
        s = v if law["feedback"] == "estimate" else y
        t = k * H_NS * 1e-9
        w = np.zeros(p)
        for term in law["signal"]:
            a, om, ph = np.array(term["amplitude"], dtype=float), term["omega"], term["phase"]
            w = w + a * {"sin": math.sin(om * t + ph), "cos": math.cos(om * t + ph), "const": 1.0}[term["kind"]]
        return K @ s + w, None
    own = v if OBSERVER else y
    e = A_IJ.sum() * own - A_IJ @ V  # e_i = sum_j a_ij (own - V_j)
    w = K @ e
    nw = math.sqrt(float(w @ w))
    if KIND in ("static", "observer"):
        return (law["c1"] + law["c2"] / max(nw, law["kappa"])) * w, None
    if KIND == "discontinuous":
        return law["c1"] * w + (law["c2"] * w / nw if nw > 0.0 else 0.0 * w), None
    # adaptive, observer_adaptive: u = d w + d r(w); s_k = e^T Gamma e + ||w||
    s_k = float(e @ np.array(law["Gamma"], dtype=float) @ e) + nw
    return d * w + (d * w / nw if d * nw > law["kappa"] else d * d * w / law["kappa"]), s_k


lock, done = threading.Lock(), threading.Event()
st = {"k": 0, "granted": -1, "v_sent": -1, "Y": {}, "V": {}, "timing": [], "rec_steps": [], "recs": [], "exit": 0}
Y_KEY, U_KEY, V_KEY, NODE_KEY = (f"{R}/agent/{AGENT}/y", f"{R}/agent/{AGENT}/u", f"{R}/agent/{AGENT}/v", f"{R}/node/controller/{AGENT}")
V_KEYS = {f"{R}/agent/{j}/v": idx for idx, j in enumerate(NBRS)}


def fail(reason, kind="error"):  # once, and never after STOP; FAIL's payload: section 6a
    if done.is_set():
        return
    text = json.dumps({"kind": kind, "node": f"controller {AGENT}", "message": reason, "t": None}).encode()
    put(NODE_KEY, header(FAIL, len(text), st["k"]) + text)
    st["exit"] = 1
    done.set()


def send_v(k, value):  # v_i(t_k), once per step
    if k > st["v_sent"]:
        put(V_KEY, header(DATA, n, k) + np.asarray(value, dtype="<f8").tobytes())
        st["v_sent"] = k


def exchange():  # publish the exchanged value of the current step when allowed (section 4)
    k = st["k"]
    if k > N:
        return
    if EARLY and k <= st["granted"] + 1 and st["granted"] >= 0:
        send_v(k, value(k, None))  # observer laws: v_i(t_k) does not depend on y_i(t_k)
    elif not EARLY and k <= st["granted"] and k in st["Y"]:
        send_v(k, value(k, st["Y"][k][0]))


def try_step():  # execute every step whose inputs are all in
    global v, d
    while not done.is_set() and st["k"] <= N:
        k = st["k"]
        exchange()
        have = st["V"].get(k, {})
        if k not in st["Y"] or len(have) < len(NBRS) or k > st["granted"]:
            return
        t0 = time.time()
        y = st["Y"].pop(k)[0]
        V = np.array([have[i] for i in range(len(NBRS))]).reshape(len(NBRS), n)
        st["V"].pop(k, None)
        if acts(k):
            u, s_k = command(k, y, V)
            held["u"], held["d"] = u, d
        else:
            u, s_k = held["u"], None
        put(U_KEY, header(DATA, p, k) + np.asarray(u, dtype="<f8").tobytes())
        if k % EVERY == 0 or k == N:  # record u(t_k), v(t_k) (and d(t_k)) before advancing
            vk = value(k, y)
            st["rec_steps"].append(k)
            st["recs"].append(np.concatenate((u, vk, [held["d"]] if ADAPTIVE and KIND != "leader" else [])))
        if k < N and acts(k):  # advance the internal states over its period, u and y held (section 3b)
            if ADAPTIVE:
                d = law["d_zoh"][0] * d + law["d_zoh"][1] * s_k
            if OBSERVER:
                v = M_OBS @ np.concatenate((v, u, y))
        st["timing"].append((time.time(), time.time() - t0))
        st["k"] = k + 1
        if (k + 1) % ACK_EVERY == 0 or k == N:
            tm, rs, rc = np.array(st["timing"]), np.array(st["rec_steps"], "<i8"), np.array(st["recs"])
            body = struct.pack("<IIII", len(tm), len(rs), rc.shape[1] if len(rs) else 0, 0)
            body += tm.astype("<f8").tobytes() + rs.tobytes() + (rc.astype("<f8").tobytes() if len(rs) else b"")
            put(NODE_KEY, header(ACK, len(body), k) + body)
            st["timing"], st["rec_steps"], st["recs"] = [], [], []


def accept(what, store, slot, k, values):  # sender discipline (section 3a): one value per key and step
    if k < st["k"]:
        return  # a copy for a step already executed
    if k > st["k"] + WINDOW:
        return fail(f"{what} for step {k} is beyond the window (next step {st['k']}, window {WINDOW})", "protocol")
    have = store.setdefault(k, {})
    if slot in have and not np.array_equal(have[slot], values):
        return fail(f"a second, different {what} for step {k}", "protocol")
    have[slot] = values


def on_data(sample):
    key = str(sample.key_expr)
    sender = f"plant {AGENT}" if key == Y_KEY else f"controller {key.split('/')[-2]}"
    msg = unseal(key, sender, sample.payload.to_bytes())
    if msg is None:
        return
    magic, ver, kind, count, k = HDR.unpack_from(msg)
    with lock:
        if (magic, ver, kind) != (b"cz", VERSION, DATA) or len(msg) != HDR.size + 8 * count:
            return fail(f"malformed message on {key}", "protocol")
        values = np.frombuffer(msg, "<f8", count, HDR.size).copy()
        if key == Y_KEY:
            accept(f"y_{AGENT}", st["Y"], 0, k, values)
        else:
            accept(f"v on {key}", st["V"], V_KEYS[key], k, values)
        try_step()


def on_ctl(sample):
    msg = unseal(str(sample.key_expr), "scheduler", sample.payload.to_bytes())
    if msg is None:
        return
    _, ver, kind, count, step = HDR.unpack_from(msg)
    with lock:
        if kind == GRANT and step > st["granted"]:
            st["granted"] = step
            try_step()
        elif kind == STOP:
            done.set()


def on_scheduler(sample):  # a node never outlives its scheduler
    if sample.kind == zenoh.SampleKind.DELETE:
        with lock:
            fail("the scheduler is gone")


seen, seen_lock = set(), threading.Lock()
partners = {f"{R}/alive/plant/{AGENT}"} | {f"{R}/alive/controller/{j}" for j in NBRS + me["out_neighbors"]}
all_seen = threading.Event()


def on_partner(sample):
    with seen_lock:
        if sample.kind == zenoh.SampleKind.PUT:
            seen.add(str(sample.key_expr))
        if partners <= seen:
            all_seen.set()


subs = [z.declare_subscriber(key, on_data) for key in [Y_KEY, *V_KEYS]] + [z.declare_subscriber(f"{R}/ctl/*", on_ctl)]
tokens = [z.liveliness().declare_token(f"{R}/alive/controller/{AGENT}"),
          z.liveliness().declare_token(f"{R}/alive/process/{PROC}")]
watch = [z.liveliness().declare_subscriber(f"{R}/alive/scheduler/0", on_scheduler, history=True)]
watch += [z.liveliness().declare_subscriber(key, on_partner, history=True) for key in sorted(partners)]
if not all_seen.wait(args.timeout):
    with lock:
        fail(f"partners {sorted(partners - seen)} not reachable after {args.timeout:g} s")
else:
    records = [["u", p], ["v", n]] + ([["d", 1]] if ADAPTIVE and KIND != "leader" else [])
    ready = {"role": "controller", "agent": AGENT, "records": records, "process": PROC, "pid": os.getpid(),
             "subscriptions": [Y_KEY, *V_KEYS], "publications": [U_KEY, V_KEY]}
    text = json.dumps(ready).encode()
    put(NODE_KEY, header(READY, len(text), -1) + text)
for sig in (signal.SIGTERM, signal.SIGINT):  # ended by hand: tell the scheduler (FAIL), exit 1
    signal.signal(sig, lambda signum, _f: fail(f"interrupted ({signal.Signals(signum).name})", "interrupted"))
last_ready, seq = time.monotonic(), 0
while not done.wait(0.1):  # HEARTBEAT every 0.1 s until STOP or failure; READY again each second until GRANT
    with lock:
        last = st["k"] - 1  # the last completed step (-1 before the first)
        if st["granted"] < 0 and time.monotonic() - last_ready >= 1.0 and all_seen.is_set():
            put(NODE_KEY, header(READY, len(text), -1) + text)
            last_ready = time.monotonic()
    seq += 1  # busy seconds (0: this node computes a step within one callback), then the sequence number
    put(f"{R}/node/process/{PROC}", header(HEARTBEAT, 2, last) + struct.pack("<dQ", 0.0, seq), f"process {PROC}")
for ent in subs + watch + tokens:
    ent.undeclare()
z.close()
sys.exit(st["exit"])
