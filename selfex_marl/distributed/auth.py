"""Who may join a tcp run: a per-run secret and the proofs made with it.

The environment draws a secret for each run (:func:`new_secret`) and writes it to each agent
process's standard input, the one channel no other process can read: it is not on the
command line (``/proc/PID/cmdline`` is world-readable) nor in the environment. A process
proves it belongs to the run by a keyed hash (HMAC-SHA256) of what it claims:
:func:`hello_proof` in its ``Hello`` to the environment (agent id, pid, listening port),
:func:`peer_proof` in its ``PeerHello`` to a neighbour (caller and callee). Without the
secret no proof can be made; each proof names one agent at one place, and each slot
(an agent's Hello, a neighbour's link) is taken once per run, so a copied proof gains
nothing. docs/distributed.md states the threat model.
"""

from __future__ import annotations

import hashlib
import hmac
import secrets
from typing import BinaryIO

SECRET_BYTES = 32


def new_secret() -> bytes:
    """A fresh random secret for one run."""
    return secrets.token_bytes(SECRET_BYTES)


def _proof(secret: bytes, *parts: object) -> str:
    return hmac.new(secret, b"\0".join(str(p).encode() for p in parts), hashlib.sha256).hexdigest()


def hello_proof(secret: bytes, agent: str, pid: int, port: int) -> str:
    """The proof an agent process sends in its ``Hello``."""
    return _proof(secret, "hello", agent, pid, port)


def peer_proof(secret: bytes, caller: str, callee: str) -> str:
    """The proof ``caller`` sends in its ``PeerHello`` when it dials ``callee``."""
    return _proof(secret, "peer", caller, callee)


def matches(expected: str, given: str) -> bool:
    """Compares two proofs in constant time."""
    return hmac.compare_digest(expected.encode(), given.encode())


def write_secret(stream: BinaryIO, secret: bytes) -> None:
    """Hands ``secret`` to a child over its standard input (one hex line), then closes it."""
    try:
        stream.write(secret.hex().encode() + b"\n")
    finally:
        stream.close()


def read_secret(stream: BinaryIO) -> bytes:
    """Reads the secret :func:`write_secret` sent.

    Raises:
        ValueError: the stream did not hold one (the process was not started by a run).
    """
    line = stream.readline(4 * SECRET_BYTES).strip()
    try:
        secret = bytes.fromhex(line.decode("ascii"))
    except (UnicodeDecodeError, ValueError):
        secret = b""
    if len(secret) != SECRET_BYTES:
        raise ValueError("no run secret on standard input (an agent process is started by its environment)")
    return secret
