"""Messages survive a round trip through bytes; anything else is refused with MessageError."""

from __future__ import annotations

import dataclasses
import json
import math

import pytest

from selfex_marl.messaging import MessageError, Stimulation, Suppression, message_from_bytes


def _signal(kind=Stimulation, **fields):
    base = dict(sender="unit_0", receiver="unit_1", interval=3, round="signal",
                antibody=7, delta=0.25, antibody_count=12, reset=True)
    return kind(**{**base, **fields})


def _amounts(kind=Suppression, amounts=(1 / 3, 2.0)):
    return kind(sender="unit_2", receiver="unit_1", interval=5, round="amounts", amounts=amounts)


def _payload(message, **changes) -> bytes:
    obj = {**message.to_dict(), **changes}
    return json.dumps(obj).encode()


@pytest.mark.parametrize(
    "message",
    [
        _signal(),
        _signal(Suppression, delta=1 / 3, reset=False),
        _signal(delta=1e-300),
        _signal(delta=5e-324),  # smallest subnormal
        _signal(delta=1.7976931348623157e308),
        _signal(antibody_count=2**62, antibody=2**53 + 1, interval=2**40),
        _amounts(amounts=()),
        _amounts(Stimulation, amounts=(1 / 3, 1e-300, -0.0, 0.1 + 0.2, 123456789.123456789)),
        _amounts(amounts=tuple(i / 7 for i in range(500))),
    ],
    ids=lambda m: f"{m.TYPE}-{m.round}",
)
def test_round_trip_through_bytes_is_exact(message):
    decoded = message_from_bytes(message.to_bytes())
    assert type(decoded) is type(message)
    assert decoded == message
    # equal floats may still differ in sign or representation: compare the bits
    for got, want in zip((decoded.delta, *decoded.amounts), (message.delta, *message.amounts), strict=True):
        assert math.copysign(1.0, got) == math.copysign(1.0, want)
        assert got.hex() == float(want).hex()


def test_messages_are_immutable_values():
    message = _amounts(amounts=[1.0, 2.0])
    assert message.amounts == (1.0, 2.0) and isinstance(message.amounts, tuple)
    with pytest.raises(dataclasses.FrozenInstanceError):
        message.delta = 1.0  # type: ignore[misc]


def test_the_type_tag_decides_the_class():
    payload = _payload(_signal(Stimulation), type="Suppression")
    assert type(message_from_bytes(payload)) is Suppression


@pytest.mark.parametrize(
    "payload",
    [b"", b"not json", b"\xff\xfe", b'{"type": "Stimulation"', b"[]", b'"Stimulation"', b"null"],
    ids=["empty", "text", "not-utf8", "unclosed", "list", "string", "null"],
)
def test_malformed_bytes_are_refused(payload):
    with pytest.raises(MessageError):
        message_from_bytes(payload)


@pytest.mark.parametrize("kind", ["Antibody", "stimulation", "", None, 1])
def test_unknown_type_is_refused(kind):
    with pytest.raises(MessageError, match="unknown message type"):
        message_from_bytes(_payload(_signal(), type=kind))


def test_missing_type_is_refused():
    obj = _signal().to_dict()
    del obj["type"]
    with pytest.raises(MessageError, match="unknown message type"):
        message_from_bytes(json.dumps(obj).encode())


@pytest.mark.parametrize("name", ["sender", "receiver", "interval", "round", "delta", "amounts", "reset"])
def test_missing_field_is_refused(name):
    obj = _signal().to_dict()
    del obj[name]
    with pytest.raises(MessageError, match=f"missing \\['{name}'\\]"):
        message_from_bytes(json.dumps(obj).encode())


def test_extra_field_is_refused():
    with pytest.raises(MessageError, match="unexpected \\['concentration'\\]"):
        message_from_bytes(_payload(_signal(), concentration=0.5))


@pytest.mark.parametrize(
    ("name", "value"),
    [
        ("sender", 0),
        ("receiver", None),
        ("interval", "3"),
        ("interval", 3.0),
        ("interval", True),
        ("round", "external"),
        ("antibody", 1.5),
        ("antibody_count", False),
        ("reset", 1),
        ("delta", "0.5"),
        ("delta", True),
        ("amounts", "1,2"),
        ("amounts", {"0": 1.0}),
        ("amounts", [1.0, "2"]),
        ("amounts", [True]),
        ("amounts", [[1.0]]),
    ],
)
def test_wrong_field_type_is_refused(name, value):
    with pytest.raises(MessageError):
        message_from_bytes(_payload(_signal(), **{name: value}))


@pytest.mark.parametrize("token", ["NaN", "Infinity", "-Infinity"])
@pytest.mark.parametrize("name", ["delta", "amounts"])
def test_non_finite_numbers_are_refused(token, name):
    text = _signal(amounts=(0.0,)).to_bytes().decode()
    target = '"delta":0.25' if name == "delta" else '"amounts":[0.0]'
    replacement = f'"delta":{token}' if name == "delta" else f'"amounts":[{token}]'
    assert target in text
    with pytest.raises(MessageError, match="non-finite"):
        message_from_bytes(text.replace(target, replacement).encode())


@pytest.mark.parametrize("fields", [{"delta": float("nan")}, {"amounts": (1.0, float("inf"))}])
def test_non_finite_numbers_are_refused_on_construction(fields):
    with pytest.raises(MessageError, match="non-finite"):
        _signal(**fields)


def test_amounts_become_a_tuple_of_plain_floats():
    message = _signal(amounts=[1, 2.5])
    assert message.amounts == (1.0, 2.5) and all(type(a) is float for a in message.amounts)


def test_a_huge_integer_is_a_message_error():
    text = _signal().to_bytes().decode().replace('"interval":3', '"interval":' + "9" * 5000)
    with pytest.raises(MessageError):
        message_from_bytes(text.encode())


def test_a_bad_round_is_refused_on_construction():
    with pytest.raises(MessageError, match="round"):
        _signal(round="external")
