"""The neighbour links: a live receiver refuses bad frames and goes on; waits are bounded."""

from __future__ import annotations

import asyncio
import struct
import time

import numpy as np
import pytest

from selfex_marl.agents.config import SelfExConfig
from selfex_marl.agents.link import Action, Failure, Observe
from selfex_marl.agents.lymphnode import Lymphnode
from selfex_marl.distributed.auth import peer_proof
from selfex_marl.distributed.connection import FrameConnection
from selfex_marl.distributed.handshake import greeting
from selfex_marl.distributed.process_pool import EnvLink
from selfex_marl.distributed.tcp_transport import HOST, PeerTimeout, TcpTransport
from selfex_marl.distributed.wire import PeerHello, Setup, decode_challenge, encode, is_keep_alive
from selfex_marl.messaging.bus import ChainTopology, Inbox
from selfex_marl.messaging.framing import FrameDecoder, encode_payload
from selfex_marl.messaging.messages import Stimulation, Suppression, message_from_bytes
from selfex_marl.runtime.pool import AgentLost

SECRET = bytes(range(32))  # the run's secret, as the environment would hand it over


def hello(caller: str, nonce: str, callee: str = "unit_1") -> PeerHello:
    """``caller``'s PeerHello to ``callee`` (in plaintext), with the proof of :data:`SECRET` over ``nonce``."""
    return PeerHello(caller, peer_proof(SECRET, nonce, "", caller, callee))


async def call(port: int) -> tuple[asyncio.StreamReader, asyncio.StreamWriter, str]:
    """Dials a neighbour listener on ``port`` as a raw stream; returns it and its Challenge's nonce."""
    reader, writer = await asyncio.open_connection(HOST, port)
    (length,) = struct.unpack(">I", await asyncio.wait_for(reader.readexactly(4), 5.0))
    return reader, writer, decode_challenge(await reader.readexactly(length)).nonce


def message_frame(message) -> bytes:
    """``message`` as one frame on a neighbour link."""
    return encode_payload(message.to_bytes())


async def read_messages(reader: asyncio.StreamReader, count: int, timeout: float) -> list:
    """Reads ``count`` framed messages from a raw stream (the decoder the connections use), skipping KeepAlives."""
    decoder, payloads = FrameDecoder(), []
    async with asyncio.timeout(timeout):
        while len(payloads) < count:
            data = await reader.read(65536)
            assert data, "the stream ended"
            payloads += [p for p in decoder.feed(data) if not is_keep_alive(p)]
    assert len(payloads) == count and decoder.pending == 0
    return [message_from_bytes(p) for p in payloads]


def signal(sender: str, receiver: str, interval: int = 0) -> Stimulation:
    return Stimulation(sender, receiver, interval, "signal", antibody=1, delta=0.5, antibody_count=50)


def reference_timer(delay: float):
    """Starts a timer of ``delay`` s on the running loop; returns a function giving how late it fired.

    A loaded machine delays every timer of the loop alike: a bound on another timer of the
    same delay, plus this lateness, holds however busy the machine is.
    """
    start, fired = time.monotonic(), []
    asyncio.get_running_loop().call_later(delay, lambda: fired.append(time.monotonic()))
    return lambda: fired[0] - start - delay if fired else 0.0


async def wait_for(condition, timeout: float = 2.0) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, "condition not met in time"
        await asyncio.sleep(0.01)


