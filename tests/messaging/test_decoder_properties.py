"""Property tests of the decoders: random or mutated bytes never crash a receiver and never decode
to a wrong message; valid input always decodes back exactly."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from selfex_marl.distributed import wire
from selfex_marl.messaging.framing import HEADER, FrameDecoder, encode_payload
from selfex_marl.messaging.messages import (
    ROUNDS,
    MessageError,
    Stimulation,
    Suppression,
    message_from_bytes,
)

EXAMPLES = 200
ids = st.text(min_size=0, max_size=12)
int64 = st.integers(-(2**63), 2**63 - 1)
finite = st.floats(allow_nan=False, allow_infinity=False)
messages = st.builds(
    lambda cls, *args: cls(*args[:4], antibody=args[4], delta=args[5], antibody_count=args[6], reset=args[7],
                           amounts=args[8]),
    st.sampled_from([Stimulation, Suppression]), ids, ids, int64, st.sampled_from(ROUNDS), int64, finite, int64,
    st.booleans(), st.lists(finite, max_size=6).map(tuple),
)


def decodes_faithfully(payload: bytes) -> None:
    """A payload is refused with a MessageError, or is exactly the bytes of the message it decodes to."""
    try:
        message = message_from_bytes(payload)
    except MessageError:
        return
    assert message.to_bytes() == payload


@settings(max_examples=EXAMPLES, deadline=None)
@given(messages)
def test_every_message_round_trips_exactly(message):
    assert message_from_bytes(message.to_bytes()) == message


@settings(max_examples=EXAMPLES, deadline=None)
@given(st.binary(max_size=120))
def test_random_bytes_are_refused_or_decoded_faithfully(payload):
    decodes_faithfully(payload)
    decodes_faithfully(b"SX\x01" + payload)  # past the magic and version, into the fields


@settings(max_examples=EXAMPLES, deadline=None)
@given(messages, st.data())
def test_mutated_messages_are_refused_or_decoded_faithfully(message, data):
    payload = bytearray(message.to_bytes())
    for _ in range(data.draw(st.integers(1, 4))):
        action = data.draw(st.sampled_from(["flip", "cut", "grow"]))
        if action == "flip" and payload:
            at = data.draw(st.integers(0, len(payload) - 1))
            payload[at] = data.draw(st.integers(0, 255))
        elif action == "cut":
            del payload[data.draw(st.integers(0, len(payload))):]
        else:
            payload += data.draw(st.binary(min_size=1, max_size=9))
    decodes_faithfully(bytes(payload))


@settings(max_examples=EXAMPLES, deadline=None)
@given(st.lists(st.binary(max_size=40), max_size=8), st.data())
def test_any_split_of_a_stream_gives_back_its_frames(payloads, data):
    stream = b"".join(encode_payload(p) for p in payloads)
    cuts = sorted(data.draw(st.lists(st.integers(0, len(stream)), max_size=6)))
    decoder = FrameDecoder(max_size=40)
    got = []
    for start, end in zip([0, *cuts], [*cuts, len(stream)]):
        got += decoder.feed(stream[start:end])
    assert got == payloads and decoder.pending == 0 and decoder.error is None


@settings(max_examples=EXAMPLES, deadline=None)
@given(st.lists(st.binary(max_size=30), max_size=6))
def test_random_streams_never_raise_and_never_exceed_max_size(chunks):
    decoder = FrameDecoder(max_size=16)
    for chunk in chunks:
        for payload in decoder.feed(chunk):
            assert len(payload) <= 16
    if decoder.error is not None:  # stopped for good, at a frame that declared too much
        assert "more than max_size=16" in decoder.error
        assert decoder.feed(encode_payload(b"x")) == []


def _samples() -> list[bytes]:
    import numpy as np

    from selfex_marl.agents.link import Action, EndInterval, Failure, IntervalReport, Observe, Stop

    observation = np.linspace(-1.0, 1.0, wire.OBS_SIZE)
    return [wire.encode(item)[HEADER.size:] for item in (
        Observe(observation), EndInterval(2, 0.5, 1.0, observation), Stop(),
        wire.Setup(("unit_0", "unit_1"), {"unit_1": ("127.0.0.1", 4001)}), Action(np.array([0.5, 0.0, -0.25])),
        wire.ReportEnvelope(1, IntervalReport(), (Stimulation("unit_0", "unit_1", 1, "signal"),)),
        Failure("unit_0", "x"), wire.Hello("unit_0", 12, "selfex", "127.0.0.1", 4000), wire.Ready(), wire.PeerHello("unit_0"),
        wire.Challenge("ab" * 16, "cd" * 32),
    )]


SAMPLES = _samples()


def refused_cleanly(decode, payload: bytes) -> None:
    """A tcp receiver's decoder either decodes or raises the protocol's error, nothing else."""
    try:
        decode(payload)
    except MessageError:  # WireError and FrameError are MessageErrors
        pass


@settings(max_examples=EXAMPLES, deadline=None)
@given(st.binary(max_size=200), st.sampled_from(sorted(wire.KIND_NAMES)))
def test_random_envelopes_never_crash_a_receiver(body, kind):
    for payload in (body, bytes([kind]) + body):
        for decode in (wire.decode_to_env, wire.decode_to_agent, wire.decode_peer_hello, wire.decode_challenge):
            refused_cleanly(decode, payload)


@settings(max_examples=EXAMPLES, deadline=None)
@given(st.sampled_from(SAMPLES), st.data())
def test_mutated_envelopes_never_crash_a_receiver(sample, data):
    payload = bytearray(sample)
    at = data.draw(st.integers(0, len(payload) - 1))
    payload[at] = data.draw(st.integers(0, 255))
    payload = payload[: data.draw(st.integers(0, len(payload)))] + data.draw(st.binary(max_size=4))
    for decode in (wire.decode_to_env, wire.decode_to_agent, wire.decode_peer_hello, wire.decode_challenge):
        refused_cleanly(decode, bytes(payload))
