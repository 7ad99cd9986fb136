"""The package's comments and docstrings carry no dates and no measured timings, and every decision
record they link exists.

Measurements live in docs/decisions/ (the numbers, the date, the machine) and docs/results/ (the
raw files); a comment or a docstring says the reason in a line and names the record, e.g.
``# docs/decisions/013-mitsuba-samples.md``. The checks read the sources with ``tokenize`` (the
comments) and ``ast`` (every string statement: module, class and function docstrings and the
attribute docstrings of dataclass fields); nothing is imported.
"""
from __future__ import annotations

import ast
import io
import re
import tokenize
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "ntdm"

_MONTH = (r"(?:Jan(?:uary)?|Feb(?:ruary)?|Mar(?:ch)?|Apr(?:il)?|May|June?|July?|Aug(?:ust)?"
          r"|Sep(?:t(?:ember)?)?|Oct(?:ober)?|Nov(?:ember)?|Dec(?:ember)?)")
_YEAR = r"(?:19|20)\d{2}"
DATE = re.compile(
    rf"\b{_YEAR}-(?:0[1-9]|1[0-2])(?:-(?:0[1-9]|[12]\d|3[01]))?\b"  # 2026-12-18, 2026-12
    rf"|\b(?:\d{{1,2}}(?:st|nd|rd|th)?\s+)?{_MONTH}\.?\s+(?:\d{{1,2}}(?:st|nd|rd|th)?,?\s+)?{_YEAR}\b"  # Dec 2026
)
# A measured time: milliseconds, or seconds with a fraction or a range ("0.16 s", "0.5-1.3 s",
# "1.1-1.2 s per image"), or a speed ratio ("6x faster").
TIMING = re.compile(
    r"\b\d+(?:\.\d+)?(?:\s?-\s?\d+(?:\.\d+)?)?\s?ms\b"
    r"|\b\d+(?:\.\d+)?\s?-\s?\d+(?:\.\d+)?\s?(?:s|sec|min)\b"
    r"|\b\d+\.\d+\s?s\b"
    r"|\b\d+(?:\.\d+)?x\s+(?:faster|slower)\b"
)
DECISION = re.compile(r"docs/decisions/(\d{3}-[A-Za-z0-9_.-]+?\.md)")


def prose(source: str) -> list[tuple[int, str]]:
    """(line, text) of every comment and every string statement (docstrings) of ``source``."""
    out = [(tok.start[0], tok.string) for tok in tokenize.generate_tokens(io.StringIO(source).readline)
           if tok.type == tokenize.COMMENT]
    for node in ast.walk(ast.parse(source)):
        if (isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant)
                and isinstance(node.value.value, str)):
            out.append((node.lineno, node.value.value))
    return sorted(out)


def findings(source: str) -> list[str]:
    """What a reviewer would flag in ``source``: dates and measured timings in its prose, and links
    to decision records that do not exist."""
    found = []
    for line, text in prose(source):
        found += [f"line {line}: date {m.group(0)!r}" for m in DATE.finditer(text)]
        found += [f"line {line}: timing {m.group(0)!r}" for m in TIMING.finditer(text)]
    for m in DECISION.finditer(source):
        if not (ROOT / "docs" / "decisions" / m.group(1)).is_file():
            line = source.count("\n", 0, m.start()) + 1
            found.append(f"line {line}: no such decision record docs/decisions/{m.group(1)}")
    return found


SOURCES = sorted(PACKAGE.rglob("*.py"))


def test_the_package_has_sources() -> None:
    assert len(SOURCES) > 50 and PACKAGE / "demo.py" in SOURCES


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: str(p.relative_to(ROOT)))
def test_no_dates_timings_or_dead_decision_links(path: Path) -> None:
    found = findings(path.read_text(encoding="utf-8"))
    assert not found, f"{path.relative_to(ROOT)}: " + "; ".join(found) + (
        " (put the numbers in a decision record under docs/decisions/ and link it)")


def test_the_package_links_decision_records() -> None:
    linked = {m.group(1) for p in SOURCES for m in DECISION.finditer(p.read_text(encoding="utf-8"))}
    assert len(linked) >= 20, sorted(linked)


@pytest.mark.parametrize("source", [
    "# measured 2026-12-18 on a 2-core CPU\nx = 1\n",
    "# as of 2026-12\nx = 1\n",
    "x = 1  # Dec 2026: 12 images\n",
    "def f():\n    \"\"\"Chosen on 18 December 2026.\"\"\"\n",
    "class A:\n    \"\"\"Since Dec. 18, 2026.\"\"\"\n",
    "\"\"\"Module: measured in March 2026.\"\"\"\n",
    "x = 1\n\"\"\"Attribute docstring, 2027-01-05.\"\"\"\n",
    "# one step took 52.1 ms\nx = 1\n",
    "# 0.16-0.19 s against 1.1-1.2 s\nx = 1\n",
    "def f():\n    \"\"\"Converting takes 0.5 s.\"\"\"\n",
    "# 6x faster than einsum\nx = 1\n",
    "# docs/decisions/999-no-such-record.md\nx = 1\n",
    "x = 1  # (docs/decisions/013-mitsuba-sample.md)\n",
])
def test_a_planted_date_timing_or_dead_link_is_found(source: str) -> None:
    assert findings(source), source


@pytest.mark.parametrize("source", [
    "# docs/decisions/013-mitsuba-samples.md\nx = 1\n",
    "SEED = 20240  # seed 2026 of a 2-core run, 2048 channels, 12-16 images\n",
    "# levels 1-3, 8 x 3 x 192 x 240, sigma 0.2 px^2\nx = 1\n",
    "s = \"2026-12-18\"  # a string literal in code is not prose\n",
    "# fits in 20 minutes (a budget); May the fit converge\nx = 1\n",
    "def f():\n    \"\"\"Returns 2 s values at 3x the size.\"\"\"\n",
])
def test_ordinary_prose_passes(source: str) -> None:
    assert not findings(source), findings(source)
