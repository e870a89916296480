"""What crosses a socket in the tcp transport: frames, and the typed env<->agent envelopes.

Every connection carries the frames of :mod:`selfex_marl.messaging.framing`: a 4-byte
big-endian payload length, then the payload. Neighbour links carry, after one
``PeerHello``, the controller's messages (SelfEx's
:class:`~selfex_marl.messaging.messages.Stimulation` and
:class:`~selfex_marl.messaging.messages.Suppression`) exactly as ``to_bytes`` writes them,
and ``KeepAlive`` frames (transport, never messages: they only show the link is alive).
The link between the environment and an agent carries the commands and replies of
:mod:`selfex_marl.agents.link` plus three startup envelopes. An envelope's payload is one
kind byte, then a body whose layout the kind fixes: little-endian binary for the ones of
every phase and interval, a UTF-8 JSON object for the rare ones.

====== =============== ============ =======================================================
code   kind            direction    body
====== =============== ============ =======================================================
1      Observe         env->agent   14 × f64: the observation
2      EndInterval     env->agent   i64 interval, f64 ΔS, f64 energy, 14 × f64 observation
3      Stop            env->agent   empty
4      Setup           env->agent   JSON: agents (chain order), peers (neighbour id -> [host, port]),
                                    seed, options (the controller's), record, neighbour_timeout
5      Challenge       listener->   JSON: nonce, proof (the first frame on every accepted
                       caller       connection, the environment's and a neighbour's; auth.py)
11     Action          agent->env   3 × f32: the force
12     IntervalReport  agent->env   binary (:data:`_REPORT_HEAD`): interval, the
                                    IntervalReport fields, the messages sent this interval
                                    (each its ``to_bytes``; only when recording) and
                                    ``dropped`` (JSON: neighbour id -> why its link was
                                    given up during this interval; empty when none)
13     Failure         agent->env   JSON: agent, error
14     Hello           agent->env   JSON: agent, pid, controller, host and port (its neighbour
                                    listener), proof (auth.py)
15     Ready           agent->env   empty
21     PeerHello       agent->agent JSON: agent, proof (the first frame on a neighbour link; auth.py)
22     KeepAlive       agent->agent empty (while the agent waits for its neighbours' messages)
====== =============== ============ =======================================================

Floats travel as their IEEE bytes, so an observation, a ΔS or a concentration arrives bit
for bit. Decoding is strict: a kind not allowed in that direction, a binary body whose
length is not the one its layout and counts announce, an out-of-range flag, a missing or
extra JSON field, or a field of the wrong type is refused with :class:`WireError`.

Frames are read by :class:`~selfex_marl.distributed.connection.FrameConnection`; a
:class:`WireError` (or :class:`~selfex_marl.messaging.messages.MessageError`) raised while
decoding a payload leaves the stream at the next frame boundary, so the link goes on.
"""

from __future__ import annotations

import json
import struct
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from selfex_marl.agents.link import (
    Action,
    Command,
    EndInterval,
    Failure,
    IntervalReport,
    Observe,
    Reply,
    Stop,
)
from selfex_marl.messaging.framing import FrameError, encode_payload
from selfex_marl.messaging.messages import SELFEX_MESSAGES, Message
from selfex_marl.messaging.schema import MessageSet
from selfex_marl.observation import OBS_SIZE


class WireError(FrameError):
    """A payload that is not a valid envelope for this direction (the stream is still usable)."""


# ----- startup envelopes ---------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Challenge:
    """A listener's first frame on an accepted connection: prove yourself for this nonce."""

    nonce: str
    proof: str
    """:func:`~selfex_marl.distributed.auth.challenge_proof` of the nonce and the listener's certificate."""


@dataclass(frozen=True, slots=True)
class Hello:
    """An agent process introduces itself to the environment."""

    agent: str
    pid: int
    controller: str
    """The controller it runs (the environment refuses another)."""
    host: str
    port: int
    """Where its neighbour listener is reached."""
    proof: str = ""
    """:func:`~selfex_marl.distributed.auth.hello_proof` of the challenge and the fields with the run's secret."""


@dataclass(frozen=True, slots=True)
class Setup:
    """The environment tells an agent the chain, where its neighbours listen, and the run."""

    agents: tuple[str, ...]
    peers: dict[str, tuple[str, int]]
    """Neighbour id -> (host, port) of its listener."""
    seed: int = 0
    options: dict[str, Any] = field(default_factory=dict)
    """The controller's options, what its factory gets."""
    record: bool = False
    """Report every message sent."""
    neighbour_timeout: float = 5.0
    """Seconds the link of a neighbour whose messages are awaited may stay silent before it is dropped."""


