"""Compares the running interpreter's installed distributions with a lock file (stdlib only).

    python scripts/lockcheck.py requirements/test.txt      # exit 0: as locked; 1: prints what differs
    python scripts/lockcheck.py LOCK.txt --allow-extra    # packages the lock does not name are fine
    python scripts/lockcheck.py BUILT.txt --covers WANTED.txt   # exit 0: BUILT pins all of WANTED's

``scripts/bootstrap.sh`` runs it before every command and rebuilds ``.venv`` from the lock
when it fails; ``tests/conftest.py`` and ``selfex_marl``'s provenance use :func:`drift` too.
"""

from __future__ import annotations

import re
import sys
from importlib import metadata
from pathlib import Path

TOOLING = {"pip", "setuptools", "wheel", "selfex-marl"}
"""Installed but never locked: the installer itself and this project (installed editable)."""

_PIN = re.compile(r"^([A-Za-z0-9][A-Za-z0-9._-]*)==([^\s;\\]+)")


def normalise(name: str) -> str:
    """A distribution name as PEP 503 compares them."""
    return re.sub(r"[-_.]+", "-", name).lower()


def pins(lock: str | Path) -> dict[str, str]:
    """``{name: version}`` of every ``name==version`` line of a pip-compile lock file."""
    found = {}
    for line in Path(lock).read_text().splitlines():
        match = _PIN.match(line.strip())
        if match:
            found[normalise(match.group(1))] = match.group(2)
    return found


def installed() -> dict[str, str]:
    """``{name: version}`` of every distribution the running interpreter sees."""
    return {normalise(d.metadata["Name"]): d.version for d in metadata.distributions() if d.metadata["Name"]}


def drift(lock: str | Path, exact: bool = True) -> list[str]:
    """One line per difference between what is installed and ``lock``: a version that differs,
    a locked package missing, and (``exact``) a package installed that the lock does not name."""
    wanted, have = pins(lock), installed()
    lines = [f"{name} {have[name]} (lock: {version})" for name, version in sorted(wanted.items())
             if name in have and have[name] != version]
    lines += [f"{name} missing (lock: {version})" for name, version in sorted(wanted.items()) if name not in have]
    if exact:
        lines += [f"{name} {version} (not in the lock)" for name, version in sorted(have.items())
                  if name not in wanted and name not in TOOLING]
    return lines


def covers(built: str | Path, wanted: str | Path) -> bool:
    """True if a venv built from lock ``built`` holds every pin of lock ``wanted`` (test.txt covers run.txt)."""
    have = pins(built)
    return all(have.get(name) == version for name, version in pins(wanted).items())


if __name__ == "__main__":
    if len(sys.argv) == 4 and sys.argv[2] == "--covers":
        sys.exit(0 if covers(sys.argv[1], sys.argv[3]) else 1)
    differences = drift(sys.argv[1], exact="--allow-extra" not in sys.argv[2:])
    for line in differences:
        print(line)
    sys.exit(1 if differences else 0)
