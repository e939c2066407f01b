"""Separate hosts: each process in its own Linux network namespace, joined by veth pairs.

Host h (plant, controller, relay, monitor) lives in namespace ``ncs<pid>-<h>`` with address
10.213.<i>.2/30 on a veth whose other end, 10.213.<i>.1, stays in the root namespace with
the orchestrator, whose session is a Zenoh router; every process is a client of it.
Skipped, with the reason, where namespaces cannot be made (no root, no
``ip``).
"""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest

from ncs.config.loading import load_config
from ncs.runtime.session import ZenohOptions, free_port
from ncs.runtime.supervisor import ROLES, RunRequest, run_distributed

pytestmark = pytest.mark.integration


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True)


def _can_make_namespaces() -> str | None:
    if shutil.which("ip") is None:
        return "the ip command (iproute2) is not installed"
    if os.geteuid() != 0:
        return "creating network namespaces needs root"
    probe = f"ncsprobe{os.getpid()}"
    try:
        _ip("netns", "add", probe)
    except subprocess.CalledProcessError as exc:
        return f"ip netns add failed: {exc.stderr.decode().strip()}"
    _ip("netns", "del", probe)
    return None


@pytest.fixture
def hosts():
    reason = _can_make_namespaces()
    if reason:
        pytest.skip(reason)
    made: list[tuple[str, str]] = []
    addresses: dict[str, tuple[str, str]] = {}
    try:
        for i, role in enumerate(ROLES, start=1):
            ns, veth = f"ncs{os.getpid()}-{role[:4]}", f"vn{os.getpid() % 10000}{i}"
            _ip("netns", "add", ns)
            made.append((ns, veth))
            _ip("link", "add", veth, "type", "veth", "peer", "name", "eth0", "netns", ns)
            host_side, ns_side = f"10.213.{i}.1", f"10.213.{i}.2"
            _ip("addr", "add", f"{host_side}/30", "dev", veth)
            _ip("link", "set", veth, "up")
            _ip("-n", ns, "addr", "add", f"{ns_side}/30", "dev", "eth0")
            _ip("-n", ns, "link", "set", "eth0", "up")
            _ip("-n", ns, "link", "set", "lo", "up")
            addresses[role] = (ns, host_side)
        yield addresses
    finally:
        for ns, veth in made:
            subprocess.run(["ip", "link", "del", veth], capture_output=True)
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)


def test_processes_on_separate_hosts_give_the_same_counts(tmp_path: Path, hosts) -> None:
    port = free_port()
    config = load_config(overrides=["duration=20.0"])
    own = ZenohOptions("router", (), tuple(f"tcp/{host}:{port}" for _, host in hosts.values()))
    request = RunRequest(
        config, 0, "lockstep", tmp_path / "netns", own,
        wrappers={role: ("ip", "netns", "exec", ns) for role, (ns, _) in hosts.items()},
        child_zenoh={role: ZenohOptions("client", (f"tcp/{host}:{port}",), ())
                     for role, (_, host) in hosts.items()},
    )
    separate = run_distributed(request)
    local = run_distributed(RunRequest(config, 0, "lockstep", tmp_path / "local", ZenohOptions()))
    assert separate["n_updates"] == local["n_updates"] > 0
    for direction in ("uplink", "downlink"):
        for counter in ("relay", "monitor"):
            assert separate["links"][direction][counter] == local["links"][direction][counter]
            assert separate["links"][direction][counter]["sent"] == separate["n_updates"]
    assert separate["iae_ss"] == local["iae_ss"]