@dataclass(frozen=True, slots=True)
class Ready:
    """An agent is connected to all its neighbours and has built its lymphnode."""


@dataclass(frozen=True, slots=True)
class PeerHello:
    """First frame on a neighbour link: who is calling."""

    agent: str
    proof: str = ""
    """:func:`~selfex_marl.distributed.auth.peer_proof` of caller and callee with the run's secret."""


@dataclass(frozen=True, slots=True)
class KeepAlive:
    """Sent on every neighbour link while an agent waits for messages: it is alive, only waiting."""


@dataclass(frozen=True, slots=True)
class ReportEnvelope:
    """An :class:`IntervalReport` with what the environment logs besides it."""

    interval: int
    report: IntervalReport
    sent: tuple[Message, ...] = ()
    """Messages the agent sent during this interval's exchange (empty unless recording)."""
    dropped: dict[str, str] = field(default_factory=dict)
    """Neighbour id -> why the agent gave up its link during this interval."""


def format_address(address: tuple[str, int]) -> str:
    """``HOST:PORT``, with an IPv6 host in brackets."""
    host, port = address
    return f"[{host}]:{port}" if ":" in host else f"{host}:{port}"


def parse_address(text: str, *, any_port: bool = False) -> tuple[str, int]:
    """Reads ``HOST:PORT`` (an IPv6 host in brackets); ``any_port``: port 0 (any free one) too.

    Raises:
        ValueError: not of that form, or a port outside 1-65535 (the message names the text).
    """
    host, sep, port = text.strip().rpartition(":")
    host = host[1:-1] if host.startswith("[") and host.endswith("]") else host
    low = 0 if any_port else 1
    if not sep or not host or not port.isdigit() or not low <= int(port) < 65536:
        raise ValueError(f"expected HOST:PORT with a port in {low}-65535, got {text!r}")
    return host, int(port)


# ----- encoding ----------------------------------------------------------------------

OBSERVE, END_INTERVAL, STOP, SETUP, CHALLENGE = 1, 2, 3, 4, 5
ACTION, INTERVAL_REPORT, FAILURE, HELLO, READY = 11, 12, 13, 14, 15
PEER_HELLO, KEEP_ALIVE = 21, 22
KIND_NAMES = {OBSERVE: "Observe", END_INTERVAL: "EndInterval", STOP: "Stop", SETUP: "Setup",
              CHALLENGE: "Challenge", ACTION: "Action",
              INTERVAL_REPORT: "IntervalReport", FAILURE: "Failure", HELLO: "Hello", READY: "Ready",
              PEER_HELLO: "PeerHello", KEEP_ALIVE: "KeepAlive"}
_OBSERVATION = struct.Struct(f"<{OBS_SIZE}d")
_END_INTERVAL = struct.Struct(f"<qdd{OBS_SIZE}d")
_FORCE = struct.Struct("<3f")
_REPORT_HEAD = struct.Struct("<qqbBBqIIIIII")
"""interval, selected (-1 = None), feedback, alpha, beta, beta_parent (-1 = None), then the counts of:
concentrations (f64 each), new_ids and alpha_parents (i64 each), new_actions (6 f64 each),
sent messages (u32 length + ``to_bytes`` each), and the bytes of ``dropped`` (UTF-8 JSON, empty = none)."""
_SENT_LENGTH = struct.Struct("<I")


def _json(kind: int, obj: dict[str, Any]) -> bytes:
    return bytes((kind,)) + json.dumps(obj, separators=(",", ":"), allow_nan=True).encode()


def _observation_bytes(observation: NDArray) -> bytes:
    array = np.ascontiguousarray(observation, dtype="<f8")
    if array.shape != (OBS_SIZE,):
        raise WireError(f"an observation must have shape ({OBS_SIZE},), got {array.shape}")
    return array.tobytes()


