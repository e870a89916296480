"""Faults injected into a tcp run: ``selfex run --transport tcp --inject-fault kill:unit_4@3``."""

from __future__ import annotations

import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

FAULT_KINDS = ("kill",)
"""``kill``: SIGKILL the agent's process just before the first phase of the interval."""

_FAULT_PATTERN = re.compile(r"(?P<kind>[a-z]+):(?P<agent>[A-Za-z_][\w]*)@(?P<interval>-?\d+)")


@dataclass(frozen=True, slots=True)
class Fault:
    """One fault to inject."""

    kind: str
    """One of :data:`FAULT_KINDS`."""
    agent: str
    """The agent it hits, e.g. ``"unit_4"``."""
    interval: int
    """The interval at whose start it happens (0 = before the first observation)."""

    def to_dict(self) -> dict[str, object]:
        """The event as the run's JSON lists it under ``faults``."""
        return {"agent": self.agent, "interval": self.interval, "kind": self.kind}


def parse_fault(text: str) -> Fault:
    """Parses ``KIND:AGENT@INTERVAL``, e.g. ``kill:unit_4@3``.

    Raises:
        ValueError: not of that form, or an unknown kind.
    """
    match = _FAULT_PATTERN.fullmatch(text.strip())
    if match is None:
        raise ValueError(f"--inject-fault {text!r}: expected KIND:AGENT@INTERVAL, e.g. kill:unit_4@3")
    if match["kind"] not in FAULT_KINDS:
        raise ValueError(f"--inject-fault {text!r}: unknown fault kind {match['kind']!r}; known: {list(FAULT_KINDS)}")
    return Fault(match["kind"], match["agent"], int(match["interval"]))


def check_faults(faults: Iterable[Fault], agents: Sequence[str], intervals: int) -> tuple[Fault, ...]:
    """Checks that every fault hits an agent of the run, inside the run, at most once per agent.

    Raises:
        ValueError: naming the fault and what is wrong with it.
    """
    faults = tuple(faults)
    for fault in faults:
        spec = f"{fault.kind}:{fault.agent}@{fault.interval}"
        if fault.agent not in agents:
            raise ValueError(
                f"--inject-fault {spec}: no agent {fault.agent!r}; the agents are {agents[0]}..{agents[-1]}")
        if not 0 <= fault.interval < intervals:
            raise ValueError(
                f"--inject-fault {spec}: interval must be in 0..{intervals - 1} for a {intervals}-interval run")
    killed = [f.agent for f in faults if f.kind == "kill"]
    twice = sorted({a for a in killed if killed.count(a) > 1})
    if twice:
        raise ValueError(f"--inject-fault: {twice} killed more than once")
    return faults