def test_malformed_unknown_and_oversized_frames_are_refused_and_the_receiver_still_serves():
    """unit_1 accepts unit_0 (the test) and dials unit_2 (the test's server)."""

    async def main():
        errors = []
        transport = TcpTransport("unit_1", SECRET, max_frame=4096, log=errors.append)
        port = await transport.listen()
        upper_links = []

        upper_nonce, challenge = greeting(SECRET, "")

        async def upper(reader, writer):  # plays unit_2: its Challenge, reads the PeerHello, then talks
            writer.write(challenge)
            upper_links.append((reader, writer))

        server = await asyncio.start_server(upper, HOST, 0)
        upper_port = server.sockets[0].getsockname()[1]
        lower_reader, lower_writer, nonce = await call(port)
        lower_writer.write(encode(hello("unit_0", nonce)))
        await transport.connect({"unit_2": (HOST, upper_port)}, ["unit_0"], timeout=2.0)

        # on the unit_0 link: each bad frame is refused, the link goes on
        unknown = bytearray(signal("unit_0", "unit_1").to_bytes())
        unknown[3] = 9  # the type code: neither Stimulation (1) nor Suppression (2)
        for bad in [b"{garbage", bytes(unknown), encode(hello("unit_0", nonce))[4:],
                    signal("unit_2", "unit_1").to_bytes(),  # forged sender on unit_0's link
                    signal("unit_0", "unit_3").to_bytes()]:  # not for unit_1
            lower_writer.write(encode_payload(bad))
        lower_writer.write(message_frame(signal("unit_0", "unit_1")))
        await lower_writer.drain()
        inbox = transport.inbox("unit_1")
        received = await inbox.take(0, "signal", 1, timeout=2.0)
        assert received == [signal("unit_0", "unit_1")]
        assert len(errors) == 5 and all("unit_1: refused a frame from unit_0" in e for e in errors)
        assert "malformed message" in errors[0] and "unknown message type code 9" in errors[1]
        assert "malformed message" in errors[2]  # a second handshake is not a message
        assert "from unit_2 to unit_1 on the link unit_0 -> unit_1" in errors[3]
        assert transport.lost == {}

        # on the unit_2 link: an oversized frame leaves the stream mid-frame, so that link closes
        (upper_reader, upper_writer), = upper_links
        assert (await upper_reader.readexactly(len(encode(hello("unit_1", upper_nonce, "unit_2")))))
        upper_writer.write(struct.pack(">I", 1 << 30))
        await upper_writer.drain()
        await wait_for(lambda: "unit_2" in transport.lost)
        assert "more than max_size=4096" in transport.lost["unit_2"]
        assert any("refused a frame from unit_2" in e and "closing the link" in e for e in errors)
        assert await upper_reader.read() == b""  # unit_1 closed it: unit_2 notices too

        # ...and unit_1 still serves unit_0, and drops (does not send) messages to unit_2
        for message in (Suppression("unit_1", "unit_2", 0, "amounts", amounts=(1.0,)), signal("unit_1", "unit_0")):
            await transport.deliver(message, message.to_bytes())
        assert struct.unpack(">I", await lower_reader.readexactly(4))[0] == len(signal("unit_1", "unit_0").to_bytes())
        lower_writer.write(message_frame(Suppression("unit_0", "unit_1", 0, "amounts", amounts=(0.5,))))
        await lower_writer.drain()
        assert len(await inbox.take(0, "amounts", 1, timeout=2.0)) == 1
        transport.close("test over")
        lower_writer.close()
        upper_writer.close()
        server.close()

    asyncio.run(main())


def test_a_stranger_is_refused_without_harm():
    async def main():
        errors = []
        transport = TcpTransport("unit_1", SECRET, handshake_timeout=0.3, log=errors.append)
        port = await transport.listen()
        connect = asyncio.ensure_future(transport.connect({}, ["unit_0"], timeout=3.0))
        replayed = None
        strangers = [  # each gets its own Challenge, the nonce it must prove itself for
            lambda nonce: hello("unit_7", nonce),  # not a neighbour
            lambda nonce: PeerHello("unit_0"),  # no proof
            lambda nonce: PeerHello("unit_0", peer_proof(b"x" * 32, nonce, "", "unit_0", "unit_1")),  # other secret
            lambda nonce: hello("unit_0", nonce, "unit_2"),  # a proof for another callee
            lambda nonce: replayed,  # a PeerHello copied from an earlier connection
            None,  # silent
        ]
        for n, stranger in enumerate(strangers, start=1):
            _, writer, nonce = await call(port)
            replayed = replayed or hello("unit_0", nonce)  # seen on the wire, never sent on this connection
            if stranger is not None:
                writer.write(encode(stranger(nonce)))
            await wait_for(lambda: len(errors) == n)
            writer.close()
        assert "'unit_7' is not an expected neighbour" in errors[0]
        assert all("a PeerHello as 'unit_0' without proof of this run's secret" in e for e in errors[1:5])
        assert "not linked within 0.3 s" in errors[5]
        _, writer, nonce = await call(port)
        writer.write(encode(hello("unit_0", nonce)))
        await asyncio.wait_for(connect, 2.0)  # the real neighbour still gets in
        transport.close("test over")
        writer.close()

    asyncio.run(main())


