"""Length-prefixed frames: payloads over a byte stream such as a TCP socket.

A frame is a 4-byte big-endian payload length followed by the payload (on a neighbour
link, :meth:`~selfex_marl.messaging.messages.Stimulation.to_bytes` of one message).
:func:`encode_payload` writes one; a :class:`FrameDecoder` reads them back from the
bytes as they arrive, in pieces of any size. The decoder is pure (no I/O, no clock):
:class:`~selfex_marl.distributed.connection.FrameConnection` feeds it what the socket
reads, and decoding each payload is the caller's business.
"""

from __future__ import annotations

import struct

from selfex_marl.messaging.messages import MessageError

HEADER = struct.Struct(">I")
"""A frame's header: the payload's length, 4 bytes big-endian."""
DEFAULT_MAX_SIZE = 1 << 20
"""Largest payload a :class:`FrameDecoder` accepts by default, in bytes (1 MiB)."""


class FrameError(MessageError):
    """A frame that is oversized, or a payload that does not hold a valid message or envelope."""


def encode_payload(payload: bytes) -> bytes:
    """Returns ``payload`` as one frame: its 4-byte big-endian length, then the bytes.

    Raises:
        FrameError: the payload does not fit a 4-byte length.
    """
    if len(payload) > 0xFFFFFFFF:
        raise FrameError(f"a {len(payload)}-byte payload does not fit a 4-byte length")
    return HEADER.pack(len(payload)) + payload


class FrameDecoder:
    """Splits a byte stream into frame payloads.

    Args:
        max_size: largest accepted payload in bytes; a larger declared length is refused
            before any of its body is read.
    """

    def __init__(self, max_size: int = DEFAULT_MAX_SIZE) -> None:
        self.max_size = max_size
        self.error: str | None = None
        """Why the stream can no longer be read (an oversized frame), or None."""
        self._buffer = bytearray()

    def feed(self, data: bytes) -> list[bytes]:
        """Adds ``data``; returns the payloads of the frames it completed, in order.

        A frame that declares more than ``max_size`` bytes stops the decoder: the payloads
        before it are returned, :attr:`error` says why, and later calls return nothing
        (the stream is inside a frame, for good).
        """
        if self.error is not None:
            return []
        buffer = self._buffer
        buffer += data
        payloads: list[bytes] = []
        start = 0
        while len(buffer) - start >= HEADER.size:
            (length,) = HEADER.unpack_from(buffer, start)
            if length > self.max_size:
                self.error = f"frame declares {length} bytes, more than max_size={self.max_size}; body not read"
                break
            end = start + HEADER.size + length
            if len(buffer) < end:
                break
            payloads.append(bytes(buffer[start + HEADER.size:end]))
            start = end
        del buffer[:start]
        return payloads

    @property
    def pending(self) -> int:
        """Bytes of an incomplete frame held back: more than 0 when the stream ends means truncated."""
        return len(self._buffer)
