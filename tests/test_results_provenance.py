"""Every committed result names what made it, and was made with the locked MuJoCo and numpy.

A JSON file holds a ``"provenance"`` entry; a CSV, text or log file a ``NAME.provenance.json``
sidecar; a policy or a training checkpoint (``.npz``) a ``"provenance"`` in its ``meta`` JSON text; an optuna study (``.db``) a ``"provenance"`` user attribute on each study; a Markdown
table or a figure is the rendering of a JSON file beside it, which holds provenance.
"""

from __future__ import annotations

import json
import sqlite3
import subprocess
from pathlib import Path

import numpy as np
import pytest

from selfex_marl.provenance import NUMERIC_PACKAGES
from selfex_marl.runtime.io import sidecar
from tests.conftest import ROOT, TEST_LOCK, _lockcheck

FOLDERS = (ROOT / "docs" / "results", ROOT / "docs" / "demo")
def _committed(folder: Path) -> list[Path]:
    """The files git tracks under ``folder`` (every file there outside a git checkout)."""
    listed = subprocess.run(["git", "-C", str(ROOT), "ls-files", "-z", "--", str(folder)], capture_output=True)
    if listed.returncode:
        return [p for p in folder.rglob("*") if p.is_file()]
    return [ROOT / name for name in listed.stdout.decode().split("\0") if name]


FILES = sorted(p for folder in FOLDERS for p in _committed(folder) if p.name != "README.md"
               and not p.name.endswith(".provenance.json"))
LOCKED = {name: _lockcheck().pins(TEST_LOCK)[name] for name in NUMERIC_PACKAGES}


def provenances(path: Path) -> list[dict]:
    """The provenance records that cover ``path`` (empty if none)."""
    if path.suffix == ".json":
        return [json.loads(path.read_text()).get("provenance") or {}]
    if path.suffix == ".npz":  # a policy or a training checkpoint: its meta, a JSON text (array), holds it
        with np.load(path, allow_pickle=False) as data:
            if "meta" not in data.files:
                return []
            return [json.loads(str(data["meta"].reshape(-1)[0])).get("provenance") or {}]
    if path.suffix == ".db":
        with sqlite3.connect(f"file:{path}?mode=ro", uri=True) as db:
            studies = db.execute("SELECT study_id FROM studies").fetchall()
            stored = dict(db.execute("SELECT study_id, value_json FROM study_user_attributes WHERE key = 'provenance'"))
        return [json.loads(stored[sid]) if sid in stored else {} for (sid,) in studies]
    if sidecar(path).exists():
        return [json.loads(sidecar(path).read_text())["provenance"]]
    if path.suffix in (".md", ".png"):
        return [p for json_file in path.parent.glob("*.json") if not json_file.name.endswith(".provenance.json")
                for p in provenances(json_file)][:1]
    return []


@pytest.mark.parametrize("path", FILES, ids=lambda p: str(p.relative_to(ROOT)))
def test_the_committed_result_names_its_versions_and_they_are_the_locked_ones(path):
    records = provenances(path)
    assert records and all(records), f"{path.relative_to(ROOT)} carries no provenance"
    for record in records:
        assert {name: record.get(name) for name in NUMERIC_PACKAGES} == LOCKED, path.relative_to(ROOT)
