"""Secrets kept out of logs and CONFIG: a scenario's passwords are replaced by ``"<redacted>"``.

Used by the log writers of every runner (:mod:`cosim.runinfo`) and by the runtime's CONFIG
(:mod:`cosim.runtime.integrity` re-exports it); a module of its own so that neither imports the other.
"""

from __future__ import annotations

import re

__all__ = ["REDACTED", "redact_toml"]

#: redacted values in logs and CONFIG
REDACTED = "<redacted>"


def redact_toml(text: str, keys: tuple[str, ...] = ("password",)) -> str:
    """``text`` with the value of every ``key = ...`` line of ``keys`` replaced by ``"<redacted>"``
    (comments kept; a scenario's passwords never reach a log)."""
    out = []
    names = "|".join(map(re.escape, keys))
    pat = re.compile(rf'^(\s*(?:{names})\s*=\s*)("(?:[^"\\]|\\.)*"|\'[^\']*\'|[^#\s]+)(.*)$')
    for line in text.splitlines(keepends=True):
        m = pat.match(line.rstrip("\r\n"))
        if m:
            end = line[len(line.rstrip("\r\n")):]
            line = f'{m.group(1)}"{REDACTED}"{m.group(3)}{end}'
        out.append(line)
    return "".join(out)
