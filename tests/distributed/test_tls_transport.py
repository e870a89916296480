"""``tls_transport``: the TLS connections of the tcp transport, on an ssl.SSLSocket of their own.

Both ends over 127.0.0.1, with a certificate made by ``tls_config`` (so ``openssl``).
"""

from __future__ import annotations

import asyncio
import shutil
import socket
import ssl

import pytest

from selfex_marl.distributed.tls import tls_config
from selfex_marl.distributed.tls_transport import TlsServer, TlsTransport, connect, listen

pytestmark = pytest.mark.skipif(shutil.which("openssl") is None, reason="making the certificate needs openssl")
HOST = "127.0.0.1"


@pytest.fixture(scope="module")
def tls():
    return tls_config(HOST)


class Recorder(asyncio.Protocol):
    """Keeps what arrives; echoes it back when ``echo``."""

    def __init__(self, echo: bool = False) -> None:
        self.echo, self.data, self.eof = echo, bytearray(), False
        self.made: asyncio.Future = asyncio.get_running_loop().create_future()
        self.lost: asyncio.Future = asyncio.get_running_loop().create_future()

    def connection_made(self, transport):
        self.transport = transport
        self.made.set_result(transport)

    def data_received(self, data):
        self.data += data
        if self.echo:
            self.transport.write(data)

    def eof_received(self):
        self.eof = True

    def connection_lost(self, exc):
        self.lost.set_result(exc)


async def pair(tls, client_protocol=Recorder, echo=True):
    """A listener, one client connected to it over TLS, and the server side's protocol."""
    served: list[Recorder] = []

    def serve():
        served.append(Recorder(echo))
        return served[-1]

    server = await listen(serve, HOST, 0, tls.server, 5.0)
    port = server.sockets[0].getsockname()[1]
    transport, client = await connect(client_protocol, HOST, port, tls.client, 5.0)
    async with asyncio.timeout(5):
        while not served:
            await asyncio.sleep(0.01)
    await served[0].made
    return server, transport, client, served[0]


async def until(predicate, seconds=5.0):
    async with asyncio.timeout(seconds):
        while not predicate():
            await asyncio.sleep(0.005)


def test_frames_of_every_size_arrive_whole_and_in_order_and_the_buffer_drains(tls):
    """Small frames one by one, then 4 MiB in one write (more than the socket takes: it waits
    in the transport's buffer, the first record retried as it was); echoed back intact."""
    async def main():
        server, transport, client, _ = await pair(tls)
        assert isinstance(transport, TlsTransport) and isinstance(server, TlsServer)
        assert transport.get_extra_info("peername") == (HOST, server.sockets[0].getsockname()[1])
        assert transport.get_extra_info("ssl_object").version() in ("TLSv1.2", "TLSv1.3")
        sent = b"".join(bytes([i]) * (i + 1) for i in range(200))
        for i in range(200):
            transport.write(bytes([i]) * (i + 1))
        big = bytes(range(256)) * (16 * 1024)
        transport.write(big)
        assert transport.get_write_buffer_size() > 0
        await until(lambda: len(client.data) == len(sent) + len(big), 20)
        assert bytes(client.data) == sent + big and transport.get_write_buffer_size() == 0
        transport.close()
        server.close()
        assert await client.lost is None

    asyncio.run(main())


def test_close_says_close_notify_after_what_was_written_and_abort_does_not_wait(tls):
    async def main():
        server, transport, client, served = await pair(tls, echo=False)
        transport.write(b"last words" * 10_000)
        transport.close()
        assert transport.is_closing()
        transport.write(b"after the close")  # dropped, as asyncio's transports do
        assert await served.lost is None and served.eof
        assert bytes(served.data) == b"last words" * 10_000
        assert await client.lost is None
        server.close()

        server, transport, client, served = await pair(tls, echo=False)
        transport.abort()
        assert await client.lost is None
        assert await served.lost is None  # the bare end of the stream reads as an end, not an error
        server.close()

    asyncio.run(main())


