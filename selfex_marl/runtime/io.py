"""Small file helpers: fail early on unwritable paths, write atomically."""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from collections.abc import Sequence
from pathlib import Path

PACKAGE_ROOT = Path(__file__).resolve().parent.parent


def ensure_writable(path: str | os.PathLike, what: str = "output") -> Path:
    """Checks, before any work is done, that ``path`` can be written.

    Creates missing parent folders; leaves an existing file as it was. Atomic writes
    need a temporary file beside the target, so that is checked too.

    Raises:
        OSError: naming the path and why it cannot be written.
    """
    target = Path(path)
    if target.is_dir():
        raise IsADirectoryError(f"{what} path {str(target)!r} is a directory")
    existed = target.exists()
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        with open(target, "a"):
            pass
        probe = tempfile.NamedTemporaryFile(dir=target.parent, prefix=f".{target.name}.", delete=True)
        probe.close()
    except OSError as exc:
        raise OSError(f"{what} path {str(target)!r} cannot be written: {exc.strerror or exc}") from None
    finally:
        if not existed and target.exists() and target.stat().st_size == 0:
            target.unlink()
    return target


def write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Writes ``data`` atomically: a temporary file beside the target, then a rename.

    A reader sees the old file or the new one, never a part; an error leaves no temporary
    file behind.
    """
    target = Path(path)
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_text(path: str | os.PathLike, text: str) -> None:
    """Writes ``text`` (UTF-8) atomically (:func:`write_bytes`)."""
    write_bytes(path, text.encode())


def write_json(path: str | os.PathLike, obj: object) -> None:
    """Writes ``obj`` as indented JSON, atomically."""
    write_text(path, json.dumps(obj, indent=2) + "\n")


def code_digest(paths: Sequence[str], root: Path = PACKAGE_ROOT) -> str:
    """A digest of the package sources at ``paths`` (files or folders, relative to the package).

    Part of every cache key, so that editing the code a result came from invalidates it.
    """
    digest = hashlib.sha256()
    for entry in paths:
        path = root / entry
        for source in sorted(path.rglob("*.py")) if path.is_dir() else [path]:
            digest.update(str(source.relative_to(root)).encode() + b"\0" + source.read_bytes() + b"\0")
    return digest.hexdigest()[:16]
