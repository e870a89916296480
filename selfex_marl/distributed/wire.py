"""What crosses a socket in the tcp transport: frames, and the typed env<->agent envelopes.

Every connection carries the frames of :mod:`selfex_marl.messaging.framing`: a 4-byte
big-endian payload length, then the payload. Neighbour links carry, after one
``PeerHello``, only :class:`~selfex_marl.messaging.messages.Stimulation` and
:class:`~selfex_marl.messaging.messages.Suppression` exactly as ``to_bytes`` writes them.
The link between the environment and an agent carries the commands and replies of
:mod:`selfex_marl.agents.link` plus three startup envelopes. An envelope's payload is one
kind byte, then a body whose layout the kind fixes: the per-phase ones are fixed-size
little-endian binary, the rare ones a UTF-8 JSON object.

====== =============== =========== ========================================================
code   kind            direction   body
====== =============== =========== ========================================================
1      Observe         env->agent  14 × f64: the observation
2      EndInterval     env->agent  i64 interval, f64 ΔS, f64 energy, 14 × f64 observation
3      Stop            env->agent  empty
4      Setup           env->agent  JSON: agents (chain order), peers (neighbour id -> port)
11     Action          agent->env  3 × f32: the force
12     IntervalReport  agent->env  JSON: interval, report (the IntervalReport fields, with
                                   concentrations as an array), sent (each message sent
                                   this interval as base64 of its ``to_bytes``, when
                                   recording), dropped (neighbour id -> why its link was
                                   given up during this interval)
13     Failure         agent->env  JSON: agent, error
14     Hello           agent->env  JSON: agent, pid, port (its neighbour listener)
15     Ready           agent->env  empty
21     PeerHello       agent->agent JSON: agent (the first frame on a neighbour link)
====== =============== =========== ========================================================

Floats travel as their IEEE bytes (arrays in JSON as ``{"dtype", "shape", "data":
base64}``), so an observation arrives bit for bit; the few floats written as JSON numbers
(the new antibodies' actions) round-trip exactly too (``repr``). Decoding is strict: a kind
not allowed in that direction, a binary body of the wrong length, a missing or extra JSON
field, a field of the wrong type, or an array of another dtype or shape is refused with
:class:`WireError`.

:func:`read_payload` reads one frame's raw payload. Unlike
:func:`~selfex_marl.messaging.framing.read_frame` it does not decode, and its errors say
where the stream stands: :class:`FrameTooLarge`, :class:`FrameTruncated` and
:class:`~selfex_marl.messaging.framing.FrameTimeout` leave it unusable (close it); a
:class:`WireError` or :class:`~selfex_marl.messaging.messages.MessageError` raised while
decoding a payload that was read whole leaves it at the next frame boundary.
"""

from __future__ import annotations

import asyncio
import base64
import binascii
import json
import struct
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from selfex_marl.agents.link import Action, Command, EndInterval, Failure, IntervalReport, Observe, Reply, Stop
from selfex_marl.messaging.framing import DEFAULT_MAX_SIZE, FrameError, FrameTimeout
from selfex_marl.messaging.messages import Message, message_from_bytes
from selfex_marl.observation import OBS_SIZE

_HEADER = struct.Struct(">I")  # the framing module's header: 4-byte big-endian length


class WireError(FrameError):
    """A payload that is not a valid envelope for this direction (the stream is still usable)."""


class FrameTooLarge(FrameError):
    """A frame declared more bytes than the reader accepts; its body was not read."""


class FrameTruncated(FrameError):
    """The stream ended inside a frame."""


# ----- startup envelopes ---------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Hello:
    """An agent process introduces itself to the environment."""

    agent: str
    pid: int
    port: int
    """Port of its neighbour listener on 127.0.0.1."""


@dataclass(frozen=True, slots=True)
class Setup:
    """The environment tells an agent the chain and where its neighbours listen."""

    agents: tuple[str, ...]
    peers: dict[str, int]


@dataclass(frozen=True, slots=True)
class Ready:
    """An agent is connected to all its neighbours and has built its lymphnode."""


@dataclass(frozen=True, slots=True)
class PeerHello:
    """First frame on a neighbour link: who is calling."""

    agent: str


