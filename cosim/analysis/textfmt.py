"""Plain-text layout of the analysis reports: wrapped paragraphs and left-aligned tables within
:data:`TEXT_WIDTH` columns. Shared by :mod:`cosim.analysis.containment` (the report) and the sections it
includes (:mod:`cosim.analysis.rates`), so that they import it and not each other."""
from __future__ import annotations

import textwrap

__all__ = ["TEXT_WIDTH", "table_text", "wrap"]

TEXT_WIDTH = 100  # the text report's lines fit this many columns (long fields are wrapped)


def wrap(text: str, indent: str, width: int = TEXT_WIDTH) -> list[str]:
    """``text`` as lines of at most ``width`` columns, the first indented by ``indent``, the rest two more."""
    return textwrap.wrap(text, width=width, initial_indent=indent, subsequent_indent=indent + "  ",
                         break_long_words=False, break_on_hyphens=False) or [indent]


def table_text(header: list[str], rows: list[list[str]], indent: str = "  ") -> list[str]:
    """Left-aligned columns (two spaces apart), as wide as their widest cell."""
    widths = [max(len(c) for c in col) for col in zip(header, *rows, strict=False)]
    return [_row(header, widths, indent)] + [_row(r, widths, indent) for r in rows]


def _row(cells: list[str], widths: list[int], indent: str) -> str:
    return (indent + "  ".join(c.ljust(w) for c, w in zip(cells, widths, strict=False))).rstrip()