def _pack_report(envelope: ReportEnvelope) -> bytes:
    """The binary body of an ``IntervalReport`` envelope (layout in :data:`_REPORT_HEAD`)."""
    report = envelope.report
    concentrations = np.ascontiguousarray(report.concentrations, dtype="<f8").reshape(-1)
    actions = np.ascontiguousarray(report.new_actions, dtype="<f8").reshape(-1)
    if actions.size != 6 * len(report.new_actions):
        raise WireError("IntervalReport.new_actions must be (P, N) pairs of 3 floats")
    sent = [m.to_bytes() for m in envelope.sent]
    dropped = json.dumps(envelope.dropped, separators=(",", ":")).encode() if envelope.dropped else b""
    head = _REPORT_HEAD.pack(
        envelope.interval, -1 if report.selected is None else report.selected, report.feedback, report.alpha,
        report.beta, -1 if report.beta_parent is None else report.beta_parent, concentrations.size,
        len(report.new_ids), len(report.alpha_parents), len(report.new_actions), len(sent), len(dropped),
    )
    ints = np.array([*report.new_ids, *report.alpha_parents], dtype="<i8").tobytes()
    return b"".join([head, concentrations.tobytes(), ints, actions.tobytes(),
                     *(_SENT_LENGTH.pack(len(m)) + m for m in sent), dropped])


def encode(item: Command | Reply | Challenge | Hello | Setup | Ready | PeerHello | KeepAlive | ReportEnvelope) -> bytes:
    """Returns the frame of one envelope (see the module docstring for the layout).

    Raises:
        WireError: ``item`` is not an envelope of this protocol, or an array of the wrong shape.
    """
    if isinstance(item, Observe):
        payload = bytes((OBSERVE,)) + _observation_bytes(item.observation)
    elif isinstance(item, Action):
        force = np.ascontiguousarray(item.force, dtype="<f4")
        if force.shape != (3,):
            raise WireError(f"a force must have shape (3,), got {force.shape}")
        payload = bytes((ACTION,)) + force.tobytes()
    elif isinstance(item, EndInterval):
        head = struct.pack("<qdd", item.interval, item.delta_s, item.energy)
        payload = bytes((END_INTERVAL,)) + head + _observation_bytes(item.observation)
    elif isinstance(item, ReportEnvelope):
        payload = bytes((INTERVAL_REPORT,)) + _pack_report(item)
    elif isinstance(item, Stop):
        payload = bytes((STOP,))
    elif isinstance(item, Ready):
        payload = bytes((READY,))
    elif isinstance(item, KeepAlive):
        payload = bytes((KEEP_ALIVE,))
    elif isinstance(item, Failure):
        payload = _json(FAILURE, {"agent": item.agent, "error": item.error})
    elif isinstance(item, Hello):
        payload = _json(HELLO, {"agent": item.agent, "pid": item.pid, "controller": item.controller,
                                "host": item.host, "port": item.port, "proof": item.proof})
    elif isinstance(item, Setup):
        payload = _json(SETUP, {"agents": list(item.agents), "peers": {k: list(v) for k, v in item.peers.items()},
                                "seed": item.seed, "options": item.options, "record": item.record,
                                "neighbour_timeout": item.neighbour_timeout})
    elif isinstance(item, Challenge):
        payload = _json(CHALLENGE, {"nonce": item.nonce, "proof": item.proof})
    elif isinstance(item, PeerHello):
        payload = _json(PEER_HELLO, {"agent": item.agent, "proof": item.proof})
    else:
        raise WireError(f"{type(item).__qualname__} is not an envelope of the tcp protocol")
    return encode_payload(payload)


# ----- decoding ----------------------------------------------------------------------

_TO_AGENT = (OBSERVE, END_INTERVAL, STOP, SETUP)
_TO_ENV = (ACTION, INTERVAL_REPORT, FAILURE, HELLO, READY)
_BINARY_SIZES = {OBSERVE: _OBSERVATION.size, END_INTERVAL: _END_INTERVAL.size, STOP: 0, ACTION: _FORCE.size,
                 READY: 0, KEEP_ALIVE: 0}
_FIELDS: dict[int, tuple[str, ...]] = {
    SETUP: ("agents", "peers", "seed", "options", "record", "neighbour_timeout"),
    HELLO: ("agent", "pid", "controller", "host", "port", "proof"), FAILURE: ("agent", "error"),
    CHALLENGE: ("nonce", "proof"),
    PEER_HELLO: ("agent", "proof"),
}


def _kind(payload: bytes, allowed: tuple[int, ...], direction: str) -> tuple[int, bytes]:
    """Returns the kind byte and the body; checks the kind and, for a binary body, its size."""
    if not payload:
        raise WireError(f"empty {direction} frame")
    kind, body = payload[0], payload[1:]
    if kind not in allowed:
        name = KIND_NAMES.get(kind, "not a kind of this protocol")
        raise WireError(f"unknown {direction} frame kind {kind} ({name}); allowed: "
                        f"{[KIND_NAMES[k] for k in allowed]}")
    size = _BINARY_SIZES.get(kind)
    if size is not None and len(body) != size:
        raise WireError(f"a {KIND_NAMES[kind]} body has {size} bytes, got {len(body)}")
    return kind, body