def test_a_neighbour_that_never_connects_fails_in_bounded_time_naming_it():
    async def main():
        transport = TcpTransport("unit_1", SECRET)
        await transport.listen()
        start = time.monotonic()
        with pytest.raises(PeerTimeout, match=r"unit_1: neighbour\(s\) \['unit_0'\] did not connect within 0.3 s"):
            await transport.connect({}, ["unit_0"], timeout=0.3)
        assert time.monotonic() - start < 1.0
        transport.close("test over")

    asyncio.run(main())


def test_the_env_link_refuses_bad_frames_and_reports_a_lost_agent():
    async def main():
        accepted = asyncio.get_running_loop().create_future()
        server = await asyncio.start_server(lambda r, w: accepted.set_result((r, w)), HOST, 0)
        _, connection = await asyncio.get_running_loop().create_connection(
            lambda: FrameConnection(max_size=4096), HOST, server.sockets[0].getsockname()[1])
        agent_reader, agent_writer = await accepted
        errors = []
        link = EnvLink("unit_3", connection, on_report=lambda *a: None, log=errors.append)
        force = np.array([0.0, 1.0, 0.0], np.float32)
        agent_writer.write(encode_payload(b"\x00\x01") + encode(Setup(("unit_3",), {}))
                           + encode(Failure("unit_4", "x")) + encode(Action(force)))
        reply = await asyncio.wait_for(link.replies.get(), 2.0)
        assert isinstance(reply, Action) and reply.force.tobytes() == force.tobytes()
        assert len(errors) == 3 and "unknown agent->env frame kind 4 (Setup)" in errors[1]
        assert "a Failure naming 'unit_4'" in errors[2]
        agent_writer.write(struct.pack(">I", 1 << 20))  # over max_frame
        lost = await asyncio.wait_for(link.replies.get(), 2.0)
        assert isinstance(lost, AgentLost) and "more than max_size=4096" in lost.reason
        assert "closing its link" in errors[3]
        assert await agent_reader.read() == b""  # the environment closed it
        link.close()
        agent_writer.close()
        server.close()

    asyncio.run(main())


def test_a_joined_unit_is_lost_for_a_command_it_leaves_unanswered_not_for_waiting_for_one():
    """The environment's side of the partition cascade: while it waits for a silent unit, the
    others, which answered everything, say nothing; that is no reason to lose them."""
    async def main():
        accepted = asyncio.get_running_loop().create_future()
        server = await asyncio.start_server(lambda r, w: accepted.set_result((r, w)), HOST, 0)
        _, connection = await asyncio.get_running_loop().create_connection(
            lambda: FrameConnection(), HOST, server.sockets[0].getsockname()[1])
        agent_reader, agent_writer = await accepted
        link = EnvLink("unit_3", connection, on_report=lambda *a: None, log=lambda line: None)
        link.answer_within(0.3)
        force = np.array([0.0, 1.0, 0.0], np.float32)
        observation = np.zeros(14)
        link.commands.put_nowait(Observe(observation))
        agent_writer.write(encode(Action(force)))
        assert isinstance(await asyncio.wait_for(link.replies.get(), 2.0), Action)
        await asyncio.sleep(0.6)  # owes nothing: waits for the next command
        link.commands.put_nowait(Observe(observation))  # and leaves it unanswered
        start, lag = time.monotonic(), reference_timer(0.3)
        lost = await asyncio.wait_for(link.replies.get(), 10.0)
        assert isinstance(lost, AgentLost) and lost.reason == "no reply within 0.3 s"
        assert 0.25 < time.monotonic() - start < 1.2 + lag()
        link.close()
        agent_writer.close()
        server.close()

    asyncio.run(main())


def test_a_connection_is_closed_after_its_idle_timeout_and_bad_handshakes_are_bounded():
    async def main():
        ends = []
        accepted = asyncio.get_running_loop().create_future()
        server = await asyncio.start_server(lambda r, w: accepted.set_result((r, w)), HOST, 0)
        _, connection = await asyncio.get_running_loop().create_connection(
            lambda: FrameConnection(idle_timeout=0.3), HOST, server.sockets[0].getsockname()[1])
        connection.set_handlers(lambda payload: None, ends.append)
        reader, writer = await accepted
        start, lag = time.monotonic(), reference_timer(0.3)
        assert await asyncio.wait_for(reader.read(), 10.0) == b""
        assert 0.25 < time.monotonic() - start < 1.2 + lag() and ends == ["no frame within 0.3 s"]
        writer.close()
        server.close()

    asyncio.run(main())