@dataclass(frozen=True, slots=True)
class ReportEnvelope:
    """An :class:`IntervalReport` with what the environment logs besides it."""

    interval: int
    report: IntervalReport
    sent: tuple[Message, ...] = ()
    """Messages the agent sent during this interval's exchange (empty unless recording)."""
    dropped: dict[str, str] = field(default_factory=dict)
    """Neighbour id -> why the agent gave up its link during this interval."""


# ----- frames ------------------------------------------------------------------------


def encode_payload(payload: bytes) -> bytes:
    """Returns ``payload`` as one frame (the layout of :func:`~selfex_marl.messaging.framing.encode_frame`)."""
    if len(payload) > 0xFFFFFFFF:
        raise FrameError(f"a {len(payload)}-byte payload does not fit a 4-byte length")
    return _HEADER.pack(len(payload)) + payload


async def read_payload(
    reader: asyncio.StreamReader, *, max_size: int = DEFAULT_MAX_SIZE, timeout: float
) -> bytes | None:
    """Reads one frame and returns its raw payload, or ``None`` at a clean end of stream.

    Raises:
        FrameTooLarge: the declared length exceeds ``max_size`` (body not read).
        FrameTruncated: the stream ended inside the frame.
        FrameTimeout: the frame was not complete within ``timeout`` seconds.
    """
    try:
        async with asyncio.timeout(timeout):
            return await read_frame_payload(reader, max_size=max_size)
    except TimeoutError:
        raise FrameTimeout(f"no complete frame within {timeout:g} s") from None


class IdleWatch:
    """Closes a connection that carried no complete frame for ``timeout`` seconds.

    The bound on the waits of a link's reader, at the cost of one timer per ``timeout``
    rather than one per frame (a per-read ``asyncio.timeout`` costs more than decoding a
    small frame). Call :meth:`touch` after every frame; :meth:`stop` when the link ends.

    Args:
        writer: the connection to close.
        timeout: seconds without a frame.
        on_idle: called once, before the connection is closed.
    """

    def __init__(self, writer: asyncio.StreamWriter, timeout: float, on_idle: Callable[[], None]) -> None:
        self._writer, self.timeout, self._on_idle = writer, timeout, on_idle
        self._loop = asyncio.get_running_loop()
        self._last = self._loop.time()
        self._handle: asyncio.TimerHandle | None = self._loop.call_later(timeout, self._check)
        self.fired = False

    def touch(self) -> None:
        """A frame arrived."""
        self._last = self._loop.time()

    def stop(self) -> None:
        """The link ended: no more checks."""
        if self._handle is not None:
            self._handle.cancel()
            self._handle = None

    def _check(self) -> None:
        left = self._last + self.timeout - self._loop.time()
        if left > 0:
            self._handle = self._loop.call_later(left, self._check)
            return
        self._handle = None
        self.fired = True
        self._on_idle()
        self._writer.close()


async def read_frame_payload(reader: asyncio.StreamReader, *, max_size: int = DEFAULT_MAX_SIZE) -> bytes | None:
    """:func:`read_payload` without a timeout, for a reader bounded by an :class:`IdleWatch`."""
    try:
        header = await reader.readexactly(_HEADER.size)
    except asyncio.IncompleteReadError as exc:
        if not exc.partial:
            return None
        raise FrameTruncated(f"truncated frame: the stream ended after {len(exc.partial)} header bytes") from None
    (length,) = _HEADER.unpack(header)
    if length > max_size:
        raise FrameTooLarge(f"frame declares {length} bytes, more than max_size={max_size}; body not read")
    try:
        return await reader.readexactly(length)
    except asyncio.IncompleteReadError as exc:
        raise FrameTruncated(
            f"truncated frame: the stream ended after {len(exc.partial)} of {length} payload bytes") from None


async def drain(writer: asyncio.StreamWriter, timeout: float) -> None:
    """Waits, at most ``timeout`` s, until ``writer`` sent what it buffered (at once if it did)."""
    if writer.transport.get_write_buffer_size():
        async with asyncio.timeout(timeout):
            await writer.drain()


# ----- encoding ----------------------------------------------------------------------

OBSERVE, END_INTERVAL, STOP, SETUP = 1, 2, 3, 4
ACTION, INTERVAL_REPORT, FAILURE, HELLO, READY = 11, 12, 13, 14, 15
PEER_HELLO = 21
KIND_NAMES = {OBSERVE: "Observe", END_INTERVAL: "EndInterval", STOP: "Stop", SETUP: "Setup", ACTION: "Action",
              INTERVAL_REPORT: "IntervalReport", FAILURE: "Failure", HELLO: "Hello", READY: "Ready",
              PEER_HELLO: "PeerHello"}
