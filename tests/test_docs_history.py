"""Docs and source are reference text: what is true now, not how it came to be.

History (issue numbers, rounds of work, the machine's load while something was measured,
whose jobs ran beside it, scratch paths of one machine, before/after timings) belongs in
the commit log. This test scans every docs page,
the README and every source line of the packages and scripts (code, comments, docstrings
and string literals alike) for such phrases, and checks that the README stays short and
that the docs index links every page.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SOURCE_DIRS = ("fara_gym", "controllers", "agents", "scripts", "fara_app")
README_MAX_LINES = 150

# Each pattern names one kind of history; case-insensitive.
HISTORY = {
    "an issue number": r"\bissues?\s*#?\d+|#\d+\b(?=[^\d]|$)|\b(before|after|since|of|in) (the )?issue\b",
    "a round of work": (r"\b(this|last|previous|next|later|earlier|that|the|same|a|one|each|every|"
                        r"second|third|first) rounds?\b(?! trip)|\bround \d+|\brounds? ago\b"),
    "the machine's load": r"\bload (average|\d)|\b1-min(ute)? load\b|\bunder load\b",
    "a scratch path": r"(?<![\w.])/work/|(?<![\w.])/tmp/[A-Za-z_]",
    "whose jobs": r"\bthe lead'?s\b|\bother helpers?\b",
    "a before/after timing": r"\d[\d.]*\s*→\s*\d[\d.]*\s*(µs|ms|s)\b",
}
# Lines that match a pattern without being history, each with its reason.
ALLOWED = {
    "load average (1 min) at the start and the end of the run":
        "the benchmark prints the load of its own run beside its numbers: a measurement",
}
_PATTERNS = {kind: re.compile(rx, re.IGNORECASE) for kind, rx in HISTORY.items()}


def _texts() -> list[Path]:
    files = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    for folder in SOURCE_DIRS:
        if (ROOT / folder).is_dir():
            files += sorted(p for p in (ROOT / folder).rglob("*")
                            if p.suffix in (".py", ".md", ".yml", ".yaml") and p.is_file())
    return files


def history_phrases(text: str) -> list[tuple[int, str, str]]:
    """(line number, kind, matched text) of every history phrase in ``text``."""
    hits = []
    for number, line in enumerate(text.splitlines(), 1):
        if any(allowed in line for allowed in ALLOWED):
            continue
        for kind, pattern in _PATTERNS.items():
            for match in pattern.finditer(line):
                hits.append((number, kind, match.group(0)))
    return hits


@pytest.mark.parametrize("sample, kind", [
    ("the plant of before issue 11", "an issue number"),
    ("the bar of issue #16", "an issue number"),
    ("see #16 for why", "an issue number"),
    ("(added in a later round)", "a round of work"),
    ("this round compiled it", "a round of work"),
    ("round 3 made it faster", "a round of work"),
    ("measured at load 0.7", "the machine's load"),
    ("the 1-minute load average was 1.3", "the machine's load"),
    ("results in /work/rl_s4/study", "a scratch path"),
    ("python x.py --out /tmp/run", "a scratch path"),
    ("the lead's jobs held one core", "whose jobs"),
    ("(measured, 73 → 49 µs)", "a before/after timing"),
])
def test_each_kind_of_history_is_caught(sample, kind):
    assert kind in {k for _, k, _ in history_phrases(sample)}


@pytest.mark.parametrize("sample", [
    "a state_dict round trip", "rounded up to two digits", "the issue's bar", "load_urdf(path)",
    "tmp_path / 'out'", "a fresh venv in tempfile.mkdtemp()", "x[0] # first row", "round(x, 3)",
    "joint 3 from 7.7e-6 → 1.3e-3 rad",
])
def test_reference_text_passes(sample):
    assert history_phrases(sample) == []


def test_docs_and_source_name_no_history():
    found = []
    for path in _texts():
        text = path.read_text(encoding="utf-8")
        found += [f"{path.relative_to(ROOT)}:{n}: {kind}: {hit!r}" for n, kind, hit in history_phrases(text)]
    assert not found, "history in docs or source (it belongs in the commit log):\n" + "\n".join(found)


def test_readme_is_short():
    lines = (ROOT / "README.md").read_text(encoding="utf-8").count("\n")
    assert lines <= README_MAX_LINES, f"README.md has {lines} lines, at most {README_MAX_LINES}"


def test_docs_index_links_every_page():
    index = (ROOT / "docs" / "index.md").read_text(encoding="utf-8")
    linked = set(re.findall(r"\]\(([\w.-]+\.md)\)", index))
    pages = {p.name for p in (ROOT / "docs").glob("*.md")} - {"index.md"}
    assert pages <= linked, f"docs/index.md does not link {sorted(pages - linked)}"


def test_doc_links_resolve():
    # Every relative link of the README and the docs points at a file or folder that exists.
    for page in [ROOT / "README.md", *(ROOT / "docs").glob("*.md")]:
        for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", page.read_text(encoding="utf-8")):
            if "://" in target:
                continue
            assert (page.parent / target).exists(), f"{page.relative_to(ROOT)} links {target}, which is missing"
