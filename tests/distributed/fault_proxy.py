"""A fault-injecting TCP proxy for the tests: latency with jitter, a bandwidth limit, dropped
connections, half-open connections, partitions that heal.

No maintained Python proxy on the package index does this (Toxiproxy, the usual tool, is a
Go binary); this one is small and has its own tests (``test_fault_proxy.py``). The kernel
here has no ``netem``, so it stands between the hosts in user space: a client connects to
the proxy's address, which connects on to the target, and two pumps move the bytes.

Every fault keeps TCP's promise of order: a chunk is delivered no earlier than the one
before it. A *partition* holds the bytes in both directions (as a cut link holds them in
the senders' retransmit queues) and delivers them, in order, when it heals; a
*half-open* connection is one whose other end vanished without a word: bytes are taken
and never delivered, nothing is closed. :meth:`FaultProxy.drop` resets every connection.
"""

from __future__ import annotations

import asyncio
import random
import threading
from collections.abc import Callable


class FaultProxy:
    """Forwards every connection made to ``listen`` to ``target``, with the faults set on it.

    The proxy runs its own event loop in a thread (:meth:`start`); ``in_thread`` is called
    first in that thread (the tests move it into a network namespace there). The fault
    settings may be changed at any time from any thread.

    Args:
        listen: ``(host, port)`` to accept on (port 0: any free one, see :attr:`address`).
        target: ``(host, port)`` to forward to.
        latency: seconds added to every chunk, each way.
        jitter: up to this many seconds more, drawn uniformly per chunk (order is kept).
        bandwidth: bytes per second each way (None: unlimited).
        seed: seeds the jitter.
    """

    def __init__(self, listen: tuple[str, int], target: tuple[str, int], *, latency: float = 0.0,
                 jitter: float = 0.0, bandwidth: float | None = None, seed: int = 0,
                 in_thread: Callable[[], None] = lambda: None) -> None:
        self.listen, self.target = listen, target
        self.latency, self.jitter, self.bandwidth = latency, jitter, bandwidth
        self.address: tuple[str, int] = listen
        self.connections = 0
        """Connections accepted so far."""
        self._random = random.Random(seed)
        self._in_thread = in_thread
        self._loop: asyncio.AbstractEventLoop | None = None
        self._flowing: asyncio.Event | None = None
        self._half_open = False
        self._writers: set[asyncio.StreamWriter] = set()
        self._ready = threading.Event()
        self._thread: threading.Thread | None = None
        self._stopped: asyncio.Future[None] | None = None

    # ----- life -------------------------------------------------------------------------

    def start(self) -> FaultProxy:
        """Starts the proxy's thread; returns once it listens."""
        self._thread = threading.Thread(target=self._run, daemon=True, name=f"proxy {self.listen}")
        self._thread.start()
        if not self._ready.wait(10):
            raise RuntimeError("the proxy did not start")
        return self

    def close(self) -> None:
        """Closes every connection and the listener; stops the thread."""
        if self._loop is not None and self._thread.is_alive():
            self._loop.call_soon_threadsafe(self._stopped.set_result, None)
            self._thread.join(10)

    def __enter__(self) -> FaultProxy:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _run(self) -> None:
        self._in_thread()
        asyncio.run(self._serve())

    async def _serve(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._flowing = asyncio.Event()
        self._flowing.set()
        self._stopped = self._loop.create_future()
        server = await asyncio.start_server(self._accepted, *self.listen)
        self.address = server.sockets[0].getsockname()[:2]
        self._ready.set()
        await self._stopped
        server.close()
        for writer in list(self._writers):
            writer.transport.abort()

    # ----- faults -----------------------------------------------------------------------

    def partition(self) -> None:
        """Stops delivering bytes, both ways, on every connection and on the new ones, until :meth:`heal`."""
        self._loop.call_soon_threadsafe(self._flowing.clear)

    def heal(self) -> None:
        """Delivers again, first what was held, in order."""
        self._loop.call_soon_threadsafe(self._flowing.set)

    def half_open(self) -> None:
        """From now on bytes are taken and never delivered, and nothing is closed, as if the target's host vanished."""
        self._half_open = True
        self.partition()

    def drop(self) -> None:
        """Resets every open connection (new ones are still accepted)."""
        def abort() -> None:
            for writer in list(self._writers):
                writer.transport.abort()

        self._loop.call_soon_threadsafe(abort)

    # ----- forwarding -------------------------------------------------------------------

    async def _accepted(self, client_reader: asyncio.StreamReader, client_writer: asyncio.StreamWriter) -> None:
        try:
            await self._forward(client_reader, client_writer)
        except asyncio.CancelledError:  # the proxy closes
            pass

    async def _forward(self, client_reader: asyncio.StreamReader, client_writer: asyncio.StreamWriter) -> None:
        self.connections += 1
        self._writers.add(client_writer)
        try:
            await self._flowing.wait()  # a partitioned target is not even reached
            target_reader, target_writer = await asyncio.open_connection(*self.target)
        except OSError:
            client_writer.transport.abort()
            self._writers.discard(client_writer)
            return
        self._writers.add(target_writer)
        pumps = [asyncio.ensure_future(self._pump(client_reader, target_writer, client_writer)),
                 asyncio.ensure_future(self._pump(target_reader, client_writer, target_writer))]
        try:
            await asyncio.gather(*pumps, return_exceptions=True)
        finally:
            for writer in (client_writer, target_writer):
                self._writers.discard(writer)
                writer.transport.abort()

    async def _pump(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter,
                    reader_end: asyncio.StreamWriter) -> None:
        """Moves one direction's bytes, each chunk at its due time; passes the end of stream (or a
        reset) on in its turn, so a partition holds it too."""
        queue: asyncio.Queue[tuple[float, bytes | None]] = asyncio.Queue()  # None: reset
        loop = asyncio.get_running_loop()

        async def deliver() -> None:
            while True:
                due, data = await queue.get()
                await self._flowing.wait()
                if self._half_open:
                    await asyncio.Event().wait()  # never: the peer's host is gone
                await asyncio.sleep(max(0.0, due - loop.time()))
                if data is None:
                    writer.transport.abort()
                    return
                if not data:
                    writer.write_eof()
                    return
                writer.write(data)
                await writer.drain()

        delivering = asyncio.ensure_future(deliver())
        last = 0.0
        try:
            while True:
                try:
                    data = await reader.read(65536)
                except OSError:
                    data = None
                due = max(last, loop.time() + self.latency + self._random.uniform(0.0, self.jitter))
                if self.bandwidth and data:
                    due += len(data) / self.bandwidth
                last = due
                queue.put_nowait((due, data))
                if not data:
                    break
            await delivering
        except OSError:  # the writer's end is gone: reset the reader's too
            reader_end.transport.abort()
        finally:
            delivering.cancel()