_OBSERVATION = struct.Struct(f"<{OBS_SIZE}d")
_END_INTERVAL = struct.Struct(f"<qdd{OBS_SIZE}d")
_FORCE = struct.Struct("<3f")


def _array(values: NDArray, dtype: str) -> dict[str, Any]:
    array = np.ascontiguousarray(values, dtype=dtype)
    return {"dtype": dtype, "shape": list(array.shape), "data": base64.b64encode(array.tobytes()).decode("ascii")}


def _json(kind: int, obj: dict[str, Any]) -> bytes:
    return bytes((kind,)) + json.dumps(obj, separators=(",", ":"), allow_nan=True).encode()


def _observation_bytes(observation: NDArray) -> bytes:
    array = np.ascontiguousarray(observation, dtype="<f8")
    if array.shape != (OBS_SIZE,):
        raise WireError(f"an observation must have shape ({OBS_SIZE},), got {array.shape}")
    return array.tobytes()


def _report_dict(report: IntervalReport) -> dict[str, Any]:
    return {
        "selected": report.selected, "feedback": report.feedback,
        "concentrations": _array(np.asarray(report.concentrations, dtype=np.float64).reshape(-1), "<f8"),
        "alpha": report.alpha, "beta": report.beta, "new_ids": list(report.new_ids),
        "alpha_parents": list(report.alpha_parents), "beta_parent": report.beta_parent,
        "new_actions": [[list(phase) for phase in action] for action in report.new_actions],
    }


def encode(item: Command | Reply | Hello | Setup | Ready | PeerHello | ReportEnvelope) -> bytes:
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
        payload = _json(INTERVAL_REPORT, {
            "interval": item.interval, "report": _report_dict(item.report),
            "sent": [base64.b64encode(m.to_bytes()).decode("ascii") for m in item.sent], "dropped": dict(item.dropped),
        })
    elif isinstance(item, Stop):
        payload = bytes((STOP,))
    elif isinstance(item, Ready):
        payload = bytes((READY,))
    elif isinstance(item, Failure):
        payload = _json(FAILURE, {"agent": item.agent, "error": item.error})
    elif isinstance(item, Hello):
        payload = _json(HELLO, {"agent": item.agent, "pid": item.pid, "port": item.port})
    elif isinstance(item, Setup):
        payload = _json(SETUP, {"agents": list(item.agents), "peers": dict(item.peers)})
    elif isinstance(item, PeerHello):
        payload = _json(PEER_HELLO, {"agent": item.agent})
    else:
        raise WireError(f"{type(item).__qualname__} is not an envelope of the tcp protocol")
    return encode_payload(payload)


# ----- decoding ----------------------------------------------------------------------

_TO_AGENT = (OBSERVE, END_INTERVAL, STOP, SETUP)
_TO_ENV = (ACTION, INTERVAL_REPORT, FAILURE, HELLO, READY)
_BINARY_SIZES = {OBSERVE: _OBSERVATION.size, END_INTERVAL: _END_INTERVAL.size, STOP: 0, ACTION: _FORCE.size,
                 READY: 0}
_FIELDS: dict[int, tuple[str, ...]] = {
    SETUP: ("agents", "peers"), HELLO: ("agent", "pid", "port"), FAILURE: ("agent", "error"),
    INTERVAL_REPORT: ("interval", "report", "sent", "dropped"), PEER_HELLO: ("agent",),
}
_REPORT_FIELDS = ("selected", "feedback", "concentrations", "alpha", "beta", "new_ids", "alpha_parents",
                  "beta_parent", "new_actions")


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


def _number(kind: str, name: str, value: Any) -> float:
    return float(_typed(kind, name, value, (int, float)))


def _int_list(kind: str, name: str, value: Any) -> tuple[int, ...]:
    _typed(kind, name, value, list)
    return tuple(_typed(kind, name, v, int) for v in value)


