"""Both ends of a connection's handshake, shared by the environment link and the neighbour links.

The listener greets every accepted connection with a ``Challenge`` (:func:`greeting`);
the caller dials (:func:`dial`), reads that ``Challenge`` and checks its proof against the
certificate it saw (:func:`await_challenge`), then answers with its ``Hello`` or
``PeerHello`` over the same nonce (:mod:`~selfex_marl.distributed.auth`).
"""

from __future__ import annotations

import asyncio
import ssl
from collections.abc import Callable

from selfex_marl.distributed.auth import challenge_proof, matches, new_nonce
from selfex_marl.distributed.connection import FrameConnection
from selfex_marl.distributed.tls import peer_binding
from selfex_marl.distributed.tls_transport import connect
from selfex_marl.distributed.wire import Challenge, WireError, decode_challenge, encode


class HandshakeError(ConnectionError):
    """The listener called did not prove it belongs to the run, or did not answer in time."""


class CertificateRefused(HandshakeError):
    """The listener called presented a certificate that the caller's ``--ca`` does not vouch for."""


def greeting(secret: bytes, binding: str) -> tuple[str, bytes]:
    """A fresh nonce and the ``Challenge`` frame a listener sends with it."""
    nonce = new_nonce()
    return nonce, encode(Challenge(nonce, challenge_proof(secret, nonce, binding)))


async def dial(host: str, port: int, make: Callable[[], FrameConnection], tls: ssl.SSLContext | None,
               timeout: float) -> FrameConnection:
    """Connects to ``host:port`` (over TLS when ``tls`` is given); retries a refused or reset
    connection (the listener, or the route to it, may not be up yet) until ``timeout``.

    Raises:
        TimeoutError: no connection within ``timeout``.
        CertificateRefused: the listener's certificate fails the ``--ca`` check (chain or host name).
        OSError: the address cannot be reached otherwise (unknown host, TLS refused).
    """
    async with asyncio.timeout(timeout):
        while True:
            try:
                _, connection = await connect(make, host, port, tls, timeout)
                return connection
            except ssl.SSLCertVerificationError as exc:
                raise CertificateRefused(f"{host}:{port} presented a certificate that --ca does not vouch for: "
                                         f"{exc.verify_message}") from None
            except (ConnectionError, ssl.SSLEOFError):  # refused, or reset by a proxy whose target is not up
                await asyncio.sleep(0.05)


async def await_challenge(connection: FrameConnection, secret: bytes, timeout: float, who: str) -> tuple[str, str]:
    """Reads the listener's ``Challenge`` and checks it; returns its nonce and the listener's binding.

    The frames after it are kept for the connection's next handlers.

    Raises:
        HandshakeError: ``who`` (the listener) sent no valid ``Challenge`` within ``timeout``,
            or one without proof of the run's secret for the certificate it presented.
    """
    future: asyncio.Future[bytes] = asyncio.get_running_loop().create_future()

    def on_frame(payload: bytes) -> None:
        connection.hold()
        if not future.done():
            future.set_result(payload)

    def on_end(reason: str) -> None:
        if not future.done():
            future.set_exception(HandshakeError(f"{who} closed the connection before its Challenge: {reason}"))

    connection.set_handlers(on_frame, on_end)
    try:
        async with asyncio.timeout(timeout):
            challenge = decode_challenge(await future)
    except TimeoutError:
        raise HandshakeError(f"{who} sent no Challenge within {timeout:g} s") from None
    except WireError as exc:
        raise HandshakeError(f"{who} sent a bad Challenge: {exc}") from None
    binding = peer_binding(connection.transport)
    if not matches(challenge_proof(secret, challenge.nonce, binding), challenge.proof):
        raise HandshakeError(f"{who} has no proof of this run's secret for its certificate")
    return challenge.nonce, binding
