"""The docs stand alone: they cite no file outside the repository, and their figures exist."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOCS = sorted([ROOT / "README.md", *(ROOT / "docs").glob("*.md"), *(ROOT / "benchmarks").glob("*.md")])
SOURCES = sorted((ROOT / "selfex_marl").rglob("*.py"))


@pytest.mark.parametrize("path", DOCS + SOURCES, ids=lambda p: str(p.relative_to(ROOT)))
def test_no_reference_to_a_spec_outside_the_repository(path):
    text = path.read_text()
    assert not re.search(r"\bSPEC\b", text), f"{path.name} cites SPEC: write the choice in docs/ instead"


@pytest.mark.parametrize("path", DOCS, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_image_a_page_shows_is_committed(path):
    for target in re.findall(r"!\[[^\]]*\]\(([^)]+)\)", path.read_text()):
        assert (path.parent / target).is_file(), f"{path.name} shows {target}, which does not exist"
