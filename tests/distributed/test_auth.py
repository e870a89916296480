"""The run's secret: handed over on stdin only, and proofs that change with every field they cover."""

from __future__ import annotations

import io
import subprocess

import pytest

from selfex_marl.distributed import auth
from selfex_marl.distributed.process_pool import agent_command

SECRET = bytes(range(32))


def test_proofs_depend_on_the_secret_and_on_every_field():
    fields = ("n1", "b1", "unit_3", 1234, "10.0.0.3", 40000)
    base = auth.hello_proof(SECRET, *fields)
    others = [auth.hello_proof(bytes(32), *fields)]
    for i, other in enumerate(("n2", "b2", "unit_2", 1235, "10.0.0.4", 40001)):
        others.append(auth.hello_proof(SECRET, *fields[:i], other, *fields[i + 1:]))
    others += [auth.peer_proof(SECRET, "n1", "b1", "unit_3", "1234"), auth.challenge_proof(SECRET, "n1", "b1"),
               auth.challenge_proof(SECRET, "n1", "b2"), auth.challenge_proof(SECRET, "n2", "b1")]
    assert len({base, *others}) == 1 + len(others) and len(base) == 64
    assert auth.peer_proof(SECRET, "n", "", "unit_0", "unit_1") != auth.peer_proof(SECRET, "n", "", "unit_1", "unit_0")
    assert auth.matches(base, auth.hello_proof(SECRET, *fields)) and not auth.matches(base, others[0])
    assert auth.new_secret() != auth.new_secret() and len(auth.new_secret()) == auth.SECRET_BYTES
    assert auth.new_nonce() != auth.new_nonce()


def test_the_secret_travels_as_one_line_and_anything_else_is_refused():
    stream = io.BytesIO()
    stream.close = lambda: None  # keep it readable after write_secret closes it
    auth.write_secret(stream, SECRET)
    assert auth.read_secret(io.BytesIO(stream.getvalue())) == SECRET
    for bad in (b"", b"\n", b"zz" * 32 + b"\n", SECRET.hex()[:-2].encode() + b"\n"):
        with pytest.raises(ValueError, match="no run secret on standard input"):
            auth.read_secret(io.BytesIO(bad))


def test_an_agent_process_without_the_secret_exits_2_naming_it(tmp_path):
    command = agent_command("unit_0", env_port=9, controller="selfex", connect_timeout=1.0, idle_timeout=1.0,
                            max_frame=1 << 16)
    assert "--secret" not in " ".join(command) and SECRET.hex() not in " ".join(command)
    result = subprocess.run(command, stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and "unit_0: no run secret on standard input" in result.stderr


def test_a_secret_file_is_made_private_and_one_others_may_read_is_refused(tmp_path):
    path = tmp_path / "run.secret"
    secret = auth.create_secret_file(path)
    assert (path.stat().st_mode & 0o777) == 0o600 and auth.read_secret_file(path) == secret
    with pytest.raises(FileExistsError):
        auth.create_secret_file(path)  # never overwritten
    path.chmod(0o640)
    with pytest.raises(ValueError, match=rf"secret file '{path}' has mode 0640: others may read it; chmod 600"):
        auth.read_secret_file(path)
    with pytest.raises(ValueError, match=r"secret file '.*missing' cannot be read: No such file"):
        auth.read_secret_file(tmp_path / "missing")
    short = tmp_path / "short"
    short.write_text("abcd\n")
    short.chmod(0o600)
    with pytest.raises(ValueError, match="holds no secret"):
        auth.read_secret_file(short)
