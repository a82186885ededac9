"""The example plant node (examples/nodes/plant.py) with one deliberate protocol fault, for the
checker's tests: ``python broken_plant.py FAULT --agent ...``. Each fault is a one-place change of
the example's source; the replaced text must occur exactly once (so the fault is really made)."""

import sys
from pathlib import Path

FAULTS = {
    # every message with protocol version 3
    "version": ('HDR.pack(b"cz", VERSION, kind, count, step)', 'HDR.pack(b"cz", 3, kind, count, step)'),
    # never acknowledges a step
    "no-ack": ("if (k + 1) % ACK_EVERY == 0 or k == N:", "if False:"),
    # heartbeat every 1.5 s instead of 0.1 s
    "late-heartbeat": ("while not done.wait(0.1):", "while not done.wait(1.5):"),
    # a key bug: tags its own messages with the key of "plant-3" instead of "plant 3" (CONFIG is still read)
    "wrong-key": ("key=node_key(sender, SESSION)", "key=node_key(sender.replace(' ', '-'), SESSION)"),
    # the same key bug on its measurements y only (READY, ACK and heartbeats are right)
    "wrong-y-key": ("key=node_key(sender, SESSION)",
                    "key=node_key(sender.replace(' ', '-') if key.endswith('/y') else sender, SESSION)"),
    # tags every message with zeros instead of its BLAKE2b tag
    "bad-tag": ("return msg + tag(key, sender, msg) if SECRET else msg", "return msg + bytes(16) if SECRET else msg"),
    # publishes y(t_k) as soon as it has it, granted or not
    "beyond-grant": ('if st["published"] < k <= st["granted"] and k <= N:', 'if st["published"] < k <= N:'),
}

fault = sys.argv.pop(1)
old, new = FAULTS[fault]
path = Path(__file__).resolve().parents[2] / "examples" / "nodes" / "plant.py"
src = path.read_text()
assert src.count(old) == 1, f"{path}: the text of fault {fault!r} is not there once: {old!r}"
exec(compile(src.replace(old, new), str(path), "exec"), {"__name__": "__main__"})
