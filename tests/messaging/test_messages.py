"""Messages survive a round trip through bytes; anything else is refused with MessageError."""

from __future__ import annotations

import dataclasses
import json
import math
import struct

import pytest

from selfex_marl.messaging import (
    MessageError,
    Stimulation,
    Suppression,
    message_from_bytes,
    message_from_dict,
)


def _signal(kind=Stimulation, **fields):
    base = dict(sender="unit_0", receiver="unit_1", interval=3, round="signal",
                antibody=7, delta=0.25, antibody_count=12, reset=True)
    return kind(**{**base, **fields})


def _amounts(kind=Suppression, amounts=(1 / 3, 2.0)):
    return kind(sender="unit_2", receiver="unit_1", interval=5, round="amounts", amounts=amounts)


def _payload(message, **changes) -> dict:
    return {**message.to_dict(), **changes}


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
    assert type(message_from_dict(_payload(_signal(Stimulation), type="Suppression"))) is Suppression
    wire = bytearray(_signal(Stimulation).to_bytes())
    wire[3] = Suppression.CODE  # the type code follows the magic and the version
    assert type(message_from_bytes(bytes(wire))) is Suppression


def test_the_log_form_round_trips_through_json():
    for message in (_signal(), _amounts(amounts=(1 / 3, -0.0, 1e-300))):
        assert message_from_dict(json.loads(json.dumps(message.to_dict()))) == message


def _corrupt(offset: int, value: int) -> bytes:
    wire = bytearray(_signal().to_bytes())
    wire[offset] = value
    return bytes(wire)


@pytest.mark.parametrize(
    ("payload", "reason"),
    [
        (b"", "shorter than"),
        (b"not a message at all", "magic"),
        (_signal().to_bytes()[:20], "shorter than"),
        (_signal().to_bytes()[:-1], "announces"),
        (_signal().to_bytes() + b"\x00", "announces"),
        (_amounts().to_bytes()[:-8], "announces"),
        (_corrupt(0, ord("Z")), "magic"),
        (_corrupt(2, 9), "version"),
        (_corrupt(4, 7), "round code"),
        (_corrupt(5, 2), "reset flag"),
        (_signal(sender="\u00e9").to_bytes().replace("\u00e9".encode(), b"\xff\xfe"), "UTF-8"),
    ],
    ids=["empty", "garbage", "short", "truncated", "trailing", "missing-amount", "magic", "version", "round", "reset",
         "utf8"],
)
def test_malformed_bytes_are_refused(payload, reason):
    with pytest.raises(MessageError, match=reason):
        message_from_bytes(payload)


@pytest.mark.parametrize("code", [0, 3, 255])
def test_unknown_type_code_is_refused(code):
    with pytest.raises(MessageError, match="unknown message type code"):
        message_from_bytes(_corrupt(3, code))


def test_non_bytes_are_refused():
    with pytest.raises(MessageError, match="bytes"):
        message_from_bytes(_signal().to_dict())  # type: ignore[arg-type]


@pytest.mark.parametrize("kind", ["Antibody", "stimulation", "", None, 1])
def test_unknown_type_is_refused(kind):
    with pytest.raises(MessageError, match="unknown message type"):
        message_from_dict(_payload(_signal(), type=kind))


def test_missing_type_is_refused():
    obj = _signal().to_dict()
    del obj["type"]
    with pytest.raises(MessageError, match="unknown message type"):
        message_from_dict(obj)


@pytest.mark.parametrize("name", ["sender", "receiver", "interval", "round", "delta", "amounts", "reset"])
def test_missing_field_is_refused(name):
    obj = _signal().to_dict()
    del obj[name]
    with pytest.raises(MessageError, match=f"missing \\['{name}'\\]"):
        message_from_dict(obj)


def test_extra_field_is_refused():
    with pytest.raises(MessageError, match="unexpected \\['concentration'\\]"):
        message_from_dict(_payload(_signal(), concentration=0.5))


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
        message_from_dict(_payload(_signal(), **{name: value}))


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("name", ["delta", "amounts"])
def test_non_finite_numbers_in_bytes_are_refused(value, name):
    good = _amounts(amounts=(0.5,)) if name == "amounts" else _signal(delta=0.5)
    wire = good.to_bytes()
    bad = wire.replace(struct.pack("<d", 0.5), struct.pack("<d", value))
    assert bad != wire
    with pytest.raises(MessageError, match="non-finite"):
        message_from_bytes(bad)


@pytest.mark.parametrize("value", [math.nan, math.inf])
def test_non_finite_numbers_in_a_log_line_are_refused(value):
    with pytest.raises(MessageError, match="non-finite"):
        message_from_dict(_payload(_signal(), delta=value))