def _decode_array(kind: str, name: str, value: Any, dtype: str) -> NDArray:
    """A 1-d array object of ``dtype`` (any length)."""
    _typed(kind, name, value, dict)
    if set(value) != {"dtype", "shape", "data"}:
        raise WireError(f"{kind}.{name} must be an array object with dtype, shape, data")
    if value["dtype"] != dtype:
        raise WireError(f"{kind}.{name} must have dtype {dtype!r}, got {value['dtype']!r}")
    shape = value["shape"]
    if not (isinstance(shape, list) and len(shape) == 1 and type(shape[0]) is int and shape[0] >= 0):
        raise WireError(f"{kind}.{name} must be 1-d, got shape {shape!r}")
    try:
        raw = base64.b64decode(_typed(kind, name, value["data"], str), validate=True)
    except (binascii.Error, ValueError) as exc:
        raise WireError(f"{kind}.{name}: bad base64 data: {exc}") from None
    if len(raw) != shape[0] * np.dtype(dtype).itemsize:
        raise WireError(f"{kind}.{name}: {len(raw)} data bytes for shape {shape} of {dtype}")
    return np.frombuffer(raw, dtype=dtype).astype(np.dtype(dtype).newbyteorder("="))


def _decode_report(value: Any) -> IntervalReport:
    kind = "IntervalReport.report"
    _typed("IntervalReport", "report", value, dict)
    if set(value) != set(_REPORT_FIELDS):
        raise WireError(f"{kind} fields wrong: expected {list(_REPORT_FIELDS)}, got {sorted(value)}")
    selected, beta_parent = value["selected"], value["beta_parent"]
    for name, item in (("selected", selected), ("beta_parent", beta_parent)):
        if item is not None:
            _typed(kind, name, item, int)
    actions = _typed(kind, "new_actions", value["new_actions"], list)
    new_actions = []
    for action in actions:
        if not (isinstance(action, list) and len(action) == 2
                and all(isinstance(p, list) and len(p) == 3 for p in action)):
            raise WireError(f"{kind}.new_actions must be a list of [[x, y, z], [x, y, z]], got {action!r}")
        new_actions.append(tuple(tuple(_number(kind, "new_actions", v) for v in phase) for phase in action))
    return IntervalReport(
        selected=selected, feedback=_typed(kind, "feedback", value["feedback"], int),
        concentrations=tuple(_decode_array(kind, "concentrations", value["concentrations"], "<f8").tolist()),
        alpha=_typed(kind, "alpha", value["alpha"], bool), beta=_typed(kind, "beta", value["beta"], bool),
        new_ids=_int_list(kind, "new_ids", value["new_ids"]),
        alpha_parents=_int_list(kind, "alpha_parents", value["alpha_parents"]),
        beta_parent=beta_parent, new_actions=tuple(new_actions),
    )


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
    peers = _typed("Setup", "peers", f["peers"], dict)
    return Setup(agents, {_typed("Setup", "peers", k, str): _port("Setup", "peers", v) for k, v in peers.items()})


def decode_to_env(payload: bytes) -> Hello | Ready | Action | ReportEnvelope | Failure:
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
    f = _parse_json(kind, body, "agent->env")
    if kind == INTERVAL_REPORT:
        sent = []
        for item in _typed("IntervalReport", "sent", f["sent"], list):
            try:
                sent.append(message_from_bytes(base64.b64decode(_typed("IntervalReport", "sent", item, str),
                                                                validate=True)))
            except (binascii.Error, ValueError) as exc:  # MessageError is a ValueError
                raise WireError(f"IntervalReport.sent holds a bad message: {exc}") from None
        dropped = _typed("IntervalReport", "dropped", f["dropped"], dict)
        return ReportEnvelope(
            _typed("IntervalReport", "interval", f["interval"], int), _decode_report(f["report"]), tuple(sent),
            {_typed("IntervalReport", "dropped", k, str): _typed("IntervalReport", "dropped", v, str)
             for k, v in dropped.items()},
        )
    if kind == FAILURE:
        return Failure(_typed("Failure", "agent", f["agent"], str), _typed("Failure", "error", f["error"], str))
    return Hello(_typed("Hello", "agent", f["agent"], str), _typed("Hello", "pid", f["pid"], int),
                 _port("Hello", "port", f["port"]))


def decode_peer_hello(payload: bytes) -> PeerHello:
    """Decodes the first frame of a neighbour link.

    Raises:
        WireError: anything but a well-formed ``PeerHello``.
    """
    kind, body = _kind(payload, (PEER_HELLO,), "neighbour handshake")
    return PeerHello(_typed("PeerHello", "agent", _parse_json(kind, body, "neighbour handshake")["agent"], str))