def test_a_plaintext_client_and_a_silent_one_are_closed_and_the_listener_serves_the_next(tls):
    async def main():
        served: list[Recorder] = []
        server = await listen(lambda: served.append(Recorder()) or served[-1], HOST, 0, tls.server, 0.3)
        port = server.sockets[0].getsockname()[1]
        loop = asyncio.get_running_loop()

        def plaintext() -> bytes:
            with socket.create_connection((HOST, port), timeout=5) as sock:
                sock.sendall(b"\x00\x00\x00\x05hello")
                try:
                    return sock.recv(1024) + sock.recv(1024)
                except ConnectionResetError:
                    return b""

        reply = await loop.run_in_executor(None, plaintext)
        assert not reply or reply[0] == 0x15  # nothing, or a TLS alert record

        def silent() -> bytes:  # connects, never starts the handshake: closed at handshake_timeout
            with socket.create_connection((HOST, port), timeout=5) as sock:
                return sock.recv(1024)

        assert await loop.run_in_executor(None, silent) == b""
        transport, client = await connect(Recorder, HOST, port, tls.client, 5.0)
        await until(lambda: len(served) == 1)  # only the TLS client got a protocol
        transport.close()
        server.close()

    asyncio.run(main())


def test_a_certificate_the_authority_does_not_vouch_for_is_refused(tls):
    other = tls_config(HOST)  # another certificate, made apart
    checking = ssl.create_default_context()
    checking.load_verify_locations(cadata=ssl.DER_cert_to_PEM_cert(_der(other)))

    async def main():
        server = await listen(Recorder, HOST, 0, tls.server, 5.0)
        port = server.sockets[0].getsockname()[1]
        with pytest.raises(ssl.SSLCertVerificationError):
            await connect(Recorder, HOST, port, checking, 5.0)
        server.close()

    asyncio.run(main())


def test_connecting_to_a_closed_port_is_refused_and_close_ends_handshakes_in_flight(tls):
    async def main():
        probe = socket.socket()
        probe.bind((HOST, 0))
        port = probe.getsockname()[1]
        probe.close()
        with pytest.raises(ConnectionRefusedError):
            await connect(Recorder, HOST, port, tls.client, 5.0)

        server = await listen(Recorder, HOST, 0, tls.server, 60.0)
        port = server.sockets[0].getsockname()[1]
        loop = asyncio.get_running_loop()
        def handshake_never_started() -> bytes:
            with socket.create_connection((HOST, port), timeout=5) as sock:
                return sock.recv(1)

        waiting = loop.run_in_executor(None, handshake_never_started)
        await until(lambda: server._handshakes)
        server.close()
        assert await waiting == b"" and not server.sockets
        await until(lambda: not server._handshakes)

        server = await listen(Recorder, HOST, 0, tls.server, 60.0)
        with socket.create_connection((HOST, server.sockets[0].getsockname()[1]), timeout=5) as sock:
            server._accept_ready()  # accepted, its handshake task made but not yet run...
            server.close()  # ...and cancelled: the socket is closed all the same
            await until(lambda: not server._handshakes)
            assert sock.recv(1) == b""

    asyncio.run(main())


def test_a_protocol_that_raises_ends_its_connection_and_is_reported(tls):
    class Raising(Recorder):
        def data_received(self, data):
            raise RuntimeError("a bug in the protocol")

    async def main():
        reported = []
        asyncio.get_running_loop().set_exception_handler(lambda loop, context: reported.append(context))
        server, transport, client, served = await pair(tls, Raising)
        transport.write(b"ping")  # echoed: the client's protocol raises on it
        assert isinstance(await client.lost, RuntimeError)
        assert [str(r["exception"]) for r in reported] == ["a bug in the protocol"]
        assert await served.lost is None
        server.close()

    asyncio.run(main())


def test_without_a_context_the_connections_are_asyncios_plain_ones():
    async def main():
        server = await listen(Recorder, HOST, 0, None, 5.0)
        assert isinstance(server, asyncio.Server)
        transport, client = await connect(Recorder, HOST, server.sockets[0].getsockname()[1], None, 5.0)
        assert not isinstance(transport, TlsTransport) and transport.get_extra_info("ssl_object") is None
        transport.close()
        server.close()

    asyncio.run(main())


def _der(config) -> bytes:
    """The certificate a ``tls_config`` presents (read back from a connection to it)."""
    async def main():
        server = await listen(Recorder, HOST, 0, config.server, 5.0)
        transport, _ = await connect(Recorder, HOST, server.sockets[0].getsockname()[1], config.client, 5.0)
        der = transport.get_extra_info("ssl_object").getpeercert(binary_form=True)
        transport.close()
        server.close()
        return der

    return asyncio.run(main())
