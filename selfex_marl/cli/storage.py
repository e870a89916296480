"""The optuna storage of ``calibrate`` and ``search``: one way to open it, check it and lock a study.

Both commands open ``--storage`` with :func:`open_storage` (a bad URL, a file that is not a
database or a database of another shape is refused naming the URL) and run a study only
while holding :func:`study_lock`: a second process on the same study is refused at once,
and the holder may treat the study's running trials as its own leftovers (a process that
held the lock and died, however, left them).
"""

from __future__ import annotations

import contextlib
import os
import re
from collections.abc import Iterator
from pathlib import Path

import optuna
from sqlalchemy.exc import SQLAlchemyError

from selfex_marl.runtime.io import ensure_writable, exclusive_lock

_OPEN_ERRORS = (SQLAlchemyError, optuna.exceptions.StorageInternalError, ImportError, ValueError, TypeError,
                KeyError)


def sqlite_path(url: str) -> Path | None:
    """Returns the file of an ``sqlite:///`` URL (``None`` for other storages or memory)."""
    prefix = "sqlite:///"
    if not url.startswith(prefix):
        return None
    path = url[len(prefix):].split("?", 1)[0]
    if not path or path == ":memory:":
        return None
    return Path(path)


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def open_storage(url: str, must_hold: str | None = None) -> optuna.storages.BaseStorage:
    """Opens the optuna storage at ``url`` (creating an ``sqlite:///`` file if missing).

    Two processes opening a new sqlite file at once would both create its tables (one
    fails with "table studies already exists"), so the opening holds a lock file beside
    it (``.NAME.lock``). The storage's studies are read once, so a database whose tables
    are not optuna's is refused here rather than in the middle of a run.

    Args:
        must_hold: a study name the storage must already hold (``calibrate --trials 0``
            reports one); a new file is then not created.

    Raises:
        ValueError: the URL cannot be parsed or opened, the file is not a database or not
            optuna's, or it holds no study ``must_hold``; the message names the URL.
        OSError: the sqlite file cannot be written.
    """
    database = sqlite_path(url)
    if must_hold is not None and database is not None and not database.exists():
        raise ValueError(f"--storage {url!r}: no such file, so no study {must_hold!r} to report")
    if database is not None:
        ensure_writable(database, "--storage")
    try:
        if database is None:
            storage = optuna.storages.RDBStorage(url)
        else:
            with exclusive_lock(database.parent / f".{database.name}.lock", f"--storage {url!r}", wait=True):
                storage = optuna.storages.RDBStorage(url)
        names = {s.study_name for s in storage.get_all_studies()}
    except _OPEN_ERRORS as exc:
        raise ValueError(f"--storage {url!r} cannot be opened: {_first_line(exc)}") from None
    if must_hold is not None and must_hold not in names:
        raise ValueError(f"--storage {url!r} holds no study {must_hold!r} to report (--trials 0 adds none)")
    return storage


@contextlib.contextmanager
def study_lock(url: str, study_name: str) -> Iterator[None]:
    """Holds study ``study_name`` of ``url`` for this process (a lock file beside an sqlite file).

    A server database (``postgresql://`` ...) has no file to lock: one process per study
    is then the user's to keep.

    Raises:
        BlockingIOError: another live process holds the study, naming it and its pid.
    """
    database = sqlite_path(url)
    if database is None:
        yield
        return
    safe = re.sub(r"[^A-Za-z0-9_.-]", "_", study_name)
    lock = Path(os.path.realpath(database)).parent / f".{database.name}.{safe}.lock"
    with exclusive_lock(lock, f"study {study_name!r} in --storage {url!r}"):
        yield

