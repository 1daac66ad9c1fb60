"""The tree keeps the reasons for its choices, not the story of how they were made.

The README, docs, docstrings and comments carry no work history: no calendar dates of
measurements, no talk of the particular virtual machine a figure came from, no tracker or
work-session numbers and no paths into a checkout's neighbours. That story belongs in the
commit messages. The patterns are assembled from pieces so that this file's own source
does not match them: it is scanned like every other file.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

SOURCE_DIRS = ("flightctl", "sim", "tests", "tools")
"""Trees whose .py, .md and .toml files are scanned (tests/data's tracks and traces are
neither, so only its README is read)."""
SOURCE_SUFFIXES = frozenset({".py", ".md", ".toml"})
DOC_SUFFIXES = frozenset({".md", ".rst", ".txt", ".py", ".toml"})
SKIPPED_DIRS = frozenset({"__pycache__", ".git", ".mypy_cache", ".pytest_cache",
                          ".ruff_cache", ".hypothesis"})

_YEAR = "20" + "2[4-9]"
PATTERNS: dict[str, re.Pattern[str]] = {
    "date": re.compile(r"\b" + _YEAR + r"-[01][0-9]-[0-3][0-9]\b"),
    "virtual machine diary": re.compile(r"\b" + "V" + "M" + r"\b"),
    "issue number": re.compile(r"\b[Ii]" + "ssue" + r" \d+"),
    "session number": re.compile(r"\b[Ss]" + "ession" + r" \d+"),
    "path outside the checkout": re.compile(re.escape(".." + "/") + "shared/"),
}


def _skipped(path: Path) -> bool:
    parts = path.relative_to(ROOT).parts
    return any(p.startswith(".venv") or p in SKIPPED_DIRS or p.endswith(".egg-info")
               for p in parts)


def scanned_files() -> Iterator[Path]:
    """README.md, every text file under docs/, and every .py/.md/.toml file under the
    source trees, in a stable order."""
    readme = ROOT / "README.md"
    if readme.is_file():
        yield readme
    for top, suffixes in [("docs", DOC_SUFFIXES)] + [(d, SOURCE_SUFFIXES)
                                                     for d in SOURCE_DIRS]:
        for path in sorted((ROOT / top).rglob("*")):
            if path.is_file() and path.suffix in suffixes and not _skipped(path):
                yield path


def offences(text: str) -> Iterator[tuple[int, str, str]]:
    """(line number, pattern name, the line) for every pattern hit in ``text``."""
    for number, line in enumerate(text.splitlines(), start=1):
        for name, pattern in PATTERNS.items():
            if pattern.search(line):
                yield number, name, line.strip()


def test_no_work_history_in_the_tree():
    found = []
    for path in scanned_files():
        text = path.read_text(encoding="utf-8", errors="replace")
        for number, name, line in offences(text):
            found.append(f"{path.relative_to(ROOT)}:{number}: {name}: {line[:160]}")
    assert not found, ("work history belongs in the commit message, not the tree "
                       f"({len(found)} hits):\n" + "\n".join(found))


def test_the_scan_covers_the_tree_and_this_file():
    files = {p.relative_to(ROOT).as_posix() for p in scanned_files()}
    assert "tests/unit/test_tree_hygiene.py" in files
    assert "docs/reference.md" in files
    assert "flightctl/loop.py" in files
    assert not any(f.startswith(".venv") for f in files)


def test_the_patterns_catch_what_they_are_for():
    year = "20" + "26"
    bad = [f"measured {year}-12-17 on a slow host",
           "on the " + "V" + "M, 2 cores",
           "see " + "is" + "sue 5's beacon",
           "(" + "Is" + "sue 7)",
           "as in " + "ses" + "sion 3",
           "from ../" + "shared/notes.md"]
    assert [len(list(offences(line))) for line in bad] == [1] * len(bad)
    good = ["MAVLink signing counts from 2015-01-01 00:00:00 UTC",
            "a GPX point at 2020-12-18T06:16:10Z",
            "the link session opens cflib",
            "tools/vm_stall_probe.py measures clock jumps",
            "the issue's targets", "seeds 12-17"]
    assert [list(offences(line)) for line in good] == [[]] * len(good)
