"""The tcp transport's TLS connections, read and written by OpenSSL straight on the socket.

asyncio's own TLS (``loop.create_connection(ssl=...)``, ``loop.create_server(ssl=...)``)
passes every record through ``SSLProtocol``, a pure-Python layer that copies the bytes
between the socket transport and two memory BIOs around a C ``SSLObject``. The links of a
run carry small frames one at a time (a process wakes for each), and that layer was about
half of what TLS cost them (``docs/distributed.md``, *Cost*). Here the socket
itself is an ``ssl.SSLSocket``, non-blocking, watched by the event loop's selector: a
readable socket costs one ``recv`` (OpenSSL reads and decrypts the record in C) and a
frame one ``send``.

:func:`connect` and :func:`listen` open a connection and a listener, over TLS when given a
context and with asyncio's plain transports when not, so that the callers have one path
for both; each connection's protocol is an ordinary ``asyncio.Protocol``. The TLS handshake
is bounded by ``handshake_timeout``; one that fails (a plaintext client at a TLS port, a
certificate refused) closes that socket, and, as in asyncio, a listener says nothing of it.
"""

from __future__ import annotations

import asyncio
import collections
import functools
import socket
import ssl
from collections.abc import Callable
from typing import Any

READ_SIZE = 256 * 1024
"""The most bytes one ``recv`` asks for."""

ProtocolFactory = Callable[[], asyncio.Protocol]


class TlsTransport(asyncio.Transport):
    """An ``asyncio.Transport`` over a connected, handshaken, non-blocking ``ssl.SSLSocket``.

    The protocol gets ``connection_made`` at once, ``data_received`` with the plaintext,
    ``eof_received`` when the peer closes, and ``connection_lost`` exactly once.
    ``get_extra_info`` knows ``peername``, ``sockname``, ``socket`` and ``ssl_object``.
    """

    def __init__(self, loop: asyncio.AbstractEventLoop, sock: ssl.SSLSocket, protocol: asyncio.Protocol) -> None:
        super().__init__({"peername": _address(sock.getpeername), "sockname": _address(sock.getsockname),
                          "socket": sock, "ssl_object": sock})
        self._loop, self._sock, self._protocol = loop, sock, protocol
        self._fd = sock.fileno()
        self._unsent: collections.deque[bytes] = collections.deque()  # the first is retried as it is
        self._unsent_size = 0
        self._closing = False  # close() or abort() called, or the connection was lost
        self._lost = False  # connection_lost is scheduled
        protocol.connection_made(self)
        if not self._closing:
            loop.add_reader(self._fd, self._read_ready)

    # ----- asyncio.Transport ------------------------------------------------------------

    def is_closing(self) -> bool:
        return self._closing

    def get_protocol(self) -> asyncio.BaseProtocol:
        return self._protocol

    def get_write_buffer_size(self) -> int:
        return self._unsent_size

    def write(self, data: bytes | bytearray | memoryview) -> None:
        if self._closing or not data:
            return
        data = bytes(data)
        if not self._unsent:
            try:
                self._sock.send(data)  # all of it, or an SSLWant* error (no partial writes)
                return
            except (ssl.SSLWantWriteError, ssl.SSLWantReadError):
                self._loop.add_writer(self._fd, self._write_ready)
            except OSError as exc:
                self._lose(exc)
                return
        self._unsent.append(data)
        self._unsent_size += len(data)

    def close(self) -> None:
        """Stops reading; once what was written is sent, says close_notify and closes."""
        if self._closing:
            return
        self._closing = True
        self._loop.remove_reader(self._fd)
        if not self._unsent:
            self._shut(None)

    def abort(self) -> None:
        """Closes at once; what was not sent is dropped."""
        self._lose(None)

    # ----- internals --------------------------------------------------------------------

    def _read_ready(self) -> None:
        while True:
            try:
                data = self._sock.recv(READ_SIZE)
            except (ssl.SSLWantReadError, ssl.SSLWantWriteError):
                return  # the record is not whole yet (a write it needs goes with the next send)
            except OSError as exc:
                self._lose(exc)
                return
            if not data:  # the peer closed (close_notify, or the bare end of the stream)
                self._loop.remove_reader(self._fd)
                self._protocol.eof_received()
                self.close()
                return
            try:
                self._protocol.data_received(data)
            except Exception as exc:  # as asyncio's transports: reported, and the connection ended
                self._loop.call_exception_handler({"message": "protocol.data_received() failed", "exception": exc,
                                                   "transport": self, "protocol": self._protocol})
                self._lose(exc)
                return
            if self._closing or not self._sock.pending():
                return  # what is left in the socket wakes the selector again

    def _write_ready(self) -> None:
        while self._unsent:
            head = self._unsent[0]
            try:
                self._sock.send(head)
            except (ssl.SSLWantWriteError, ssl.SSLWantReadError):
                return
            except OSError as exc:
                self._lose(exc)
                return
            self._unsent.popleft()
            self._unsent_size -= len(head)
        self._loop.remove_writer(self._fd)
        if self._closing:
            self._shut(None)

    def _shut(self, exc: Exception | None) -> None:
        """Sends close_notify (as far as the socket takes it now) and ends the connection."""
        try:
            self._sock.unwrap()
        except (OSError, ValueError):  # the peer's close_notify not read yet (WantRead), or gone
            pass
        self._lose(exc)

    def _lose(self, exc: Exception | None) -> None:
        if self._lost:
            return
        self._closing = self._lost = True
        self._loop.remove_reader(self._fd)
        self._loop.remove_writer(self._fd)
        self._unsent.clear()
        self._unsent_size = 0
        self._loop.call_soon(self._connection_lost, exc)

    def _connection_lost(self, exc: Exception | None) -> None:
        try:
            self._protocol.connection_lost(exc)
        finally:
            self._sock.close()


