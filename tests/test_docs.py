"""The docs stand alone: they cite no file outside the repository, their figures exist, and they speak
to users, not of the team that wrote them."""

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


INTERNAL = re.compile(r"\bengineers?\b|\bissue (?:\d+|notes)\b|\bissue's\b|\bthe issue\b|\bsessions?\b|\bi13a\b|"
                      r"\bhelper-\d|\bthe notes\b", re.IGNORECASE)
"""Words of how the project was made (its team, its tracker), which users do not know."""


USER_PAGES = sorted({*DOCS, *(ROOT / "docs").rglob("*.md"), *(ROOT / "examples").rglob("*.md")})


@pytest.mark.parametrize("path", USER_PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_the_docs_speak_to_users_not_of_the_team(path):
    found = [(number, match.group(0)) for number, line in enumerate(path.read_text().splitlines(), 1)
             for match in INTERNAL.finditer(line)]
    assert not found, f"{path.relative_to(ROOT)}: {found}"
