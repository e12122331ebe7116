"""Hosts on one machine: Linux network namespaces joined by a bridge (issue 14).

Each host is a namespace with one interface ``eth0`` at ``198.18.0.<i+1>/24`` (RFC 2544's
benchmarking range, so nothing can be mistaken for a real network) and a route for
multicast (DDS discovery) on it; the hosts' veth ends meet on a bridge in a namespace of
its own, so the machine's own network is never touched. A command runs on a host through
``ip netns exec``. Everything made is removed on exit, also when the body raises, and
:func:`remove_stale` clears what a killed run left behind. Needs root and ``ip``.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from collections.abc import Sequence

__all__ = ["VirtualHosts", "can_make_hosts", "remove_stale", "PREFIX"]

PREFIX = "dhros"  # every namespace this module makes starts with it
SUBNET = "198.18.0"


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], check=check, capture_output=True, text=True, timeout=30)


def can_make_hosts() -> str | None:
    """``None`` when namespaces can be made here, else the reason they cannot."""
    if os.geteuid() != 0:
        return "network namespaces need root"
    if shutil.which("ip") is None:
        return "the ip command (iproute2) is not installed"
    probe = f"{PREFIX}probe{os.getpid()}"
    made = _ip("netns", "add", probe, check=False)
    if made.returncode != 0:
        return f"ip netns add failed: {made.stderr.strip()}"
    _ip("netns", "del", probe, check=False)
    return None


def remove_stale(prefix: str = PREFIX) -> list[str]:
    """Delete every namespace whose name starts with ``prefix``; return their names."""
    listed = _ip("netns", "list", check=False).stdout.split("\n")
    stale = [line.split()[0] for line in listed if line.startswith(prefix)]
    for name in stale:
        _ip("netns", "del", name, check=False)
    return stale


class VirtualHosts:
    """Hosts ``names`` (e.g. ``["bench", "control"]``) as namespaces on one bridge.

    Use as a context manager; ``address(host)``, ``exec_prefix(host)``, ``link(host, up)``.
    """

    def __init__(self, names: Sequence[str]) -> None:
        if not names or len(set(names)) != len(names) or len(names) > 200:
            raise ValueError(f"hosts: need 1 to 200 distinct names, got {list(names)}")
        self.names = list(names)
        tag = f"{os.getpid() % 100000}"
        self._switch = f"{PREFIX}{tag}sw"
        self._namespaces = {name: f"{PREFIX}{tag}h{i}" for i, name in enumerate(self.names)}

    def __enter__(self) -> VirtualHosts:
        try:
            _ip("netns", "add", self._switch)
            _ip("-n", self._switch, "link", "add", "br0", "type", "bridge")
            _ip("-n", self._switch, "link", "set", "br0", "up")
            for index, name in enumerate(self.names):
                self._add_host(index, self._namespaces[name])
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _add_host(self, index: int, namespace: str) -> None:
        port = f"p{index}"
        _ip("netns", "add", namespace)
        _ip("-n", self._switch, "link", "add", port, "type", "veth", "peer", "name", "eth0",
            "netns", namespace)
        _ip("-n", self._switch, "link", "set", port, "master", "br0")
        _ip("-n", self._switch, "link", "set", port, "up")
        _ip("-n", namespace, "addr", "add", f"{SUBNET}.{index + 1}/24", "dev", "eth0")
        _ip("-n", namespace, "link", "set", "eth0", "up")
        _ip("-n", namespace, "link", "set", "lo", "up")
        _ip("-n", namespace, "route", "add", "224.0.0.0/4", "dev", "eth0")  # DDS discovery multicast

    def close(self) -> None:
        """Delete every namespace made (their veth ends go with them)."""
        for namespace in [*self._namespaces.values(), self._switch]:
            _ip("netns", "del", namespace, check=False)

    def address(self, host: str) -> str:
        """IPv4 address of ``host`` on the bridge."""
        return f"{SUBNET}.{self.names.index(host) + 1}"

    def exec_prefix(self, host: str) -> list[str]:
        """Command prefix that runs a program on ``host``."""
        return ["ip", "netns", "exec", self._namespaces[host]]

    def link(self, host: str, up: bool) -> None:
        """Bring ``host``'s link to the bridge down (a cable pulled) or back up."""
        index = self.names.index(host)
        _ip("-n", self._switch, "link", "set", f"p{index}", "up" if up else "down")

    def namespaces(self) -> list[str]:
        """Names of the namespaces made (for checks that nothing is left behind)."""
        return [*self._namespaces.values(), self._switch]
