"""The env<->agent envelopes: bit-exact round trips, and strict refusals."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from selfex_marl.agents.link import (
    Action,
    EndInterval,
    Failure,
    IntervalReport,
    Observe,
    Stop,
)
from selfex_marl.distributed.faults import Fault, check_faults, parse_fault
from selfex_marl.distributed.wire import (
    Challenge,
    Hello,
    KeepAlive,
    PeerHello,
    Ready,
    ReportEnvelope,
    Setup,
    WireError,
    decode_challenge,
    decode_peer_hello,
    decode_to_agent,
    decode_to_env,
    encode,
    is_keep_alive,
)
from selfex_marl.messaging.messages import Stimulation, Suppression

AGENTS = [f"unit_{i}" for i in range(10)]


def payload(item) -> bytes:
    frame = encode(item)
    (length,) = struct.unpack(">I", frame[:4])
    assert length == len(frame) - 4
    return frame[4:]


def awkward_observation() -> np.ndarray:
    """Values that a decimal round trip would be tempted to spoil."""
    values = [0.1 + 0.2, -0.0, 5e-324, np.nextafter(1.0, 2.0), 1 / 3, -1e300, np.pi, np.e, 2.0**-1074, 1e-310,
              0.7071067811865476, -0.7071067811865475, 123456.789, 1.0]
    return np.array(values, dtype=np.float64)


def test_observations_round_trip_bit_for_bit():
    obs = awkward_observation()
    back = decode_to_agent(payload(Observe(obs)))
    assert isinstance(back, Observe) and back.observation.dtype == np.float64
    assert back.observation.tobytes() == obs.tobytes() and back.observation.flags.writeable
    end = decode_to_agent(payload(EndInterval(7, 0.1 + 0.2, 1.75, obs)))
    assert end.interval == 7 and end.delta_s == 0.1 + 0.2 and end.energy == 1.75
    assert end.observation.tobytes() == obs.tobytes()
    assert isinstance(decode_to_agent(payload(Stop())), Stop)


def test_replies_round_trip_exactly():
    force = np.array([0.5, -0.0, 1e-45], dtype=np.float32)
    action = decode_to_env(payload(Action(force)))
    assert action.force.dtype == np.float32 and action.force.tobytes() == force.tobytes()
    report = IntervalReport(selected=51, feedback=-1, concentrations=(0.1 + 0.2, 1 / 3, 0.5), alpha=True, beta=True,
                            new_ids=(50, 51), alpha_parents=(3, 7), beta_parent=12,
                            new_actions=(((0.0, 0.5, -0.5), (1.0, 0.0, 0.0)), ((-1.0, 0.0, 0.0), (0.0, 0.0, 0.0))))
    sent = (Stimulation("unit_1", "unit_0", 4, "signal", antibody=2, delta=0.25, antibody_count=52),
            Suppression("unit_1", "unit_2", 4, "amounts", amounts=(0.1, 0.2)))
    envelope = decode_to_env(payload(ReportEnvelope(4, report, sent, {"unit_2": "the connection closed"})))
    assert envelope == ReportEnvelope(4, report, sent, {"unit_2": "the connection closed"})
    assert decode_to_env(payload(ReportEnvelope(0, IntervalReport()))).report == IntervalReport()
    failure = Failure("unit_1", "ZeroDivisionError: x")
    assert decode_to_env(payload(failure)) == failure
    hello = Hello("unit_1", 1234, "selfex", "10.0.0.2", 40000, "ab" * 32)
    assert decode_to_env(payload(hello)) == hello
    assert decode_to_env(payload(Ready())) == Ready()
    setup = Setup(("unit_0", "unit_1"), {"unit_0": ("10.0.0.1", 5000)}, 7, {"gain": 2}, True, 2.5)
    assert decode_to_agent(payload(setup)) == setup
    assert decode_challenge(payload(Challenge("n" * 32, "p" * 64))) == Challenge("n" * 32, "p" * 64)
    assert decode_peer_hello(payload(PeerHello("unit_3", "cd" * 32))) == PeerHello("unit_3", "cd" * 32)


def report_body(**changes) -> bytes:
    """An IntervalReport body with some head fields changed (see wire._REPORT_HEAD)."""
    envelope = ReportEnvelope(2, IntervalReport(selected=1, feedback=1, concentrations=(0.5, 0.25)))
    body = payload(envelope)[1:]
    head = dict(zip(["interval", "selected", "feedback", "alpha", "beta", "beta_parent", "n_conc", "n_ids",
                     "n_parents", "n_actions", "n_sent", "n_dropped"], struct.unpack_from("<qqbBBqIIIIII", body)))
    head.update(changes)
    return b"\x0c" + struct.pack("<qqbBBqIIIIII", *head.values()) + body[struct.calcsize("<qqbBBqIIIIII"):]


SETUP_HEAD = b'\x04{"seed": 0, "options": {}, "record": false, "neighbour_timeout": 1, '
HELLO_HEAD = b'\x0e{"agent": "unit_1", "controller": "selfex", "host": "h", '


@pytest.mark.parametrize("bad, match", [
    (b"", "empty env->agent frame"),
    (b"\x63", "unknown env->agent frame kind 99 \\(not a kind of this protocol\\)"),
    (b"\x0b" + bytes(12), "unknown env->agent frame kind 11 \\(Action\\)"),  # the other direction
    (b"\x15{}", "unknown env->agent frame kind 21 \\(PeerHello\\)"),
    (b"SX\x01\x01", "unknown env->agent frame kind 83"),  # a neighbour message: never on this link
    (b"\x01" + bytes(8 * 13), "Observe body has 112 bytes, got 104"),
    (b"\x02" + bytes(10), "EndInterval body has 136 bytes, got 10"),
    (b"\x03\x00", "Stop body has 0 bytes, got 1"),
    (b"\x04\xff\xfe", "malformed env->agent Setup frame"),
    (b"\x04{not json", "malformed env->agent Setup frame"),
    (b"\x04[1, 2]", "must be a JSON object"),
    (b'\x04{"agents": [], "peers": {}, "now": true}', "unexpected \\['now'\\]"),
    (SETUP_HEAD + b'"agents": [1], "peers": {}}', "Setup.agents must be str"),
    (SETUP_HEAD + b'"agents": [], "peers": {"unit_1": ["h", 0]}}', "must be a TCP port"),
    (SETUP_HEAD + b'"agents": [], "peers": {"unit_1": 80}}', r"Setup.peers\['unit_1'\] must be \[host, port\]"),
    (b"\x04" + b"[" * 100000 + b"]" * 100000, "malformed"),
])
def test_bad_env_frames_are_refused_with_a_clear_error(bad, match):
    with pytest.raises(WireError, match=match):
        decode_to_agent(bad)


@pytest.mark.parametrize("bad, match", [
    (b"\x01" + bytes(112), "unknown agent->env frame kind 1 \\(Observe\\)"),
    (b"\x0b" + bytes(8), "Action body has 12 bytes, got 8"),
    (HELLO_HEAD + b'"pid": 1, "port": 70000, "proof": ""}', "must be a TCP port"),
    (HELLO_HEAD + b'"pid": true, "port": 7000, "proof": ""}', "Hello.pid must be int"),
    (HELLO_HEAD + b'"pid": 1, "port": 7000, "proof": 5}', "Hello.proof must be str"),
    (HELLO_HEAD + b'"pid": 1, "port": 7000}', "missing \\['proof'\\]"),
    (b'\x0d{"agent": "unit_1"}', "missing \\['error'\\]"),
    (b"\x0c" + bytes(10), f"IntervalReport body has at least {struct.calcsize('<qqbBBqIIIIII')} bytes, got 10"),
    (report_body(n_conc=3), "announces more bytes"),
    (report_body(n_conc=1), "its counts announce"),
    (report_body(feedback=2), "bad selected 1, beta_parent -1, feedback 2"),
    (report_body(alpha=7), "flags 7/0"),
    (report_body(selected=-5), "bad selected -5"),
    (report_body(n_sent=1), "ends inside its sent messages"),
    (payload(ReportEnvelope(0, IntervalReport(), dropped={"unit_2": "x"}))[:-3], "announces more bytes"),
    (report_body(n_sent=1) + struct.pack("<I", 5) + b"abcde", "holds a bad message: malformed message"),
    (report_body(n_dropped=2) + b"[]", "dropped must map neighbour ids to reasons"),
])
def test_bad_agent_frames_are_refused(bad, match):
    with pytest.raises(WireError, match=match):
        decode_to_env(bad)
    with pytest.raises(WireError, match="neighbour handshake"):
        decode_peer_hello(b"\x0e{}")


def test_a_keep_alive_is_one_kind_byte_told_from_a_message_and_never_an_env_frame():
    assert payload(KeepAlive()) == b"\x16" and is_keep_alive(b"\x16")
    assert not is_keep_alive(Stimulation("unit_0", "unit_1", 0, "signal", antibody=1, delta=0.5,
                                         antibody_count=50).to_bytes())
    with pytest.raises(WireError, match="KeepAlive body has 0 bytes, got 1"):
        is_keep_alive(b"\x16\x00")
    for decode, direction in [(decode_to_agent, "env->agent"), (decode_to_env, "agent->env")]:
        with pytest.raises(WireError, match=f"unknown {direction} frame kind 22 \\(KeepAlive\\)"):
            decode(b"\x16")


def test_fault_specs_parse_and_are_checked():
    assert parse_fault("kill:unit_4@3") == Fault("kill", "unit_4", 3)
    assert parse_fault("kill:unit_4@3").to_dict() == {"agent": "unit_4", "interval": 3, "kind": "kill"}
    for text, match in [("kill-unit_4@3", "KIND:AGENT@INTERVAL"), ("stall:unit_4@3", "unknown fault kind 'stall'"),
                        ("kill:unit_4@", "KIND:AGENT@INTERVAL")]:
        with pytest.raises(ValueError, match=match):
            parse_fault(text)
    for faults, match in [([Fault("kill", "unit_10", 1)], "no agent 'unit_10'"),
                          ([Fault("kill", "unit_1", 5)], "interval must be in 0..4"),
                          ([Fault("kill", "unit_1", -1)], "interval must be in 0..4"),
                          ([Fault("kill", "unit_1", 1), Fault("kill", "unit_1", 2)], "more than once")]:
        with pytest.raises(ValueError, match=match):
            check_faults(faults, AGENTS, 5)
