"""Separate hosts on one machine for the integration tests: Linux network namespaces joined by veth pairs.

Host ``name`` is the namespace ``ncs<pid>-<name>``, whose only link is a veth pair: ``eth0``
(``address``, x.x.x.2/30) inside, and its peer (``gateway``, x.x.x.1/30) in the root
namespace, where a router listens. A process started through :attr:`Host.wrapper` can reach
nothing else but its own namespace's loopback, and what it sends and receives passes the
veth, whose byte counters say so. Everything made is deleted on the way out, whatever
happens. The third byte of the addresses depends on the test's pid, so that two test runs
at once do not share a subnet.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import pytest


def ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True)


def unavailable() -> str | None:
    """Why namespaces cannot be made here (the skip reason), or None."""
    if shutil.which("ip") is None:
        return "the ip command (iproute2) is not installed"
    if os.geteuid() != 0:
        return "creating network namespaces needs root"
    probe = f"ncsprobe{os.getpid()}"
    try:
        ip("netns", "add", probe)
    except subprocess.CalledProcessError as exc:
        return f"ip netns add failed: {exc.stderr.decode().strip()}"
    ip("netns", "del", probe)
    return None


@dataclass(frozen=True)
class Host:
    """One namespace: its name, its veth's root-side end and both ends' addresses."""

    namespace: str
    veth: str
    address: str
    gateway: str

    @property
    def wrapper(self) -> tuple[str, ...]:
        """The command prefix that runs a command in this namespace (``ip`` execs it: same pid)."""
        return ("ip", "netns", "exec", self.namespace)

    def holds(self, pid: int) -> bool:
        """Whether process ``pid`` lives in this namespace."""
        return os.readlink(f"/proc/{pid}/ns/net") == f"net:[{os.stat(f'/run/netns/{self.namespace}').st_ino}]"

    def bytes_out(self) -> int:
        """Bytes this host sent over its veth so far (its peer's received bytes)."""
        return int(Path(f"/sys/class/net/{self.veth}/statistics/rx_bytes").read_text())

    def bytes_in(self) -> int:
        """Bytes this host received over its veth so far."""
        return int(Path(f"/sys/class/net/{self.veth}/statistics/tx_bytes").read_text())


@contextmanager
def hosts(names: Sequence[str], second_byte: int) -> Iterator[dict[str, Host]]:
    """A namespace per name, addressed in 10.<second_byte>.*.*; all deleted afterwards."""
    pid = os.getpid()
    base = (pid % 80) * 3
    made: list[Host] = []
    try:
        for i, name in enumerate(names):
            octet = base + i
            host = Host(f"ncs{pid}-{name}", f"vn{pid % 10000}{i}", f"10.{second_byte}.{octet}.2",
                        f"10.{second_byte}.{octet}.1")
            ip("netns", "add", host.namespace)
            made.append(host)
            ip("link", "add", host.veth, "type", "veth", "peer", "name", "eth0", "netns", host.namespace)
            ip("addr", "add", f"{host.gateway}/30", "dev", host.veth)
            ip("link", "set", host.veth, "up")
            ip("-n", host.namespace, "addr", "add", f"{host.address}/30", "dev", "eth0")
            ip("-n", host.namespace, "link", "set", "eth0", "up")
            ip("-n", host.namespace, "link", "set", "lo", "up")
        yield dict(zip(names, made, strict=False))
    finally:
        for host in made:
            subprocess.run(["ip", "link", "del", host.veth], capture_output=True)
            subprocess.run(["ip", "netns", "del", host.namespace], capture_output=True)


@contextmanager
def hosts_or_skip(names: Sequence[str], second_byte: int) -> Iterator[dict[str, Host]]:
    """:func:`hosts`, or the test skipped with the reason namespaces cannot be made here."""
    reason = unavailable()
    if reason:
        pytest.skip(reason)
    with hosts(names, second_byte) as made:
        yield made