@pytest.mark.parametrize("fields", [{"delta": float("nan")}, {"amounts": (1.0, float("inf"))}])
def test_non_finite_numbers_are_refused_on_construction(fields):
    with pytest.raises(MessageError, match="non-finite"):
        _signal(**fields)


@pytest.mark.parametrize("amounts", [(math.inf, -math.inf), (1e308, 1e308, math.nan), (-1e308, -1e308, math.inf)])
def test_non_finite_amounts_are_refused_whatever_their_sum(amounts):
    with pytest.raises(MessageError, match="non-finite"):
        _amounts(amounts=amounts)
    layout, placeholder = f"<{len(amounts)}d", (0.5,) * len(amounts)
    bad = _amounts(amounts=placeholder).to_bytes().replace(struct.pack(layout, *placeholder), struct.pack(layout, *amounts))
    with pytest.raises(MessageError, match="non-finite"):
        message_from_bytes(bad)


def test_finite_amounts_whose_sum_overflows_cross_exactly():
    message = _amounts(amounts=(1.7e308, 1.7e308, -1e-300))
    assert message_from_bytes(message.to_bytes()) == message


def test_amounts_become_a_tuple_of_plain_floats():
    message = _signal(amounts=[1, 2.5])
    assert message.amounts == (1.0, 2.5) and all(type(a) is float for a in message.amounts)


def test_an_int_beyond_64_bits_does_not_fit_the_wire():
    with pytest.raises(MessageError, match="wire format"):
        _signal(interval=2**70).to_bytes()


def test_a_bad_round_is_refused_on_construction():
    with pytest.raises(MessageError, match="round"):
        _signal(round="external")


def test_the_wire_format_byte_for_byte():
    # "SX", version 1, code (Stimulation 1, Suppression 2), round (signal 0, amounts 1), reset,
    # len(sender), len(receiver) as u16, interval, antibody, antibody_count as i64, delta f64, count u32
    stim = Stimulation("u1", "u2", 3, "signal", antibody=4, delta=0.5, antibody_count=7, reset=True)
    assert stim.to_bytes().hex() == (
        "5358" "01" "01" "00" "01" "0200" "0200" "0300000000000000" "0400000000000000" "0700000000000000"
        "000000000000e03f" "00000000" + b"u1u2".hex())
    supp = Suppression("u2", "u1", 0, "amounts", amounts=(1.0, -2.0))
    assert supp.to_bytes().hex() == (
        "5358" "01" "02" "01" "00" "0200" "0200" "0000000000000000" "ffffffffffffffff" "0000000000000000"
        "0000000000000000" "02000000" + b"u2u1".hex() + "000000000000f03f" "00000000000000c0")
    assert message_from_bytes(bytes.fromhex(supp.to_bytes().hex())) == supp


@pytest.mark.parametrize("round_code", [2, 255])
def test_an_unknown_round_code_is_a_message_error(round_code):
    payload = bytearray(Stimulation("u1", "u2", 0, "signal").to_bytes())
    payload[4] = round_code
    with pytest.raises(MessageError, match=f"round code {round_code}"):
        message_from_bytes(bytes(payload))


@pytest.mark.parametrize(("make", "message"), [
    (lambda: Stimulation(3, "u2", 0, "signal"), r"^Stimulation\.sender must be str, got 3$"),
    (lambda: Suppression("u1", "u2", "0", "signal"), r"^Suppression\.interval must be an int, got '0'$"),
    (lambda: Stimulation("u1", "u2", 0, "signal", reset=1), r"^Stimulation\.reset must be a bool, got 1$"),
    (lambda: Stimulation("u1", "u2", 0, "signal", delta="a"), r"^Stimulation\.delta must be a number, got 'a'$"),
    (lambda: Stimulation("u1", "u2", 0, "amounts", amounts=("x",)),
     r"^Stimulation\.amounts must be a sequence of numbers, got \('x',\)$"),
    (lambda: message_from_bytes("text"), r"^a message must be bytes, got str$"),
    (lambda: message_from_bytes(Stimulation("\xe9", "u2", 0, "signal").to_bytes().replace(b"\xc3\xa9", b"\xff\xfe")),
     r"^malformed Stimulation: an agent id is not UTF-8$"),
    (lambda: message_from_dict([1]), r"^a message must be a JSON object, got list$"),
    (lambda: message_from_dict({**Stimulation("u1", "u2", 0, "amounts").to_dict(), "amounts": 5}),
     r"^Stimulation\.amounts must be a list of numbers$"),
])
def test_every_refusal_says_what_is_wrong(make, message):
    with pytest.raises(MessageError, match=message):
        make()
