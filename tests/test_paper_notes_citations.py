"""Every comment or docstring in cosim/ and controllers/ that cites the paper notes (``PAPER_NOTES``, i.e.
docs/PAPER_NOTES.md, as that file calls itself) names a part of it that exists: a numbered item of its
corrections ("correction 3", "note 7", "PAPER_NOTES 6") or a section by the words of its heading
("sampled-data", "the example", quoted or not)."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
NOTES = ROOT / "docs" / "PAPER_NOTES.md"

CITE = re.compile(r"(?:docs/)?PAPER_NOTES(?:\.md)?")
# what follows the name: an item number, else a section's words (quoted, or up to the next punctuation)
ITEM = re.compile(r"""[\s,:'"(]*(?:(?:correction|note|item)\s+)?(\d+)\b""", re.IGNORECASE)
NAMED = re.compile(r"""[\s,:(]*(?:"([^"]+)"|([A-Za-z][A-Za-z -]*))""")


def _words(text: str) -> set[str]:
    return set(re.findall(r"[a-z][a-z-]*", text.lower()))


def _notes() -> tuple[list[str], set[int]]:
    """The section headings of the notes and the numbers of the items of its corrections section."""
    headings, items, in_corrections = [], set(), False
    for line in NOTES.read_text(encoding="utf-8").splitlines():
        if line.startswith("## "):
            headings.append(line[3:])
            in_corrections = line[3:].lower().startswith("corrections")
        elif in_corrections and (m := re.match(r"(\d+)\. ", line)):
            items.add(int(m.group(1)))
    return headings, items


def _citations() -> list[tuple[str, int, str]]:
    """``(file, line, the text after the name)`` of every citation in cosim/ and controllers/."""
    out = []
    for pkg in ("cosim", "controllers"):
        for path in sorted((ROOT / pkg).rglob("*.py")):
            text = path.read_text(encoding="utf-8")
            for m in CITE.finditer(text):
                line = text.count("\n", 0, m.start()) + 1
                out.append((str(path.relative_to(ROOT)), line, text[m.end() : m.end() + 80]))
    return out


def _problem(after: str, headings: list[str], items: set[int]) -> str | None:
    if m := ITEM.match(after):
        return None if int(m.group(1)) in items else f"item {m.group(1)} is not in the corrections ({sorted(items)})"
    m = NAMED.match(after)
    name = (m.group(1) or m.group(2)).strip() if m else ""
    if not name:
        return "names no item or section"
    if any(_words(name) <= _words(h) for h in headings):
        return None
    return f"no section's heading has the words {name!r} (headings: {headings})"


def test_the_notes_are_committed_under_the_name_the_comments_use():
    assert NOTES.is_file()
    title = NOTES.read_text(encoding="utf-8").splitlines()[0]
    assert title.startswith("# ") and "`PAPER_NOTES`" in title
    headings, items = _notes()
    assert len(headings) >= 3 and items == set(range(1, max(items) + 1))


def test_every_citation_names_a_part_of_the_notes_that_exists():
    headings, items = _notes()
    cites = _citations()
    assert len(cites) >= 10  # the comments do cite the notes (a renamed token would pass vacuously)
    bad = [f"{f}:{line}: PAPER_NOTES{after.splitlines()[0]!r}: {why}" for f, line, after in cites
           if (why := _problem(after, headings, items))]
    assert not bad, "\n".join(bad)


def test_the_checker_refuses_what_it_should():
    headings, items = _notes()
    assert _problem(" correction 9: x", headings, items)
    assert _problem(", the appendix)", headings, items)
    assert _problem(")", headings, items)
    assert _problem(" note 7; derived below", headings, items) is None
    assert _problem(', "Sampled-data behaviour".', headings, items) is None
