"""Hosts for the tests: Linux network namespaces on one bridge, each with its own address.

A :class:`Hosts` is a hub namespace holding a bridge (address ``10.77.0.1``, where the
fault proxies listen) and one namespace per host, joined to the bridge by a veth pair.
A process runs on a host by ``ip netns exec``; a thread of this process moves to the hub
by ``setns`` (:meth:`Hosts.enter_hub`), so a :class:`~tests.distributed.fault_proxy.FaultProxy`
runs in the test process. Needs ``CAP_SYS_ADMIN`` and ``CAP_NET_ADMIN`` (root here and on
CI): :func:`netns_unavailable` says why not where they are missing.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import shutil
import subprocess
import sys
from collections.abc import Iterator, Sequence

HUB_ADDRESS = "10.77.0.1"
_CLONE_NEWNET = 0x40000000


def _setns(path: str) -> None:
    """Moves the calling thread into the network namespace that ``path`` names."""
    with open(path) as handle:
        if ctypes.CDLL(None, use_errno=True).setns(handle.fileno(), _CLONE_NEWNET) != 0:
            raise OSError(ctypes.get_errno(), f"setns into {path} failed")


def _ip(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30)


def netns_unavailable() -> str | None:
    """Why network namespaces cannot be made here (None: they can), tried, not guessed from the uid."""
    if not sys.platform.startswith("linux") or shutil.which("ip") is None:
        return "needs Linux with the ip command (iproute2)"
    probe = f"selfex-probe-{os.getpid()}"
    made = _ip("netns", "add", probe)
    if made.returncode != 0:
        return f"cannot make a network namespace here (CAP_SYS_ADMIN?): {made.stderr.strip()}"
    try:
        veth = _ip("-n", probe, "link", "add", "a0", "type", "veth", "peer", "name", "b0")
        if veth.returncode != 0:
            return f"cannot make a veth pair here (CAP_NET_ADMIN?): {veth.stderr.strip()}"
    finally:
        _ip("netns", "delete", probe)
    return None


class Hosts:
    """A bridge and hosts on it; :meth:`close` removes them all (their processes must be gone)."""

    def __init__(self, names: Sequence[str]) -> None:
        self.prefix = f"sx{os.getpid()}"
        self.hub = f"{self.prefix}-hub"
        self.addresses: dict[str, str] = {}
        self._made: list[str] = []
        try:
            self._make(self.hub)
            self._check("-n", self.hub, "link", "add", "br0", "type", "bridge")
            self._check("-n", self.hub, "addr", "add", f"{HUB_ADDRESS}/24", "dev", "br0")
            self._check("-n", self.hub, "link", "set", "br0", "up")
            for i, name in enumerate(names):
                self.add(name, f"10.77.0.{10 + i}")
        except BaseException:
            self.close()
            raise

    def _check(self, *args: str) -> None:
        done = _ip(*args)
        if done.returncode != 0:
            raise RuntimeError(f"ip {' '.join(args)}: {done.stderr.strip()}")

    def _make(self, namespace: str) -> None:
        self._check("netns", "add", namespace)
        self._made.append(namespace)
        self._check("-n", namespace, "link", "set", "lo", "up")

    def namespace(self, name: str) -> str:
        return f"{self.prefix}-{name}"

    def add(self, name: str, address: str) -> None:
        """Adds host ``name`` at ``address`` (/24), its veth's other end on the bridge."""
        namespace, port = self.namespace(name), f"v{len(self.addresses)}"
        self._make(namespace)
        self._check("-n", namespace, "link", "add", "eth0", "type", "veth", "peer", "name", port, "netns", self.hub)
        self._check("-n", namespace, "addr", "add", f"{address}/24", "dev", "eth0")
        self._check("-n", namespace, "link", "set", "eth0", "up")
        self._check("-n", self.hub, "link", "set", port, "master", "br0")
        self._check("-n", self.hub, "link", "set", port, "up")
        self.addresses[name] = address

    def command(self, name: str, argv: Sequence[str]) -> list[str]:
        """``argv`` run on host ``name``."""
        return ["ip", "netns", "exec", self.namespace(name), *argv]

    def enter_hub(self) -> None:
        """Moves the calling thread (only it) into the hub's network namespace."""
        _setns(f"/run/netns/{self.hub}")

    @contextlib.contextmanager
    def in_hub(self) -> Iterator[None]:
        """The calling thread in the hub's network namespace for the block, then back in its own."""
        home = os.open("/proc/thread-self/ns/net", os.O_RDONLY)
        try:
            self.enter_hub()
            yield
        finally:
            _setns(f"/proc/self/fd/{home}")
            os.close(home)

    def close(self) -> None:
        for namespace in reversed(self._made):
            _ip("netns", "delete", namespace)
        self._made.clear()
