"""Separate hosts: each process in its own Linux network namespace, joined by veth pairs.

Host h (plant, controller, relay, monitor) lives in a namespace of its own (:mod:`tests.netns`),
whose veth's other end stays in the root namespace with the orchestrator, whose session is a
Zenoh router; every process is a client of it. Skipped, with the reason, where namespaces
cannot be made (no root, no ``ip``).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from ncs.config.loading import load_config
from ncs.runtime.session import ZenohOptions, free_port
from ncs.runtime.supervisor import ROLES, RunRequest, run_distributed
from tests import netns

pytestmark = [pytest.mark.integration, pytest.mark.lockstep]


@pytest.fixture
def hosts():
    with netns.hosts_or_skip(ROLES, 213) as made:
        yield {role: (host.namespace, host.gateway) for role, host in made.items()}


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
