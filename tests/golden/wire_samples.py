"""A fixed set of tcp frames (every envelope kind, every message of run-seed0.jsonl) whose bytes
tests/test_golden.py compares with ``wire.hex``: the SelfEx wire format must not drift."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from selfex_marl.agents.link import Action, EndInterval, Failure, IntervalReport, Observe, Stop
from selfex_marl.distributed import wire
from selfex_marl.messaging.framing import encode_payload
from selfex_marl.messaging.messages import message_from_dict

HERE = Path(__file__).parent


def frames() -> list[bytes]:
    """The frames, in a fixed order."""
    messages = [message_from_dict(json.loads(line)) for line in (HERE / "run-seed0.jsonl").read_text().splitlines()]
    observation = np.linspace(-1.5, 2.25, 14)
    report = IntervalReport(
        selected=7, feedback=-1, concentrations=(0.5, 0.25, 1e-300), alpha=True, beta=True,
        new_ids=(50, 51), alpha_parents=(3,), beta_parent=4,
        new_actions=(((1.0, -2.0, 0.5), (0.0, 0.0, -1.0)), ((0.1, 0.2, 0.3), (0.4, 0.5, 0.6))),
    )
    envelopes = [
        Observe(observation), EndInterval(3, 0.125, 2.0, observation), Stop(),
        wire.Setup(("unit_0", "unit_1", "unit_2"), {"unit_0": ("127.0.0.1", 4000), "unit_2": ("10.0.0.2", 4002)},
                   3, {"repertoires": "pre.npz"}, True, 5.0),
        Action(np.array([1.0, -0.5, 0.25], dtype=np.float32)),
        wire.ReportEnvelope(5, report, tuple(messages[:3]), {"unit_2": "closed"}),
        wire.ReportEnvelope(0, IntervalReport()),
        Failure("unit_1", "boom"), wire.Hello("unit_1", 1234, "selfex", "127.0.0.1", 40000), wire.Ready(),
        wire.PeerHello("unit_0"), wire.Challenge("ab" * 16, "cd" * 32), wire.KeepAlive(),
    ]
    return [wire.encode(item) for item in envelopes] + [encode_payload(m.to_bytes()) for m in messages]


if __name__ == "__main__":
    (HERE / "wire.hex").write_text("".join(frame.hex() + "\n" for frame in frames()))
