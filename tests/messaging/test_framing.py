"""Frames over byte streams: exact round trips, and bad input refused without harm."""

from __future__ import annotations

import asyncio
import struct
import time

import pytest

from selfex_marl.messaging import (
    FrameError,
    FrameTimeout,
    Stimulation,
    Suppression,
    encode_frame,
    read_frame,
    write_frame,
)

MESSAGES = [
    Stimulation("unit_0", "unit_1", 0, "signal", antibody=3, delta=1 / 3, antibody_count=2**40, reset=True),
    Suppression("unit_1", "unit_0", 0, "signal", delta=1e-300),
    Stimulation("unit_0", "unit_1", 0, "amounts", amounts=()),
    Suppression("unit_0", "unit_1", 0, "amounts", amounts=tuple(i / 3 for i in range(2000))),
]


def raw_frame(payload: bytes) -> bytes:
    return struct.pack(">I", len(payload)) + payload


def test_frame_layout():
    message = MESSAGES[0]
    frame = encode_frame(message)
    assert frame[:4] == len(message.to_bytes()).to_bytes(4, "big")
    assert frame[4:] == message.to_bytes()


def test_round_trip_over_a_tcp_connection():
    async def main():
        ends = []

        async def echo(reader, writer):
            while (message := await read_frame(reader, timeout=2.0)) is not None:
                await write_frame(writer, message)
            ends.append("clean eof")
            writer.close()

        server = await asyncio.start_server(echo, "127.0.0.1", 0)
        port = server.sockets[0].getsockname()[1]
        async with server:
            reader, writer = await asyncio.open_connection("127.0.0.1", port)
            for message in MESSAGES:
                await write_frame(writer, message)
            echoed = [await read_frame(reader, timeout=2.0) for _ in MESSAGES]
            writer.write_eof()
            assert await read_frame(reader, timeout=2.0) is None
            writer.close()
            await writer.wait_closed()
        assert ends == ["clean eof"]
        return echoed

    echoed = asyncio.run(main())
    assert echoed == MESSAGES
    assert [type(m) for m in echoed] == [type(m) for m in MESSAGES]


def _with_type_code(code: int) -> bytes:
    wire = bytearray(MESSAGES[0].to_bytes())
    wire[3] = code  # after the magic and the version
    return bytes(wire)


BAD_PAYLOADS = {
    "malformed": b'{"type": "Stimulation", "sender":',
    "not a message": b"\xff\xfe\xfd",
    "unknown type": _with_type_code(42),
    "truncated body": MESSAGES[0].to_bytes()[:-3],
    "empty": b"",
    "trailing bytes": MESSAGES[0].to_bytes() + b"\x00" * 200_000,
}


def test_a_server_reads_on_after_bad_frames_of_valid_length():
    """After a FrameError on a complete frame the stream is at the next frame boundary."""

    async def main():
        seen = []

        async def handler(reader, writer):
            for _ in range(len(BAD_PAYLOADS) + 3):  # bounded: a reader stuck on an error must not hang
                try:
                    message = await read_frame(reader, timeout=2.0)
                except FrameError as exc:
                    seen.append(exc)
                    continue
                seen.append(message)
                if message is None:
                    break
            writer.close()

        server = await asyncio.start_server(handler, "127.0.0.1", 0)
        port = server.sockets[0].getsockname()[1]
        async with server:
            reader, writer = await asyncio.open_connection("127.0.0.1", port)
            await write_frame(writer, MESSAGES[0])
            for payload in BAD_PAYLOADS.values():
                writer.write(raw_frame(payload))
            await write_frame(writer, MESSAGES[3])
            await writer.drain()
            writer.write_eof()
            assert await reader.read() == b""  # the server closed after a clean eof
            writer.close()
            await writer.wait_closed()
        return seen

    seen = asyncio.run(main())
    assert seen[0] == MESSAGES[0] and seen[-2:] == [MESSAGES[3], None]
    errors = dict(zip(BAD_PAYLOADS, seen[1:-2], strict=True))
    assert all(type(e) is FrameError for e in errors.values())
    assert "malformed" in str(errors["malformed"])
    assert "unknown message type code 42" in str(errors["unknown type"])
    assert "announces" in str(errors["truncated body"]) and "announces" in str(errors["trailing bytes"])


