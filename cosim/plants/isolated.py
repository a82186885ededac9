"""``IsolatedPlant``: an FMU plant in a child process of its own (``plant.isolate = true``, in process).

A native crash of the FMU (SIGSEGV in ``doStep``, an ``abort()``) then kills only the child: the run stops
with a PlantError naming the agent, the signal and the step, and the log is finished like after any other
failure. The child builds the plant exactly as the runner would (the backend's ``make``,
:mod:`cosim.plants.registry`), so every check, error message and value is the same; the FMU's stdout goes
to stderr there.

One round trip per macro step: ``set_inputs`` only stores u; ``step`` sends (t, h, u) and gets back the
outputs and state after the step, which ``get_outputs``/``get_state`` then return without IPC. The child
is started with the ``spawn`` method (no inherited threads or loaded FMU libraries) and always reaped on
``close()`` (asked to exit, then terminated, then killed, each bounded in time).

Not the default: the round trip costs far more than a C FMU's step (bench/bench_isolate.py measures
the ratio), while the in-process runner already keeps the log up to its last flush and names the agent
on a native crash; ``--mode distributed`` isolates every plant anyway.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
from pathlib import Path
from typing import Any

import numpy as np

from cosim.plants.base import PlantError, PlantTerminated
from cosim.plants.registry import backend_of
from cosim.plants.spec import parse_plant_spec_json

_REPLY_TIMEOUT_S = 600.0  # a hang guard only: an FMU step on a loaded machine never takes this long


def _child(conn, agent: str, spec_json: str, model: dict, x0: list, base_dir: str, leader: bool,
           work_dir: str | None = None) -> None:
    os.dup2(2, 1)  # the FMU's prints go to stderr
    try:
        spec = parse_plant_spec_json(spec_json)
        plant = backend_of(spec).make(agent, spec, {k: np.asarray(v, dtype=float) for k, v in model.items()},
                                      np.asarray(x0, dtype=float).ravel(), Path(base_dir), leader=leader,
                                      work_dir=Path(work_dir) if work_dir else None, zoh=None)
    except BaseException as e:  # noqa: BLE001 - reported to the parent, which raises it there
        conn.send(("error", type(e).__name__, str(e), None))
        return
    conn.send(("ok", (plant.n_inputs, plant.n_outputs, plant.n_states, list(getattr(plant, "warnings", []))),
               plant.get_outputs(), plant.get_state()))
    while True:
        msg = conn.recv()
        try:
            if msg[0] == "step":
                _, t_ns, h_ns, u = msg
                if u is not None:
                    plant.set_inputs(u)
                plant.step(t_ns, h_ns)
            elif msg[0] == "reset":
                plant.reset()
            elif msg[0] == "close":
                plant.close()
                conn.send(("ok", None, None, None))
                return
            conn.send(("ok", None, plant.get_outputs(), plant.get_state()))
        except PlantTerminated as e:
            conn.send(("terminated", e.agent, str(e), (e.t, e.function, e.status)))
        except BaseException as e:  # noqa: BLE001 - reported to the parent, which raises it there
            conn.send(("error", type(e).__name__, str(e), _fields(e)))


def _fields(e: BaseException) -> tuple | None:
    """What a PlantError carries besides its message (the FMI function and status), for the parent."""
    return (e.agent, e.function, e.status) if isinstance(e, PlantError) else None


class IsolatedPlant:
    """The plant of ``agent`` built and stepped in a child process (see the module docstring)."""

    def __init__(self, agent: str, spec, model, x0: np.ndarray, base_dir: Path, *, leader: bool = False) -> None:
        import tempfile

        self.name = str(agent)
        ctx = mp.get_context("spawn")
        self._conn, child = ctx.Pipe()
        model = {k: np.asarray(v, dtype=float).tolist() for k, v in model.items() if v is not None}
        # the child extracts its FMU here; close() removes it even after the child crashed
        self.work_dir = Path(tempfile.mkdtemp(prefix="cosim_isolated_"))
        self._proc: Any = ctx.Process(target=_child, name=f"cosim-plant-{agent}", daemon=True,
                                 args=(child, self.name, spec.model_dump_json(), model,
                                       np.asarray(x0, dtype=float).tolist(), str(base_dir), leader,
                                       str(self.work_dir)))
        self._proc.start()
        child.close()
        self._t_ns = 0
        self._u: np.ndarray | None = None
        try:
            sizes, self._y, self._x = self._reply("start")
        except BaseException:
            self.close()
            raise
        self.n_inputs, self.n_outputs, self.n_states, self.warnings = sizes

    def _reply(self, what: str):
        try:
            if not self._conn.poll(_REPLY_TIMEOUT_S):
                raise PlantError(f"agent {self.name!r}: the isolated plant process did not answer ({what}) "
                                 f"within {_REPLY_TIMEOUT_S:g} s")
            kind, a, b, c = self._conn.recv()
        except (EOFError, OSError, ConnectionError):
            self._proc.join(5.0)
            code = self._proc.exitcode
            how = (f"was killed by {signal.Signals(-code).name} (a native crash in the FMU)" if code and code < 0
                   else f"exited with status {code}")
            self._closed = True
            raise PlantError(f"agent {self.name!r}: the FMU plant's process (plant.isolate = true) {how} during "
                             f"{what} at t = {self._t_ns * 1e-9:.9g} s") from None
        if kind == "terminated":
            t, function, status = c
            raise PlantTerminated(b, a, t, function=function, status=status)
        if kind == "error":  # c: (agent, FMI function, status) of a PlantError, else None
            raise PlantError(b) if c is None else PlantError(b, agent=c[0], function=c[1], status=c[2])
        return a, b, c

    # ---- Plant protocol --------------------------------------------------------------------------------

    def reset(self) -> None:
        self._conn.send(("reset",))
        _, self._y, self._x = self._reply("reset")
        self._t_ns = 0

    def set_inputs(self, u: np.ndarray) -> None:
        self._u = np.asarray(u, dtype=float).copy()

    def get_outputs(self) -> np.ndarray:
        return self._y.copy()

    def get_state(self) -> np.ndarray | None:
        return None if self._x is None else self._x.copy()

    def step(self, t_ns: int, h_ns: int) -> None:
        self._conn.send(("step", t_ns, h_ns, self._u))
        self._t_ns = t_ns
        _, self._y, self._x = self._reply(f"the step from t = {t_ns * 1e-9:.9g} s")
        self._t_ns = t_ns + h_ns

    def close(self) -> None:
        proc = getattr(self, "_proc", None)
        if proc is None:
            return
        self._proc = None
        try:
            if proc.is_alive():
                self._conn.send(("close",))
                if self._conn.poll(10.0):
                    self._conn.recv()
        except (EOFError, OSError, ConnectionError):
            pass  # the child is gone already: reaping it below is all that is left
        proc.join(10.0)
        if proc.is_alive():
            proc.terminate()
            proc.join(5.0)
        if proc.is_alive():
            proc.kill()
            proc.join(5.0)
        self._conn.close()
        if not proc.is_alive():  # the child's extraction folder (left behind when it crashed)
            import shutil

            shutil.rmtree(self.work_dir, ignore_errors=True)

    def __del__(self) -> None:  # pragma: no cover - best effort
        try:
            self.close()
        except Exception:  # noqa: BLE001 - teardown at garbage collection: nobody to report to
            pass
