"""The run's secret: handed over on stdin only, and proofs that change with every field they cover."""

from __future__ import annotations

import io
import subprocess

import pytest

from selfex_marl.distributed import auth
from selfex_marl.distributed.process_pool import agent_command

SECRET = bytes(range(32))


def test_proofs_depend_on_the_secret_and_on_every_field():
    base = auth.hello_proof(SECRET, "unit_3", 1234, 40000)
    others = [auth.hello_proof(bytes(32), "unit_3", 1234, 40000), auth.hello_proof(SECRET, "unit_2", 1234, 40000),
              auth.hello_proof(SECRET, "unit_3", 1235, 40000), auth.hello_proof(SECRET, "unit_3", 1234, 40001),
              auth.peer_proof(SECRET, "unit_3", "1234")]
    assert len({base, *others}) == 6 and len(base) == 64
    assert auth.peer_proof(SECRET, "unit_0", "unit_1") != auth.peer_proof(SECRET, "unit_1", "unit_0")
    assert auth.matches(base, auth.hello_proof(SECRET, "unit_3", 1234, 40000)) and not auth.matches(base, others[0])
    assert auth.new_secret() != auth.new_secret() and len(auth.new_secret()) == auth.SECRET_BYTES


def test_the_secret_travels_as_one_line_and_anything_else_is_refused():
    stream = io.BytesIO()
    stream.close = lambda: None  # keep it readable after write_secret closes it
    auth.write_secret(stream, SECRET)
    assert auth.read_secret(io.BytesIO(stream.getvalue())) == SECRET
    for bad in (b"", b"\n", b"zz" * 32 + b"\n", SECRET.hex()[:-2].encode() + b"\n"):
        with pytest.raises(ValueError, match="no run secret on standard input"):
            auth.read_secret(io.BytesIO(bad))


def test_an_agent_process_without_the_secret_exits_2_naming_it(tmp_path):
    command = agent_command("unit_0", 0, env_port=9, agents=["unit_0", "unit_1"], controller="selfex",
                            options={"repertoires": str(tmp_path / "r.npz")}, seed=0, record=False,
                            neighbour_timeout=1.0, connect_timeout=1.0, idle_timeout=1.0, max_frame=1 << 16)
    assert "--secret" not in " ".join(command) and SECRET.hex() not in " ".join(command)
    result = subprocess.run(command, stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and "unit_0: no run secret on standard input" in result.stderr
