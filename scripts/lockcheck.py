"""Compares the running interpreter's installed distributions with a lock file (stdlib only).

    python scripts/lockcheck.py requirements/test.txt      # exit 0: as locked; 1: prints what differs
    python scripts/lockcheck.py LOCK.txt --allow-extra    # packages the lock does not name are fine
    python scripts/lockcheck.py BUILT.txt --covers WANTED.txt --project .   # and BUILT pins all of WANTED's,
                                                          # and the package is this checkout's

``scripts/bootstrap.sh`` runs it before every command and rebuilds ``.venv`` from the lock
when it fails; ``tests/conftest.py`` and ``selfex_marl``'s provenance use :func:`drift` too.
"""

from __future__ import annotations

import argparse
import importlib.util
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


def main(argv: list[str]) -> int:
    """Prints every reason the running interpreter is not as ``LOCK`` built it; 1 if there is one."""
    parser = argparse.ArgumentParser(description="Compares what is installed with a lock file.")
    parser.add_argument("lock", type=Path, help="the lock the environment was built from")
    parser.add_argument("--covers", type=Path, metavar="WANTED", help="also require LOCK to hold every pin of WANTED")
    parser.add_argument("--allow-extra", action="store_true", help="packages the lock does not name are fine")
    parser.add_argument("--project", type=Path, metavar="DIR",
                        help="also require selfex_marl to be imported from DIR (the checkout, installed editable)")
    args = parser.parse_args(argv)
    reasons = drift(args.lock, exact=not args.allow_extra)
    if args.covers is not None and not covers(args.lock, args.covers):
        reasons.append(f"{args.lock.name} does not hold every pin of {args.covers.name}")
    if args.project is not None:
        spec = importlib.util.find_spec("selfex_marl")
        origin = Path(spec.origin).resolve() if spec and spec.origin else None
        if origin is None or not origin.is_relative_to(args.project.resolve()):
            reasons.append(f"selfex_marl is not installed from {args.project} (found: {origin})")
    for line in reasons:
        print(line)
    return 1 if reasons else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
