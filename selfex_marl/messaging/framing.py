"""Length-prefixed frames: messages over a byte stream such as a TCP socket.

A frame is a 4-byte big-endian payload length followed by the payload,
:meth:`~selfex_marl.messaging.messages.Stimulation.to_bytes` of one message.

Where the stream stands after :func:`read_frame` raises:

* A bad payload of a valid declared length (malformed JSON, unknown type, a wrong
  field): the whole frame was consumed, so the stream is at the next frame boundary and
  the reader may go on reading.
* An oversized declared length: the body was not read, so the stream is inside a
  frame; close the connection.
* A truncated frame: the stream has ended.
* A timeout (:class:`FrameTimeout`): part of a frame may have been consumed; close the
  connection.
"""

from __future__ import annotations

import asyncio
import struct

from selfex_marl.messaging.errors import MessageError
from selfex_marl.messaging.messages import SELFEX_MESSAGES, Message
from selfex_marl.messaging.schema import MessageSet

HEADER = struct.Struct(">I")
"""A frame's header: the payload's length, 4 bytes big-endian."""
DEFAULT_MAX_SIZE = 1 << 20
"""Largest payload :func:`read_frame` accepts by default, in bytes (1 MiB)."""


class FrameError(MessageError):
    """A frame that is oversized, truncated, or does not hold a valid message."""


class FrameTimeout(FrameError, TimeoutError):
    """No complete frame arrived within the read timeout."""


def encode_payload(payload: bytes) -> bytes:
    """Returns ``payload`` as one frame: its 4-byte big-endian length, then the bytes.

    Raises:
        FrameError: the payload does not fit a 4-byte length.
    """
    if len(payload) > 0xFFFFFFFF:
        raise FrameError(f"a {len(payload)}-byte payload does not fit a 4-byte length")
    return HEADER.pack(len(payload)) + payload


def encode_frame(message: Message) -> bytes:
    """Returns ``message`` as one frame (:func:`encode_payload` of its bytes)."""
    return encode_payload(message.to_bytes())


async def write_frame(writer: asyncio.StreamWriter, message: Message) -> None:
    """Writes ``message`` as one frame and waits until the writer drained."""
    writer.write(encode_frame(message))
    await writer.drain()


async def read_frame(
    reader: asyncio.StreamReader, *, max_size: int = DEFAULT_MAX_SIZE, timeout: float | None,
    messages: MessageSet = SELFEX_MESSAGES,
) -> Message | None:
    """Reads one frame and decodes its message.

    Args:
        reader: the stream to read from.
        max_size: largest accepted payload in bytes; a larger declared length is refused
            before any of the body is read.
        timeout: seconds allowed for the whole frame, or ``None`` to wait without limit.
        messages: the message types a payload may hold.

    Returns:
        The message, or ``None`` when the stream ended cleanly at a frame boundary.

    Raises:
        FrameError: oversized declared length, truncated frame, or a payload that is
            not a valid message (see the module docstring for where the stream stands).
        FrameTimeout: the frame was not complete within ``timeout``.
    """
    try:
        async with asyncio.timeout(timeout):
            try:
                header = await reader.readexactly(HEADER.size)
            except asyncio.IncompleteReadError as exc:
                if not exc.partial:
                    return None
                raise FrameError(
                    f"truncated frame: the stream ended after {len(exc.partial)} of "
                    f"{HEADER.size} header bytes"
                ) from None
            (length,) = HEADER.unpack(header)
            if length > max_size:
                raise FrameError(f"frame declares {length} bytes, more than max_size={max_size}; body not read")
            try:
                payload = await reader.readexactly(length)
            except asyncio.IncompleteReadError as exc:
                raise FrameError(
                    f"truncated frame: the stream ended after {len(exc.partial)} of {length} payload bytes"
                ) from None
    except TimeoutError:
        raise FrameTimeout(f"no complete frame within {timeout:g} s") from None
    try:
        return messages.from_bytes(payload)
    except MessageError as exc:
        raise FrameError(f"bad {length}-byte frame: {exc}") from None