def test_inbox_discard_forgets_a_lost_senders_pending_messages():
    inbox = Inbox("unit_1")
    inbox.put(signal("unit_0", "unit_1"))
    inbox.put(signal("unit_2", "unit_1"))
    inbox.put(Stimulation("unit_2", "unit_1", 0, "amounts", amounts=(1.0,)))
    assert inbox.discard("unit_2") == 2 and inbox.discard("unit_2") == 0
    assert asyncio.run(inbox.take(0, "signal", 1, timeout=1.0)) == [signal("unit_0", "unit_1")]


def test_drop_neighbour_keeps_the_other_edge_and_the_cycle(pre):
    rng = np.random.default_rng(0)
    node = Lymphnode("unit_1", pre.repertoires[1], ChainTopology(["unit_0", "unit_1", "unit_2"]), SelfExConfig(), rng)
    before = node.affinities_towards("unit_0"), node.affinities_from("unit_0")
    node.drop_neighbour("unit_2")
    assert node.neighbours == ("unit_0",)
    np.testing.assert_array_equal(node.affinities_towards("unit_0"), before[0])
    np.testing.assert_array_equal(node.affinities_from("unit_0"), before[1])
    for read in (node.affinities_towards, node.affinities_from):
        with pytest.raises(ValueError, match="'unit_2' is not a neighbour"):
            read("unit_2")
    with pytest.raises(ValueError, match="'unit_2' is not a neighbour"):
        node.drop_neighbour("unit_2")
    node.select_initial([1.0, 0.0, 0.0, 0.0])
    node.evaluate(0.1)
    assert [m.receiver for m in node.signals(0)] == ["unit_0"]


def test_a_silent_neighbour_is_dropped_after_the_bus_timeout_and_the_node_carries_on(pre):
    """unit_1 between a neighbour that goes silent mid-exchange (unit_0) and one that answers (unit_2)."""
    from selfex_marl.agents.link import EndInterval
    from selfex_marl.agents.unit_agents import SelfExAgent
    from selfex_marl.distributed.agent_process import LossTolerantMailbox
    from selfex_marl.messaging.bus import MessageBus

    async def main():
        transport = TcpTransport("unit_1", SECRET, log=lambda line: None)
        port = await transport.listen()
        ends = {}
        for neighbour in ("unit_0", "unit_2"):
            reader, writer, nonce = await call(port)
            writer.write(encode(hello(neighbour, nonce)))
            ends[neighbour] = (reader, writer)
        await transport.connect({}, ["unit_0", "unit_2"], timeout=2.0)
        bus = MessageBus(["unit_0", "unit_1", "unit_2"], timeout=0.3, transport=transport)
        chain = ChainTopology(["unit_0", "unit_1", "unit_2"])
        node = Lymphnode("unit_1", pre.repertoires[1], chain, SelfExConfig(), np.random.default_rng(0))
        agent = SelfExAgent("unit_1", node)
        mailbox = LossTolerantMailbox(bus.mailbox("unit_1"), transport, 0.3, agent.neighbour_lost)
        agent.connect(mailbox)
        observation = np.zeros(14)
        observation[0], observation[13] = 1.0, 1.0
        agent.act(observation)
        m = node.antibody_count
        for neighbour in ("unit_0", "unit_2"):  # both signal...
            ends[neighbour][1].write(message_frame(Stimulation(neighbour, "unit_1", 0, "signal", antibody=0, delta=0.1,
                                                              antibody_count=50)))
        _, writer = ends["unit_2"]  # ...but only unit_2 sends its amounts
        for kind in (Stimulation, Suppression):
            writer.write(message_frame(kind("unit_2", "unit_1", 0, "amounts", amounts=(0.01,) * m)))
        start, lag = time.monotonic(), reference_timer(0.3)
        report = await asyncio.wait_for(agent.end_interval(EndInterval(0, 0.2, 1.0, observation)), 10.0)
        assert 0.3 <= time.monotonic() - start < 1.2 + lag()  # bounded by the bus timeout
        assert report.selected is not None and node.neighbours == ("unit_2",)
        assert mailbox.take_dropped() == {"unit_0": "silent for 0.3 s in interval 0 round 'amounts'"}
        assert mailbox.neighbours == ("unit_2",)
        reader, _ = ends["unit_0"]
        got = await read_messages(reader, 3, timeout=1.0)  # unit_1's signal and amounts...
        assert [g.round for g in got] == ["signal", "amounts", "amounts"]
        rest = FrameDecoder().feed(await reader.read())  # ...then it closed the link: unit_0 notices too
        assert all(is_keep_alive(p) for p in rest)
        # the next interval goes on with unit_2 alone
        writer.write(message_frame(Suppression("unit_2", "unit_1", 1, "signal", antibody=1, delta=0.3,
                                              antibody_count=50)))
        for kind in (Stimulation, Suppression):
            writer.write(message_frame(kind("unit_2", "unit_1", 1, "amounts", amounts=(0.02,) * node.antibody_count)))
        agent.act(observation)
        await asyncio.wait_for(agent.end_interval(EndInterval(1, 0.1, 1.0, observation)), 2.0)
        assert mailbox.take_dropped() == {}
        transport.close("test over")
        for _, w in ends.values():
            w.close()

    asyncio.run(main())