def _parse_json(kind: int, body: bytes, direction: str) -> dict[str, Any]:
    name = KIND_NAMES[kind]
    try:
        obj = json.loads(body.decode())
    # ValueError covers bad JSON and over-long integers; RecursionError deeply nested input
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise WireError(f"malformed {direction} {name} frame: {exc}") from None
    if not isinstance(obj, dict):
        raise WireError(f"a {name} body must be a JSON object, got {type(obj).__name__}")
    if set(obj) != set(_FIELDS[kind]):
        missing, extra = set(_FIELDS[kind]) - set(obj), set(obj) - set(_FIELDS[kind])
        raise WireError(f"{name} fields wrong: missing {sorted(missing)}, unexpected {sorted(extra)}")
    return obj


def _typed(kind: str, name: str, value: Any, typ: type | tuple[type, ...]) -> Any:
    types = typ if isinstance(typ, tuple) else (typ,)
    if (isinstance(value, bool) and bool not in types) or not isinstance(value, types):
        raise WireError(f"{kind}.{name} must be {'/'.join(t.__name__ for t in types)}, got {value!r}")
    return value


def _unpack_report(body: bytes, messages: MessageSet) -> ReportEnvelope:
    """Reads :func:`_pack_report`'s layout, checking every length and value."""
    kind = "IntervalReport"
    if len(body) < _REPORT_HEAD.size:
        raise WireError(f"an {kind} body has at least {_REPORT_HEAD.size} bytes, got {len(body)}")
    (interval, selected, feedback, alpha, beta, beta_parent, n_conc, n_ids, n_parents, n_actions, n_sent,
     n_dropped) = _REPORT_HEAD.unpack_from(body)
    if selected < -1 or beta_parent < -1 or feedback not in (-1, 0, 1) or alpha > 1 or beta > 1:
        raise WireError(f"{kind}: bad selected {selected}, beta_parent {beta_parent}, feedback {feedback} "
                        f"or flags {alpha}/{beta}")
    offset = _REPORT_HEAD.size
    fixed = 8 * (n_conc + n_ids + n_parents + 6 * n_actions)
    if len(body) < offset + fixed + n_dropped:
        raise WireError(f"an {kind} body announces more bytes than its {len(body)}")
    concentrations = np.frombuffer(body, "<f8", n_conc, offset)
    ints = np.frombuffer(body, "<i8", n_ids + n_parents, offset + 8 * n_conc)
    actions = np.frombuffer(body, "<f8", 6 * n_actions, offset + 8 * (n_conc + n_ids + n_parents))
    offset += fixed
    sent = []
    for _ in range(n_sent):
        if len(body) < offset + _SENT_LENGTH.size:
            raise WireError(f"an {kind} body ends inside its sent messages")
        (length,) = _SENT_LENGTH.unpack_from(body, offset)
        offset += _SENT_LENGTH.size
        if len(body) < offset + length:
            raise WireError(f"an {kind} body ends inside its sent messages")
        try:
            sent.append(messages.from_bytes(body[offset:offset + length]))
        except ValueError as exc:  # MessageError is a ValueError
            raise WireError(f"{kind}.sent holds a bad message: {exc}") from None
        offset += length
    if len(body) != offset + n_dropped:
        raise WireError(f"an {kind} body has {len(body)} bytes, its counts announce {offset + n_dropped}")
    dropped = {}
    if n_dropped:
        try:
            dropped = json.loads(body[offset:].decode())
        except (UnicodeDecodeError, ValueError, RecursionError) as exc:
            raise WireError(f"{kind}.dropped is not JSON: {exc}") from None
        if not (isinstance(dropped, dict) and all(isinstance(k, str) and isinstance(v, str)
                                                  for k, v in dropped.items())):
            raise WireError(f"{kind}.dropped must map neighbour ids to reasons, got {dropped!r}")
    report = IntervalReport(
        selected=None if selected == -1 else selected, feedback=feedback,
        concentrations=tuple(concentrations.tolist()), alpha=bool(alpha), beta=bool(beta),
        new_ids=tuple(ints[:n_ids].tolist()), alpha_parents=tuple(ints[n_ids:].tolist()),
        beta_parent=None if beta_parent == -1 else beta_parent,
        new_actions=tuple(tuple(tuple(phase) for phase in action) for action in actions.reshape(-1, 2, 3).tolist()),
    )
    return ReportEnvelope(interval, report, tuple(sent), dropped)


