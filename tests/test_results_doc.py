"""RESULTS.md answers "does oprl reproduce the paper?" on its first screen, in one table whose
rows link to their sections, and every link and picture of it and of the logs in results/
resolves (the logs moved there from RESULTS.md in issue 26)."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "RESULTS.md"
LINK = re.compile(r"\]\(([^)\s]+)\)")


def slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces as hyphens."""
    s = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return s.replace(" ", "-")


def anchors(text: str) -> set[str]:
    return {slug(m.group(1)) for m in re.finditer(r"^#+ (.+)$", text, re.M)}


def first_table(text: str) -> list[str]:
    lines = text.split("\n")
    start = next(i for i, ln in enumerate(lines) if ln.startswith("|"))
    assert not any(ln.startswith("## ") for ln in lines[:start]), "a section before the table"
    end = next(i for i in range(start, len(lines)) if not lines[i].startswith("|"))
    return lines[start:end]


def test_the_first_screen_is_one_summary_table_linking_each_row_to_its_section():
    text = RESULTS.read_text()
    table = first_table(text)
    assert text.split("\n").index(table[0]) < 12, "the table must start on the first screen"
    head = [c.strip() for c in table[0].strip("|").split("|")]
    assert head[:5] == ["result", "paper", "oprl", "measured at", "met"], head
    rows = table[2:]
    here = anchors(text)
    kinds = " ".join(rows)
    # every paper table and every new task family has its rows
    for what in ("Table 1", "Table 2", "Table 5", "Constrained maze", "orbit-ccw", "orbit-cw",
                 "stay-top", "z-shape", "digit-2"):
        assert what in kinds, what
    assert not [r for r in rows if "to be added" in r], "a placeholder row is left"
    assert any("issue 28" in r for r in rows) and any("issue 25" in r for r in rows)
    for row in rows:
        cells = [c.strip() for c in row.strip("|").split("|")]
        assert all(cells[:5]), row  # a paper figure (or target), oprl's, the size, met or not
        targets = LINK.findall(cells[5])
        assert targets and all(t.startswith("#") and t[1:] in here for t in targets), row


def test_each_section_links_its_log_and_every_link_and_picture_resolves():
    text = RESULTS.read_text()
    sections = re.findall(r"^## (\d)\. ", text, re.M)
    assert sections == ["1", "2", "3", "4", "5", "6", "7"], sections  # cited as "RESULTS.md section N"
    for block in re.split(r"^## \d\. ", text, flags=re.M)[1:]:
        assert re.search(r"\]\(results/[\w-]+\.md\)", block), block[:80]
    for doc in [RESULTS, *sorted((ROOT / "results").glob("*.md"))]:
        body = doc.read_text()
        for target in LINK.findall(body):
            if target.startswith(("http://", "https://")):
                continue
            path, _, anchor = target.partition("#")
            dest = (doc.parent / path) if path else doc
            assert dest.exists(), f"{doc.name}: {target}"
            if anchor and dest.suffix == ".md":
                assert anchor in anchors(dest.read_text()), f"{doc.name}: {target}"
