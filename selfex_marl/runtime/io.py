"""Small file helpers: fail early on unwritable paths, write outputs without destroying anything.

A regular file is replaced atomically (a temporary file beside it, then a rename), so a
reader never sees half an output and an interrupted write leaves the old file whole. A
symlink is followed and its target replaced. Anything else, a device such as
``/dev/null``, a FIFO, a path under ``/dev`` or ``/proc``, is written in place: replacing
it would destroy the device node. ``/dev/stdout`` (and ``/dev/stderr``, ``/dev/fd/N``) is
written through the descriptor the process already has, so a shell's ``>>`` keeps appending.
New files get the user's umask, as ``open`` would give them; a replaced file keeps its mode.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import math
import os
import stat
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import IO, Any

import numpy as np

from selfex_marl.provenance import provenance

PACKAGE_ROOT = Path(__file__).resolve().parent.parent
_IN_PLACE_ROOTS = ("dev", "proc")
_STANDARD_STREAMS = {"/dev/stdin": 0, "/dev/stdout": 1, "/dev/stderr": 2}


def writes_in_place(path: str | os.PathLike) -> bool:
    """True if ``path`` must be written in place rather than replaced: an existing file that is
    not a regular file (device, FIFO, socket), or a path under ``/dev`` or ``/proc``."""
    parts = Path(os.path.abspath(path)).parts
    if len(parts) > 1 and parts[1] in _IN_PLACE_ROOTS:
        return True
    try:
        return not stat.S_ISREG(os.stat(path).st_mode)
    except OSError:  # missing, or a parent is not a folder: a new regular file (or an error later)
        return False


def _inherited_descriptor(path: str | os.PathLike) -> int | None:
    """The descriptor ``/dev/stdout``, ``/dev/stderr``, ``/dev/fd/N`` or ``/proc/self/fd/N`` names, else None.

    Such a path is written through a copy of that descriptor: reopening it would truncate
    a file the shell opened for appending (``>>``) and lose its position.
    """
    text = os.path.abspath(path)
    if text in _STANDARD_STREAMS:
        return _STANDARD_STREAMS[text]
    for prefix in ("/dev/fd/", "/proc/self/fd/"):
        if text.startswith(prefix) and text[len(prefix):].isdigit():
            return int(text[len(prefix):])
    return None


def _umask() -> int:
    mask = os.umask(0o022)  # there is no read-only query; set and restore at once
    os.umask(mask)
    return mask


def ensure_writable(path: str | os.PathLike, what: str = "output") -> Path:
    """Checks, before any work is done, that ``path`` can be written.

    Creates missing parent folders; leaves an existing file as it was. Atomic writes
    need a temporary file beside the target (a symlink's target), so that is checked too.

    Raises:
        OSError: naming the path and why it cannot be written.
    """
    target = Path(path)
    if str(path) == "":
        raise FileNotFoundError(f"{what} path is empty")
    if target.is_dir():
        raise IsADirectoryError(f"{what} path {str(target)!r} is a directory")
    if writes_in_place(target):  # not opened: opening a FIFO would block, and closing it end its reader
        if not os.access(target, os.W_OK):
            raise PermissionError(f"{what} path {str(target)!r} cannot be written: permission denied")
        return target
    real = Path(os.path.realpath(target))
    existed = real.exists()
    try:
        real.parent.mkdir(parents=True, exist_ok=True)
        with open(real, "a"):
            pass
        probe = tempfile.NamedTemporaryFile(dir=real.parent, prefix=f".{real.name}.", delete=True)
        probe.close()
    except OSError as exc:
        raise OSError(f"{what} path {str(target)!r} cannot be written: {exc.strerror or exc}") from None
    finally:
        if not existed and real.exists() and real.stat().st_size == 0:
            real.unlink()
    return target


@contextlib.contextmanager
def open_output(path: str | os.PathLike, mode: str = "w") -> Iterator[IO[Any]]:
    """Opens ``path`` to write a whole output (``mode`` ``"w"`` or ``"wb"``), as the module says.

    A regular or new file is written to a temporary file beside it (a symlink's target)
    and renamed over it when the block ends without an error; on an error the temporary
    file is removed and the old file left untouched. Devices, FIFOs and ``/dev/stdout``
    are opened and written directly.
    """
    if writes_in_place(path):
        descriptor = _inherited_descriptor(path)
        with open(path, mode) if descriptor is None else os.fdopen(os.dup(descriptor), mode) as handle:
            yield handle
        return
    target = Path(os.path.realpath(path))
    try:
        permissions = stat.S_IMODE(os.stat(target).st_mode)
    except FileNotFoundError:
        permissions = 0o666 & ~_umask()
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, mode) as handle:
            yield handle
        os.chmod(tmp, permissions)
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Writes ``data`` to ``path`` through :func:`open_output`: a reader sees the old file or the
    new one, never a part; an error leaves no temporary file behind."""
    with open_output(path, "wb") as handle:
        handle.write(data)


def write_text(path: str | os.PathLike, text: str) -> None:
    """Writes ``text`` (UTF-8) to ``path`` (:func:`write_bytes`)."""
    write_bytes(path, text.encode())


def strict_json(obj: Any) -> Any:
    """``obj`` with every NaN or infinite float (numpy's too) replaced by ``None``, so that the
    JSON written is strict (``NaN`` is not JSON, and most parsers other than Python's refuse it)."""
    if isinstance(obj, dict):
        return {key: strict_json(value) for key, value in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [strict_json(value) for value in obj]
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


def dumps(obj: Any, **kwargs: Any) -> str:
    """``json.dumps`` of :func:`strict_json` ``(obj)``: strict JSON, ``null`` where a value is undefined."""
    return json.dumps(strict_json(obj), allow_nan=False, **kwargs)


def write_json(path: str | os.PathLike, obj: object) -> None:
    """Writes ``obj`` as indented, strict JSON (:func:`dumps`) through :func:`open_output`."""
    write_text(path, dumps(obj, indent=2) + "\n")


def write_result(path: str | os.PathLike, result: dict[str, Any], *configs: Any) -> None:
    """:func:`write_json` of a command's ``result`` with a ``"provenance"`` entry: what made it
    (:func:`selfex_marl.provenance.provenance` of ``configs``)."""
    write_json(path, {**result, "provenance": provenance(*configs)})


def sidecar(path: str | os.PathLike) -> Path:
    """Where the provenance of a file that cannot hold it (a CSV) goes: ``NAME.provenance.json`` beside it."""
    path = Path(path)
    return path.with_name(f"{path.stem}.provenance.json")


def write_with_sidecar(path: str | os.PathLike, text: str, *configs: Any) -> None:
    """:func:`write_text` of ``text``, and its provenance in :func:`sidecar` ``(path)``."""
    write_text(path, text)
    write_json(sidecar(path), {"file": Path(path).name, "provenance": provenance(*configs)})


@contextlib.contextmanager
def exclusive_lock(path: str | os.PathLike, what: str, wait: bool = False) -> Iterator[None]:
    """Holds an exclusive ``flock`` on ``path`` (created if missing) for the block.

    The kernel drops the lock when the process ends, however it ends, so a crash leaves
    nothing stale behind. The holder writes its pid into the file (a lock file of its own).

    Args:
        what: names the resource in the error, e.g. ``"--out 'results'"``.
        wait: block until the lock is free instead of refusing.

    Raises:
        BlockingIOError: another process holds it (``wait`` False), naming ``what`` and its pid.
    """
    with open(path, "a+") as handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
        except BlockingIOError:
            handle.seek(0)
            holder = handle.read().strip() or "unknown"
            raise BlockingIOError(f"{what} is in use by another process (pid {holder}); "
                                  "wait for it to finish or choose another") from None
        try:
            handle.seek(0)
            handle.truncate()
            handle.write(f"{os.getpid()}\n")
            handle.flush()
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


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
