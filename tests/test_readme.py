"""README.md's headline table is copied from the shipped ``tables.md``: each of its numbers must be that
file's (a hand-kept copy goes stale when the reproduction is rerun)."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
TABLES = ROOT / "data" / "wide" / "results" / "tables.md"
"""the shipped reproduction's tables (what `make reproduce` writes: ``Paths.of("full").results``)"""
README_LABELS = {"HA* (paper-like budget)": "HA*", "SAC (the prior)": "SAC"}
"""README row label -> its Table II label in tables.md, where they differ"""


def _rows(text: str, heading: str) -> dict[str, list[str]]:
    """The rows of the first markdown table after ``heading``: label -> the other cells."""
    block = text.split(heading, 1)[1]
    rows = {}
    for line in block.splitlines()[1:]:
        if not line.startswith("|"):  # prose or a blank line: before the table, or its end
            if rows:
                break
            continue
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if set(cells[0]) <= {"-"} or cells[0] == "method":
            continue
        rows[cells[0].removeprefix("**").removesuffix("**")] = cells[1:]  # README bolds the DRIP rows
    return rows


def _numbers(cell: str) -> list[float]:
    return [float(x) for x in re.findall(r"-?\d+(?:\.\d+)?", cell.replace("**", ""))]


def test_the_readme_headline_table_is_the_shipped_table_two_digit_for_digit():
    readme = _rows((ROOT / "README.md").read_text(), "## The headline: Table II")
    table = _rows(TABLES.read_text(), "## Table II: success by level")
    assert len(readme) >= 8, readme.keys()
    for label, cells in readme.items():
        want = table[README_LABELS.get(label, label)]  # a README row that tables.md lacks is a KeyError
        normal, medium, hard, overall = (_numbers(c) for c in want[1:5])
        got = [_numbers(c) for c in cells[:4]]
        assert got[0][0] == normal[0] and got[1][0] == medium[0] and got[2][0] == hard[0], label
        mean, lo, hi = got[3]
        assert mean == overall[0], label
        # the CI to whole points (tables.md's one decimal is itself rounded: 75.5 may read 75 or 76)
        assert abs(lo - overall[1]) <= 0.5 and abs(hi - overall[2]) <= 0.5, (label, (lo, hi), overall[1:])
        assert cells[4] == want[5], label  # the paper's numbers beside it


def test_the_tables_file_read_here_is_the_full_profiles():
    from drip_lite.pipeline import Paths

    assert TABLES == Paths.of("full").results / "tables.md"