def _port(kind: str, name: str, value: Any) -> int:
    port = _typed(kind, name, value, int)
    if not 0 < port < 65536:
        raise WireError(f"{kind}.{name} must be a TCP port, got {port}")
    return port


def _observation(body: bytes, offset: int = 0) -> NDArray[np.float64]:
    return np.frombuffer(body, dtype="<f8", count=OBS_SIZE, offset=offset).astype(np.float64)


def decode_to_agent(payload: bytes) -> Setup | Command:
    """Decodes a frame the environment sent to an agent.

    Raises:
        WireError: malformed, of a kind not sent to agents, or badly typed.
    """
    kind, body = _kind(payload, _TO_AGENT, "env->agent")
    if kind == OBSERVE:
        return Observe(_observation(body))
    if kind == END_INTERVAL:
        interval, delta_s, energy = struct.unpack_from("<qdd", body)
        return EndInterval(interval, delta_s, energy, _observation(body, 24))
    if kind == STOP:
        return Stop()
    f = _parse_json(kind, body, "env->agent")
    agents = tuple(_typed("Setup", "agents", a, str) for a in _typed("Setup", "agents", f["agents"], list))
    peers = {}
    for name, address in _typed("Setup", "peers", f["peers"], dict).items():
        if not (isinstance(address, list) and len(address) == 2):
            raise WireError(f"Setup.peers[{name!r}] must be [host, port], got {address!r}")
        peers[_typed("Setup", "peers", name, str)] = (_typed("Setup", "peers", address[0], str),
                                                      _port("Setup", "peers", address[1]))
    timeout = float(_typed("Setup", "neighbour_timeout", f["neighbour_timeout"], (int, float)))
    if not timeout > 0:
        raise WireError(f"Setup.neighbour_timeout must be > 0, got {timeout}")
    return Setup(agents, peers, _typed("Setup", "seed", f["seed"], int), _typed("Setup", "options", f["options"], dict),
                 _typed("Setup", "record", f["record"], bool), timeout)


def decode_challenge(payload: bytes) -> Challenge:
    """Decodes the first frame a listener sends (the environment's or a neighbour's).

    Raises:
        WireError: anything but a well-formed ``Challenge``.
    """
    kind, body = _kind(payload, (CHALLENGE,), "handshake")
    f = _parse_json(kind, body, "handshake")
    return Challenge(_typed("Challenge", "nonce", f["nonce"], str), _typed("Challenge", "proof", f["proof"], str))


def decode_to_env(
    payload: bytes, messages: MessageSet = SELFEX_MESSAGES,
) -> Hello | Ready | Action | ReportEnvelope | Failure:
    """Decodes a frame an agent sent to the environment.

    Raises:
        WireError: malformed, of a kind not sent to the environment, or badly typed.
        MessageError: a logged message in an ``IntervalReport`` is not a valid message.
    """
    kind, body = _kind(payload, _TO_ENV, "agent->env")
    if kind == ACTION:
        return Action(np.frombuffer(body, dtype="<f4").astype(np.float32))
    if kind == READY:
        return Ready()
    if kind == INTERVAL_REPORT:
        return _unpack_report(body, messages)
    f = _parse_json(kind, body, "agent->env")
    if kind == FAILURE:
        return Failure(_typed("Failure", "agent", f["agent"], str), _typed("Failure", "error", f["error"], str))
    return Hello(_typed("Hello", "agent", f["agent"], str), _typed("Hello", "pid", f["pid"], int),
                 _typed("Hello", "controller", f["controller"], str), _typed("Hello", "host", f["host"], str),
                 _port("Hello", "port", f["port"]), _typed("Hello", "proof", f["proof"], str))


def decode_peer_hello(payload: bytes) -> PeerHello:
    """Decodes the first frame of a neighbour link.

    Raises:
        WireError: anything but a well-formed ``PeerHello``.
    """
    kind, body = _kind(payload, (PEER_HELLO,), "neighbour handshake")
    f = _parse_json(kind, body, "neighbour handshake")
    return PeerHello(_typed("PeerHello", "agent", f["agent"], str), _typed("PeerHello", "proof", f["proof"], str))


def is_keep_alive(payload: bytes) -> bool:
    """Whether a frame of a neighbour link is a ``KeepAlive`` (else it should be a message).

    Raises:
        WireError: a ``KeepAlive`` with a body.
    """
    if payload[:1] != bytes((KEEP_ALIVE,)):  # a message begins with its magic, b"SX"
        return False
    _kind(payload, (KEEP_ALIVE,), "neighbour")
    return True
