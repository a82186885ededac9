"""The error of the log package: a file that is not a readable cosim run log (or whose run metadata is
malformed). Its own module so that :mod:`cosim.log.reader` and :mod:`cosim.log.periods` both raise it
while the reader imports the periods parser (imports go one way: errors <- periods <- reader)."""
from __future__ import annotations

from cosim.errors import CosimError

__all__ = ["LogError"]


class LogError(CosimError, ValueError):
    """A file that is not a readable cosim run log."""
