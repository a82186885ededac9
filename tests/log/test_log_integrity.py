"""A log that is damaged or cut short says so (issue 24): a chunk skipped for a bad CRC makes the log
incomplete, a changed byte in the stored scenario is detected by its digest, and a disk that fills up
during an in-process run leaves a readable log holding the samples written so far."""

from __future__ import annotations

import hashlib
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from cosim.cli import app
from cosim.inprocess import run_inprocess
from cosim.log import read_log
from cosim.log.writer import SCENARIO_DIGEST_KEY
from cosim.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "examples" / "paper_observer.toml"
CHUNK = 0x06  # MCAP opcode


@pytest.fixture(scope="module")
def run_log(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("integrity") / "run.mcap"
    run_inprocess(load_scenario(EXAMPLE).with_overrides(t_end=2.0), out=out, progress=False)
    return out


def _chunks(data: bytes) -> list[tuple[int, int]]:
    """(start, end) of each top-level chunk record's content."""
    pos, out = 8, []
    while pos + 9 <= len(data):
        op, ln = data[pos], struct.unpack_from("<Q", data, pos + 1)[0]
        if op == CHUNK:
            out.append((pos + 9, pos + 9 + ln))
        if op == 0x02:  # footer
            break
        pos += 9 + ln
    return out


def test_a_chunk_with_a_bad_crc_makes_the_log_incomplete(run_log, tmp_path):
    data = bytearray(run_log.read_bytes())
    chunks = _chunks(bytes(data))
    assert len(chunks) >= 2, "the test needs a log of several chunks"
    a, b = chunks[0]
    data[b - 10] ^= 0xFF  # a byte of the first chunk's (compressed) records
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    assert read_log(run_log).complete
    log = read_log(bad)
    assert not log.complete
    assert any("chunk 0" in w and ("CRC" in w or "decompressed" in w) for w in log.warnings), log.warnings
    r = CliRunner().invoke(app, ["analyze", str(bad)])
    assert "INCOMPLETE" in r.output and "(complete)" not in r.output, r.output


def test_a_changed_byte_in_the_stored_scenario_is_detected(run_log, tmp_path):
    good = read_log(run_log)
    text = good.scenario_text.encode()
    assert good.meta[SCENARIO_DIGEST_KEY] == hashlib.sha256(text).hexdigest()
    assert not any("digest" in w for w in good.warnings)
    data = run_log.read_bytes()
    at = data.index(b"kappa = 0.1")
    changed = tmp_path / "changed.mcap"
    changed.write_bytes(data[:at] + b"kappa = 0.2" + data[at + len(b"kappa = 0.1"):])
    log = read_log(changed)
    assert "kappa = 0.2" in log.scenario_text
    assert any("does not match its SHA-256 digest" in w for w in log.warnings), log.warnings


FSIZE_LIMIT = 200_000  # bytes (the size of the full tmpfs): a 1 MiB chunk never fit in it

_LIMITED = """
import resource, signal, sys
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails with EFBIG, as on a full disk
resource.setrlimit(resource.RLIMIT_FSIZE, ({limit}, {limit}))
sys.argv = ["cosim"] + sys.argv[1:]
from cosim.cli import main
main()
"""


def test_a_full_disk_in_process_keeps_the_samples_written_so_far(tmp_path):
    """The file-size limit (RLIMIT_FSIZE) of a subprocess stands in for a full disk: no root needed."""
    text = EXAMPLE.read_text().replace("every = 10 ", "every = 1  ")
    assert "every = 1 " in text
    scen = tmp_path / "dense.toml"
    scen.write_text(text)
    out = tmp_path / "full.mcap"
    r = subprocess.run([sys.executable, "-c", _LIMITED.format(limit=FSIZE_LIMIT), "run", str(scen), "--mode",
                        "inprocess", "--t-end", "2", "--out", str(out), "--no-progress"],
                       capture_output=True, text=True, timeout=600, cwd=ROOT, stdin=subprocess.DEVNULL)
    assert r.returncode == 1, r.stderr[-2000:]
    assert "Traceback" not in r.stderr and f"cosim: error: cannot write {out}: File too large" in r.stderr, r.stderr
    log = read_log(out)
    assert not log.complete and log.warnings
    t, x = log.signals("1", "x")
    assert len(t) >= 50, f"only {len(t)} samples of agent 1 survived"
    # the samples kept are the run's own: equal to the same run without the limit
    ref = tmp_path / "ref.mcap"
    run_inprocess(load_scenario(scen).with_overrides(t_end=2.0), out=ref, progress=False)
    t_ref, x_ref = read_log(ref).signals("1", "x")
    np.testing.assert_array_equal(t, t_ref[:len(t)])
    np.testing.assert_array_equal(x, x_ref[:len(t)])
