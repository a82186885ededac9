"""docs/PROTOCOL.md section 8 names every rule the checker reports, in the report's order."""

from __future__ import annotations

import re

from protocol_helpers import ROOT

from cosim.runtime.conformance import RULES


def test_section_8_lists_the_rules_in_order():
    doc = (ROOT / "docs" / "PROTOCOL.md").read_text()
    sec = doc.split("## 8. Conformance", 1)[1]
    listed = sec.split("It reports every rule (", 1)[1].split(")", 1)[0]
    assert re.findall(r"`([a-z]+)`", listed) == list(RULES)
    for rule in ("subscriptions", "receive", "heartbeat"):  # each has its paragraph
        assert f"* **`{rule}`**" in sec, rule
