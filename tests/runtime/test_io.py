"""Outputs never destroy what is at their path: devices, FIFOs, symlinks, modes; strict JSON; locks."""

from __future__ import annotations

import json
import math
import os
import stat
import subprocess
import sys
import threading

import numpy as np
import pytest

from selfex_marl.runtime.io import (
    dumps,
    ensure_writable,
    exclusive_lock,
    open_output,
    write_json,
    write_text,
    writes_in_place,
)


def test_a_fifo_is_written_in_place_not_replaced(tmp_path):
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    received: list[bytes] = []
    reader = threading.Thread(target=lambda: received.append(fifo.read_bytes()), daemon=True)
    reader.start()
    ensure_writable(fifo, "--json")  # neither blocks nor ends the reader
    write_json(fifo, {"a": 1})
    reader.join(timeout=10)
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode)  # still a FIFO, not a regular 0600 file
    assert json.loads(b"".join(received)) == {"a": 1}


def test_dev_null_and_dev_stdout_are_written_in_place():
    assert writes_in_place("/dev/null") and writes_in_place("/dev/stdout") and writes_in_place("/proc/self/fd/1")
    before = os.stat("/dev/null")
    write_text("/dev/null", "discarded")  # as root, a replace would have turned it into a regular file
    after = os.stat("/dev/null")
    assert stat.S_ISCHR(after.st_mode) and after.st_ino == before.st_ino


def test_dev_stdout_reaches_the_callers_pipe_and_a_redirected_file_keeps_its_inode(tmp_path):
    code = "from selfex_marl.runtime.io import write_json; write_json('/dev/stdout', {'x': [1, 2]})"
    piped = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert json.loads(piped.stdout) == {"x": [1, 2]}
    target = tmp_path / "out.json"
    target.write_text("kept\n")
    inode = target.stat().st_ino
    with open(target, "a") as handle:  # `selfex ... --json /dev/stdout >> out.json`
        subprocess.run([sys.executable, "-c", code], stdout=handle, check=True)
    assert target.stat().st_ino == inode
    assert target.read_text().startswith("kept\n{")


def test_a_symlink_is_followed_and_its_target_replaced(tmp_path):
    target = tmp_path / "real.json"
    target.write_text("old")
    link = tmp_path / "link.json"
    link.symlink_to(target)
    write_json(link, [1])
    assert link.is_symlink() and os.readlink(link) == str(target)
    assert json.loads(target.read_text()) == [1]
    dangling = tmp_path / "dangling.json"
    dangling.symlink_to(tmp_path / "new.json")
    write_text(dangling, "made")
    assert dangling.is_symlink() and (tmp_path / "new.json").read_text() == "made"


def test_new_files_get_the_umask_and_a_replaced_file_keeps_its_mode(tmp_path):
    old = os.umask(0o027)
    try:
        write_text(tmp_path / "new.txt", "x")
        assert stat.S_IMODE((tmp_path / "new.txt").stat().st_mode) == 0o640  # not mkstemp's 0600
    finally:
        os.umask(old)
    kept = tmp_path / "kept.txt"
    kept.write_text("x")
    kept.chmod(0o604)
    write_text(kept, "y")
    assert stat.S_IMODE(kept.stat().st_mode) == 0o604 and kept.read_text() == "y"


def test_an_error_mid_write_leaves_the_old_file_and_no_temporary(tmp_path):
    path = tmp_path / "a.json"
    path.write_text("old")
    with pytest.raises(RuntimeError), open_output(path) as handle:
        handle.write("half")
        raise RuntimeError("disk full")
    assert path.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json"]


def test_an_empty_path_is_refused():
    with pytest.raises(FileNotFoundError, match="empty"):
        ensure_writable("", "--json")


def test_json_is_strict_null_for_undefined_values(tmp_path):
    values = {"nan": math.nan, "inf": -math.inf, "np": np.float64("nan"), "ok": np.float32(0.5),
              "n": np.int64(3), "nested": [1.0, (math.nan,)]}
    text = dumps(values)
    assert "NaN" not in text and "Infinity" not in text
    assert json.loads(text, parse_constant=pytest.fail) == {
        "nan": None, "inf": None, "np": None, "ok": 0.5, "n": 3, "nested": [1.0, [None]]}
    write_json(tmp_path / "s.json", {"x": math.nan})
    assert json.loads((tmp_path / "s.json").read_text()) == {"x": None}


def test_a_second_holder_of_a_lock_is_refused_with_the_first_ones_pid(tmp_path):
    lock = tmp_path / ".lock"
    code = ("import sys, time; from selfex_marl.runtime.io import exclusive_lock\n"
            "with exclusive_lock(sys.argv[1], 'x'):\n    print('held', flush=True); time.sleep(60)")
    holder = subprocess.Popen([sys.executable, "-c", code, str(lock)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline() == "held\n"
        with pytest.raises(BlockingIOError, match=f"--out 'r' is in use by another process \\(pid {holder.pid}\\)"):
            with exclusive_lock(lock, "--out 'r'"):
                pass
    finally:
        holder.kill()
        holder.wait()
    with exclusive_lock(lock, "--out 'r'"):  # the kernel dropped the dead holder's lock
        assert lock.read_text() == f"{os.getpid()}\n"
