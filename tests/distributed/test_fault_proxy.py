"""The fault proxy of the host tests does what it says: latency, bandwidth, partitions, half-open, drops."""

from __future__ import annotations

import socket
import socketserver
import threading
import time

import pytest

from tests.distributed.fault_proxy import FaultProxy


class Echo(socketserver.BaseRequestHandler):
    def handle(self) -> None:
        while data := self.request.recv(65536):
            self.request.sendall(data)


@pytest.fixture
def echo():
    server = socketserver.ThreadingTCPServer(("127.0.0.1", 0), Echo)
    server.daemon_threads = True
    threading.Thread(target=server.serve_forever, daemon=True).start()
    yield server.server_address
    server.shutdown()
    server.server_close()


def receive(sock: socket.socket, size: int, timeout: float) -> bytes:
    sock.settimeout(timeout)
    data = b""
    while len(data) < size:
        chunk = sock.recv(size - len(data))
        if not chunk:
            break
        data += chunk
    return data


def test_latency_with_jitter_delays_each_way_and_keeps_the_order(echo):
    with FaultProxy(("127.0.0.1", 0), echo, latency=0.05, jitter=0.02) as proxy:
        with socket.create_connection(proxy.address) as sock:
            start = time.monotonic()
            for i in range(20):
                sock.sendall(bytes([i]) * 10)
            assert receive(sock, 200, 5.0) == b"".join(bytes([i]) * 10 for i in range(20))
            elapsed = time.monotonic() - start
    assert 0.1 <= elapsed < 0.1 + 2 * 0.02 + 1.0  # two trips of 50 ms, each at most 20 ms more (and the machine's lag)


def test_bandwidth_is_limited(echo):
    with FaultProxy(("127.0.0.1", 0), echo, bandwidth=1e6) as proxy, socket.create_connection(proxy.address) as sock:
        start = time.monotonic()
        sock.sendall(bytes(200_000))
        assert len(receive(sock, 200_000, 10.0)) == 200_000
        assert time.monotonic() - start >= 0.19  # 200 kB at 1 MB/s (the two ways overlap, as a pipe)


def test_a_partition_holds_the_bytes_until_it_heals(echo):
    with FaultProxy(("127.0.0.1", 0), echo) as proxy, socket.create_connection(proxy.address) as sock:
        sock.sendall(b"before")
        assert receive(sock, 6, 2.0) == b"before"
        proxy.partition()
        time.sleep(0.05)
        sock.sendall(b"during")
        with pytest.raises(TimeoutError):
            receive(sock, 6, 0.3)
        proxy.heal()
        assert receive(sock, 6, 2.0) == b"during"


def test_a_half_open_connection_takes_bytes_and_never_answers_nor_closes(echo):
    with FaultProxy(("127.0.0.1", 0), echo) as proxy, socket.create_connection(proxy.address) as sock:
        proxy.half_open()
        time.sleep(0.05)
        sock.sendall(b"hello?")
        with pytest.raises(TimeoutError):  # no answer, and no end of stream either
            sock.settimeout(0.5)
            sock.recv(16)


def test_dropped_connections_are_reset_and_new_ones_still_get_through(echo):
    with FaultProxy(("127.0.0.1", 0), echo) as proxy:
        with socket.create_connection(proxy.address) as sock:
            sock.sendall(b"x")
            assert receive(sock, 1, 2.0) == b"x"
            proxy.drop()
            sock.settimeout(2.0)
            try:
                assert sock.recv(16) == b""
            except ConnectionResetError:
                pass
        with socket.create_connection(proxy.address) as sock:
            sock.sendall(b"y")
            assert receive(sock, 1, 2.0) == b"y"
        assert proxy.connections == 2
