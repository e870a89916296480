"""The one frame decoder: a byte stream in any pieces -> the payloads, with hand-made bytes."""

from __future__ import annotations

import random

import pytest

from selfex_marl.messaging import FrameDecoder, FrameError, Stimulation, encode_payload, message_from_bytes


def test_a_frame_is_a_big_endian_length_then_the_payload():
    assert encode_payload(b"abc") == b"\x00\x00\x00\x03abc"
    assert encode_payload(b"") == b"\x00\x00\x00\x00"


def test_frames_split_or_joined_arbitrarily_come_out_whole_and_in_order():
    payloads = [b"", b"x", bytes(range(256)) * 3, b"last"]
    stream = b"".join(encode_payload(p) for p in payloads)
    rng = random.Random(4)
    for _ in range(50):
        decoder, got, at = FrameDecoder(), [], 0
        while at < len(stream):
            step = rng.randint(1, 40)
            got += decoder.feed(stream[at:at + step])
            at += step
        assert got == payloads and decoder.pending == 0 and decoder.error is None


def test_an_incomplete_frame_is_held_back_and_counted():
    decoder = FrameDecoder()
    assert decoder.feed(b"\x00\x00\x00\x05ab") == []
    assert decoder.pending == 6  # a stream ending now ends inside a frame: truncated
    assert decoder.feed(b"cde\x00\x00") == [b"abcde"]
    assert decoder.pending == 2


def test_an_oversized_frame_stops_the_decoder_after_the_frames_before_it():
    decoder = FrameDecoder(max_size=4)
    assert decoder.feed(b"\x00\x00\x00\x02ok" + b"\x00\x00\x00\x05" + b"never") == [b"ok"]
    assert decoder.error == "frame declares 5 bytes, more than max_size=4; body not read"
    assert decoder.feed(b"\x00\x00\x00\x01z") == []  # inside a frame for good


def test_the_default_limit_refuses_a_declared_4_gib_before_reading_it():
    decoder = FrameDecoder()
    assert decoder.feed(b"\xff\xff\xff\xff") == []
    assert "4294967295 bytes, more than max_size=1048576" in decoder.error


def test_a_message_survives_a_frame():
    message = Stimulation("unit_0", "unit_1", 3, "signal", antibody=2, delta=0.25, antibody_count=50)
    (payload,) = FrameDecoder().feed(encode_payload(message.to_bytes()))
    assert message_from_bytes(payload) == message


def test_a_payload_too_long_for_the_header_is_refused():
    class Huge(bytes):
        def __len__(self):
            return 1 << 32

    with pytest.raises(FrameError, match="does not fit a 4-byte length"):
        encode_payload(Huge())


def test_a_frame_of_exactly_max_size_is_read_one_byte_more_is_refused():
    assert FrameDecoder(max_size=4).feed(encode_payload(b"abcd")) == [b"abcd"]
    decoder = FrameDecoder(max_size=4)
    assert decoder.feed(encode_payload(b"abcde")) == [] and "declares 5 bytes, more than max_size=4" in decoder.error


class _Sized:
    """Stands for a payload of ``size`` bytes without holding them (4 GiB would not fit a test)."""

    def __init__(self, size: int) -> None:
        self.size = size

    def __len__(self) -> int:
        return self.size

    def __radd__(self, header: bytes) -> bytes:
        return header


def test_the_longest_payload_a_4_byte_length_holds_is_framed_one_more_byte_is_refused():
    assert encode_payload(_Sized(0xFFFFFFFF)) == b"\xff\xff\xff\xff"  # type: ignore[arg-type]
    with pytest.raises(FrameError, match="a 4294967296-byte payload does not fit a 4-byte length"):
        encode_payload(_Sized(1 << 32))  # type: ignore[arg-type]