def test_a_unit_waiting_for_a_silent_neighbour_is_not_dropped_by_its_other_neighbour():
    """The timeout cascade along a chain, without namespaces: unit_2 goes silent (its link carries
    nothing, as a stopped or cut-off unit's); unit_1 waits the silence timeout for it before it
    sends its next round, then wakes late, as on a loaded machine; unit_0 waits for that round
    from nearly the same moment, and must not drop unit_1, whose KeepAlives say it is alive."""
    from selfex_marl.distributed.agent_process import LossTolerantMailbox
    from selfex_marl.messaging.bus import MessageBus

    silence, late = 1.0, 0.3
    chain = ["unit_0", "unit_1", "unit_2"]

    def amounts(sender: str, receiver: str) -> Stimulation:
        return Stimulation(sender, receiver, 0, "amounts", amounts=(0.5,))

    async def main():
        transports = {a: TcpTransport(a, SECRET, log=lambda line: None) for a in chain}
        ports = {a: await t.listen() for a, t in transports.items()}
        await asyncio.gather(*(transports[a].connect({higher: (HOST, ports[higher]) for higher in chain[i + 1:i + 2]},
                                                     chain[max(i - 1, 0):i], timeout=5.0) for i, a in enumerate(chain)))
        lost = {"unit_0": [], "unit_1": []}  # unit_2 only listens: it never sends a frame
        mailboxes = {a: LossTolerantMailbox(MessageBus(chain, timeout=silence, transport=transports[a]).mailbox(a),
                                            transports[a], silence, lost[a].append) for a in lost}

        async def unit_0():
            mailbox = mailboxes["unit_0"]
            await mailbox.send(signal("unit_0", "unit_1"))
            await mailbox.receive(0, "signal")
            await mailbox.send(amounts("unit_0", "unit_1"))
            return await mailbox.receive(0, "amounts")  # unit_1 sends them only after its wait for unit_2

        async def unit_1():
            mailbox = mailboxes["unit_1"]
            for neighbour in ("unit_0", "unit_2"):
                await mailbox.send(signal("unit_1", neighbour))
            start = time.monotonic()
            await mailbox.receive(0, "signal")  # unit_2's never comes
            waited = time.monotonic() - start
            await asyncio.sleep(late)  # a late wake-up
            await mailbox.send(amounts("unit_1", "unit_0"))
            await mailbox.receive(0, "amounts")
            return waited

        lag = reference_timer(silence)
        got, waited = await asyncio.wait_for(asyncio.gather(unit_0(), unit_1()), 10.0)
        assert lost == {"unit_0": [], "unit_1": ["unit_2"]}
        assert [m.sender for m in got] == ["unit_1"] and mailboxes["unit_0"].neighbours == ("unit_1",)
        assert mailboxes["unit_1"].take_dropped() == {"unit_2": "silent for 1 s in interval 0 round 'signal'"}
        assert silence <= waited < silence + 0.5 + lag()  # the silent one is still dropped in time
        for transport in transports.values():
            transport.close("test over")

    asyncio.run(main())