class TlsServer:
    """A listening socket whose connections are handed, once their TLS handshake is done,
    each to a new protocol (the ``sockets`` and ``close`` of an ``asyncio.Server``)."""

    def __init__(self, sock: socket.socket, factory: ProtocolFactory, context: ssl.SSLContext,
                 handshake_timeout: float) -> None:
        self.sockets = [sock]
        self._loop = asyncio.get_running_loop()
        self._factory, self._context, self._handshake_timeout = factory, context, handshake_timeout
        self._handshakes: set[asyncio.Task[None]] = set()
        self._loop.add_reader(sock.fileno(), self._accept_ready)

    def close(self) -> None:
        """Stops accepting; connections still in their handshake are closed, the others stay."""
        if not self.sockets:
            return
        sock, self.sockets = self.sockets[0], []
        self._loop.remove_reader(sock.fileno())
        sock.close()
        for task in list(self._handshakes):
            task.cancel()

    def _accept_ready(self) -> None:
        while self.sockets:
            try:
                conn, _ = self.sockets[0].accept()
            except (BlockingIOError, InterruptedError, ConnectionAbortedError):
                return
            except OSError:  # out of file descriptors, say: the caller's timeouts tell
                return
            try:
                _tune(conn)
                tls = self._context.wrap_socket(conn, server_side=True, do_handshake_on_connect=False)
            except OSError:  # the client already gone
                conn.close()
                continue
            task = self._loop.create_task(_handshake(tls, self._handshake_timeout))
            self._handshakes.add(task)
            task.add_done_callback(functools.partial(self._handshaken, tls))

    def _handshaken(self, tls: ssl.SSLSocket, task: asyncio.Task[None]) -> None:
        """The handshake's end: a connection, or (refused, timed out, the listener closed) a closed socket."""
        self._handshakes.discard(task)
        if task.cancelled() or task.exception() is not None:
            tls.close()  # a task cancelled before it ran never saw the socket: closed here in every case
        else:
            TlsTransport(self._loop, tls, self._factory())