def _reader(*chunks: bytes, eof: bool) -> asyncio.StreamReader:
    reader = asyncio.StreamReader()
    for chunk in chunks:
        reader.feed_data(chunk)
    if eof:
        reader.feed_eof()
    return reader


def test_an_oversized_frame_is_refused_before_its_body_is_read():
    async def main():
        body = b"0123456789"
        reader = _reader(struct.pack(">I", 101) + body, eof=False)
        start = time.monotonic()
        with pytest.raises(FrameError, match="101 bytes, more than max_size=100"):
            await read_frame(reader, max_size=100, timeout=5.0)
        assert time.monotonic() - start < 1.0  # did not wait for the 101 bytes
        assert await reader.read(len(body)) == body  # the body is still unread
        at_limit = raw_frame(MESSAGES[0].to_bytes())
        limit = len(MESSAGES[0].to_bytes())
        assert await read_frame(_reader(at_limit, eof=True), max_size=limit, timeout=1.0) == MESSAGES[0]

    asyncio.run(main())


def test_the_default_limit_refuses_a_declared_4_gib():
    async def main():
        with pytest.raises(FrameError, match="max_size=1048576"):
            await read_frame(_reader(b"\xff\xff\xff\xff", eof=False), timeout=1.0)

    asyncio.run(main())


@pytest.mark.parametrize(
    ("data", "words"),
    [
        (b"\x00\x00", "2 of 4 header bytes"),
        (raw_frame(MESSAGES[2].to_bytes())[:-1], f"{len(MESSAGES[2].to_bytes()) - 1} of {len(MESSAGES[2].to_bytes())}"),
        (struct.pack(">I", 10), "0 of 10 payload"),
    ],
    ids=["header", "payload", "no payload"],
)
def test_a_truncated_frame_is_refused(data, words):
    async def main():
        with pytest.raises(FrameError, match="truncated") as info:
            await read_frame(_reader(data, eof=True), timeout=1.0)
        assert words in str(info.value)

    asyncio.run(main())


def test_a_clean_eof_at_a_frame_boundary_returns_none():
    async def main():
        reader = _reader(encode_frame(MESSAGES[1]), eof=True)
        assert await read_frame(reader, timeout=1.0) == MESSAGES[1]
        assert await read_frame(reader, timeout=1.0) is None
        assert await read_frame(_reader(eof=True), timeout=1.0) is None

    asyncio.run(main())


@pytest.mark.parametrize(
    "data", [b"", struct.pack(">I", 50), struct.pack(">I", 50) + b"{}"], ids=["idle", "header", "part"]
)
def test_a_slow_frame_times_out(data):
    async def main():
        start = time.monotonic()
        with pytest.raises(FrameTimeout, match="0.1 s") as info:
            await read_frame(_reader(data, eof=False), timeout=0.1)
        assert 0.05 <= time.monotonic() - start < 1.0
        assert isinstance(info.value, FrameError) and isinstance(info.value, TimeoutError)

    asyncio.run(main())


def test_frames_split_or_joined_arbitrarily_are_read_whole():
    async def main():
        stream = b"".join(encode_frame(m) for m in MESSAGES)
        reader = asyncio.StreamReader()

        async def trickle():
            for i in range(0, len(stream), 7):
                reader.feed_data(stream[i : i + 7])
                await asyncio.sleep(0)
            reader.feed_eof()

        feeding = asyncio.create_task(trickle())
        got = [await read_frame(reader, timeout=5.0) for _ in MESSAGES]
        assert await read_frame(reader, timeout=5.0) is None
        await feeding
        return got

    assert asyncio.run(main()) == MESSAGES
