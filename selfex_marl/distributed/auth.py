"""Who may join a tcp run: a secret, a challenge on every connection, and the proofs made with them.

The secret (32 random bytes) reaches each process on a channel no other process reads:
a spawned agent's standard input (:func:`write_secret`, :func:`read_secret`), or, for the
units that join from other hosts, a file only its owner may read
(:func:`read_secret_file`, :func:`create_secret_file`); never a command line
(``/proc/PID/cmdline`` is world-readable) nor an environment variable.

Every accepted connection (the environment's, a unit's neighbour listener) begins with a
``Challenge``: a fresh random nonce and :func:`challenge_proof` of it and of the
listener's TLS certificate (its *binding*, :func:`~selfex_marl.distributed.tls.binding`;
empty in plaintext). The caller checks that proof against the certificate it saw, then
answers with :func:`hello_proof` (to the environment) or :func:`peer_proof` (to a
neighbour) over the same nonce and binding and what it claims. So without the secret no
proof can be made, a proof is good for one connection only (a replayed handshake meets a
new nonce), and a proof made through a relay that terminates TLS names the relay's
certificate, not the listener's. docs/distributed.md states the threat model.
"""

from __future__ import annotations

import hashlib
import hmac
import os
import secrets
import stat
from pathlib import Path
from typing import BinaryIO

SECRET_BYTES = 32
NONCE_BYTES = 16


def new_secret() -> bytes:
    """A fresh random secret for one run."""
    return secrets.token_bytes(SECRET_BYTES)


def new_nonce() -> str:
    """A fresh random nonce, hex, for one connection's ``Challenge``."""
    return secrets.token_hex(NONCE_BYTES)


def _proof(secret: bytes, *parts: object) -> str:
    return hmac.new(secret, b"\0".join(str(p).encode() for p in parts), hashlib.sha256).hexdigest()


def challenge_proof(secret: bytes, nonce: str, binding: str) -> str:
    """The proof a listener sends with its ``Challenge``: it holds the secret and this certificate."""
    return _proof(secret, "challenge", nonce, binding)


def hello_proof(secret: bytes, nonce: str, binding: str, agent: str, pid: int, host: str, port: int) -> str:
    """The proof an agent sends in its ``Hello`` to the environment."""
    return _proof(secret, "hello", nonce, binding, agent, pid, host, port)


def peer_proof(secret: bytes, nonce: str, binding: str, caller: str, callee: str) -> str:
    """The proof ``caller`` sends in its ``PeerHello`` when it dials ``callee``."""
    return _proof(secret, "peer", nonce, binding, caller, callee)


def matches(expected: str, given: str) -> bool:
    """Compares two proofs in constant time."""
    return hmac.compare_digest(expected.encode(), given.encode())


def write_secret(stream: BinaryIO, secret: bytes) -> None:
    """Hands ``secret`` to a child over its standard input (one hex line), then closes it."""
    try:
        stream.write(secret.hex().encode() + b"\n")
    finally:
        stream.close()


def _parse(line: bytes) -> bytes:
    try:
        secret = bytes.fromhex(line.strip().decode("ascii"))
    except (UnicodeDecodeError, ValueError):
        return b""
    return secret if len(secret) == SECRET_BYTES else b""


def read_secret(stream: BinaryIO) -> bytes:
    """Reads the secret :func:`write_secret` sent.

    Raises:
        ValueError: the stream did not hold one (the process was not started by a run).
    """
    secret = _parse(stream.readline(4 * SECRET_BYTES))
    if not secret:
        raise ValueError("no run secret on standard input (an agent process is started by its environment)")
    return secret


def read_secret_file(path: Path) -> bytes:
    """Reads a secret file (one hex line of 32 bytes), refusing one that others may read.

    Raises:
        ValueError: the file is missing or unreadable, readable or writable by its group
            or others (the message names the file and its mode), or holds no secret.
    """
    try:
        with open(path, "rb") as stream:
            mode = stat.S_IMODE(os.fstat(stream.fileno()).st_mode)
            if mode & 0o077:
                raise ValueError(f"secret file {str(path)!r} has mode {mode:04o}: others may read it; "
                                 f"chmod 600 {path}")
            secret = _parse(stream.read(4 * SECRET_BYTES))
    except OSError as exc:
        raise ValueError(f"secret file {str(path)!r} cannot be read: {exc.strerror or exc}") from None
    if not secret:
        raise ValueError(f"secret file {str(path)!r} holds no secret (one line of {2 * SECRET_BYTES} hex digits)")
    return secret


def create_secret_file(path: Path) -> bytes:
    """Writes a new secret to ``path``, a file that did not exist, readable by its owner only (0600).

    Raises:
        FileExistsError: ``path`` exists (it is never overwritten).
    """
    secret = new_secret()
    descriptor = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(descriptor, "wb") as stream:
        stream.write(secret.hex().encode() + b"\n")
    return secret