async def connect(factory: ProtocolFactory, host: str, port: int, context: ssl.SSLContext | None,
                  handshake_timeout: float) -> tuple[asyncio.Transport, Any]:
    """A connection to ``host:port`` and its protocol, over TLS when ``context`` is given
    (the server's name checked against ``host`` where the context checks names).

    Raises:
        OSError: as ``loop.create_connection`` (refused, unreachable; ``ssl.SSLError``
            and ``ssl.SSLCertVerificationError`` from the handshake).
        TimeoutError: the handshake took longer than ``handshake_timeout``.
    """
    loop = asyncio.get_running_loop()
    if context is None:
        return await loop.create_connection(factory, host, port)
    sock = await _connected_socket(loop, host, port)
    try:
        tls = context.wrap_socket(sock, server_hostname=host, do_handshake_on_connect=False)
    except BaseException:
        sock.close()
        raise
    try:
        await _handshake(tls, handshake_timeout)
    except BaseException:
        tls.close()
        raise
    protocol = factory()
    return TlsTransport(loop, tls, protocol), protocol


async def listen(factory: ProtocolFactory, host: str, port: int, context: ssl.SSLContext | None,
                 handshake_timeout: float) -> asyncio.Server | TlsServer:
    """A listener on ``host:port`` (port 0: any free one; over TLS when ``context`` is
    given, on the first address ``host`` resolves to), handing each connection to ``factory()``."""
    loop = asyncio.get_running_loop()
    if context is None:
        return await loop.create_server(factory, host, port)
    family, kind, proto, _, address = (await loop.getaddrinfo(host, port, type=socket.SOCK_STREAM,
                                                              flags=socket.AI_PASSIVE))[0]
    sock = socket.socket(family, kind, proto)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        if family == socket.AF_INET6:
            sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_V6ONLY, 1)
        sock.bind(address)
        sock.listen(100)
        sock.setblocking(False)
        return TlsServer(sock, factory, context, handshake_timeout)
    except BaseException:
        sock.close()
        raise


async def _connected_socket(loop: asyncio.AbstractEventLoop, host: str, port: int) -> socket.socket:
    """A non-blocking TCP socket connected to ``host:port`` (each address it resolves to, in turn)."""
    errors: list[OSError] = []
    for family, kind, proto, _, address in await loop.getaddrinfo(host, port, type=socket.SOCK_STREAM):
        sock = socket.socket(family, kind, proto)
        try:
            sock.setblocking(False)
            await loop.sock_connect(sock, address)
        except OSError as exc:
            sock.close()
            errors.append(exc)
            continue
        except BaseException:
            sock.close()
            raise
        _tune(sock)
        return sock
    raise errors[0]  # the first address's reason (getaddrinfo gives at least one or raises)


async def _handshake(sock: ssl.SSLSocket, timeout: float) -> None:
    loop = asyncio.get_running_loop()
    async with asyncio.timeout(timeout):
        while True:
            try:
                sock.do_handshake()
                return
            except ssl.SSLWantReadError:
                await _ready(loop, sock.fileno(), loop.add_reader, loop.remove_reader)
            except ssl.SSLWantWriteError:
                await _ready(loop, sock.fileno(), loop.add_writer, loop.remove_writer)


async def _ready(loop: asyncio.AbstractEventLoop, fd: int, watch: Callable[..., None],
                 unwatch: Callable[[int], Any]) -> None:
    """Waits until the selector reports ``fd`` ready (``watch`` is ``add_reader`` or ``add_writer``)."""
    ready = loop.create_future()
    watch(fd, lambda: ready.done() or ready.set_result(None))
    try:
        await ready
    finally:
        unwatch(fd)


def _tune(sock: socket.socket) -> None:
    """Non-blocking, and no Nagle delay: asyncio's own settings for a TCP transport."""
    sock.setblocking(False)
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)


def _address(method: Callable[[], Any]) -> Any:
    try:
        return method()
    except OSError:
        return None
