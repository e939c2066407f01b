"""Across hosts: the README's fleet recipe with hosts A, B and C in three Linux network namespaces.

The README's "Across hosts" block is run as written but for its addresses, each host in a
folder of its own (holding its copy of the key and the scenario, and its own ``runs/fleet``):
host A's lines (robots 0 and 1) in one namespace, host B's (robots 2 and 3) in another, host
C's (the relay and the monitor) in a third (:mod:`tests.netns`), and the router's and ``ncs
start``'s in the root namespace, where the router listens on the end of each host's veth
pair and on loopback. Each process of a host is checked to live in its namespace, and each
veth to have carried at least the data-plane bytes its host's processes put (or, for the
relay's host, took in); ``ncs start`` has the files only because they were served to it. The
lockstep fleet's every per-robot count, the shared channel's counters and the metrics must
then equal those of the same fleet run by ``ncs run --robots 4`` on loopback, and those of
``ncs simulate`` in one process, and each robot's trace the loopback run's byte for byte.
"""

from __future__ import annotations

import json
import re
import shlex
import shutil
import subprocess
import time
from pathlib import Path

import pytest

from ncs.runtime.session import free_port
from tests import netns
from tests.cli_helpers import invoke_ok, ncs_env, stop_all

pytestmark = [pytest.mark.integration, pytest.mark.lockstep]
ROOT = Path(__file__).resolve().parent.parent
NAMESPACED = ("A", "B", "C")
#: What must be equal between runs, per robot (the relay's counts per direction, the monitor's, the loop's).
ROBOT_FIGURES = ("uplink", "downlink", "receivers", "n_updates", "iae_ss", "iac_ss", "in_ultimate_set")


def readme_recipe() -> list[tuple[str, str]]:
    """The command lines of the README's "Across hosts" block, each with its host ("" before the first)."""
    text = (ROOT / "README.md").read_text()
    block = re.search(r"```bash\n(.*?)```", text[text.index("### Across hosts"):], re.S)
    assert block is not None
    host, lines = "", []
    for line in block.group(1).splitlines():
        heading = re.match(r"# (?:host (\w+)|(any) host)\b", line)
        if heading:
            host = heading.group(1) or heading.group(2)
            continue
        command = line.split("#", 1)[0].strip()
        if command:
            lines.append((host, command))
    return lines


def placed(command: str, host: str, hosts: dict[str, netns.Host], port: int) -> list[str]:
    """``command`` of ``host`` here: HOST_R is the router's address as that host reaches it, and the router
    listens on every veth's root end and on loopback."""
    listen = " ".join(f"--listen tcp/{address}:{port}"
                      for address in (*(h.gateway for h in hosts.values()), "127.0.0.1"))
    router = hosts[host].gateway if host in hosts else "127.0.0.1"
    argv = shlex.split(command.replace("--listen tcp/0.0.0.0:7447", listen).replace("HOST_R:7447", f"{router}:{port}"))
    return [*hosts[host].wrapper, *argv] if host in hosts else argv


def _ncs(*args: object) -> dict:
    """``ncs ARGS… --json`` in this process (no interpreter to start), its JSON."""
    return json.loads(invoke_ok(*args, "--json").stdout)


def _moved_in(host: netns.Host, pid: int, timeout: float = 20.0) -> bool:
    """Whether process ``pid`` is in ``host``'s namespace within ``timeout`` (``ip netns exec`` moves
    itself there, then becomes the command it runs)."""
    deadline = time.monotonic() + timeout
    while not host.holds(pid):
        if time.monotonic() > deadline:
            return False
        time.sleep(0.02)
    return True


@pytest.fixture
def hosts():
    with netns.hosts_or_skip(NAMESPACED, 214) as made:
        yield made


def robot_figures(summary: dict) -> list[dict]:
    return [{name: robot[name] for name in ROBOT_FIGURES} for robot in summary["robots"]]


def test_a_fleet_split_over_hosts_through_a_router_is_the_loopback_fleet(tmp_path: Path, hosts) -> None:
    lines = readme_recipe()
    assert {host for host, _ in lines} == {"", "R", *NAMESPACED, "any"}
    port = free_port()
    folders = {host: tmp_path / (host or "setup") for host, _ in lines}
    for folder in folders.values():
        folder.mkdir()
    started: dict[str, list[tuple[str, subprocess.Popen]]] = {}
    background: list[subprocess.Popen] = []
    router: list[subprocess.Popen] = []
    summary: dict = {}
    sent_out = {host: host_.bytes_out() for host, host_ in hosts.items()}
    sent_in = {host: host_.bytes_in() for host, host_ in hosts.items()}
    try:
        for host, line in lines:
            argv, here = placed(line, host, hosts, port), folders[host]
            if host == "":  # the key and the scenario, then copied to every host
                done = subprocess.run(line, shell=True, cwd=here, env=ncs_env(), capture_output=True, text=True,
                                      timeout=60)
                assert done.returncode == 0, done.stderr
                for folder in folders.values():
                    for name in ("fleet.key", "fleet.toml"):
                        if (here / name).is_file() and folder != here:
                            shutil.copy2(here / name, folder / name)
            elif host == "R":
                router.append(subprocess.Popen(argv, cwd=here, env=ncs_env(), text=True, stdout=subprocess.PIPE,
                                               stderr=subprocess.STDOUT))
                first = router[0].stdout.readline()
                assert first.startswith("router: listening on"), first + router[0].stdout.read()
            elif host == "any":
                collect = argv[1] == "start"
                done = subprocess.run([*argv, *(["--json"] if collect else [])], cwd=here, env=ncs_env(),
                                      capture_output=True, text=True, timeout=120)
                logs = [f"{p}:\n{p.read_text()}" for p in tmp_path.glob("*/*.log")]
                assert done.returncode == 0, f"{line}\n{done.stderr}\n" + "\n".join(logs)
                if collect:
                    summary = json.loads(done.stdout)
                else:
                    assert "fleet" in done.stdout
            else:
                log = open(here / f"{argv[argv.index('ncs') + 1]}-{len(background)}.log", "wb")  # noqa: SIM115
                child = subprocess.Popen(argv, cwd=here, env=ncs_env(), stdout=log, stderr=subprocess.STDOUT)
                log.close()  # the child has its own copy
                background.append(child)
                started.setdefault(host, []).append((argv[argv.index("ncs") + 1], child))
                assert _moved_in(hosts[host], child.pid), f"{argv}: not in namespace {hosts[host].namespace}"
        for child in background:
            assert child.wait(timeout=40) == 0, [p.read_text() for p in tmp_path.glob("*/*.log")]
    finally:
        stop_all(background + router)
    assert {host: sorted(name for name, _ in children) for host, children in started.items()} == {
        "A": ["fleet-controller", "fleet-plant"], "B": ["fleet-controller", "fleet-plant"],
        "C": ["fleet-monitor", "fleet-relay"]}
    # The data plane crossed each veth: hosts A and B put their robots' measurements and commands on it
    # (the monitor's bytes on their tx keys), host C's relay took every robot's in.
    put = [sum(robot["monitor"][d]["bytes"] for d in ("uplink", "downlink")) for robot in summary["robots"]]
    assert min(put) > 0
    assert hosts["A"].bytes_out() - sent_out["A"] > put[0] + put[1]
    assert hosts["B"].bytes_out() - sent_out["B"] > put[2] + put[3]
    assert hosts["C"].bytes_in() - sent_in["C"] > sum(put)

    # Each host wrote only its own processes' files; ncs start's folder has them all, served to it.
    collected = folders["any"] / "runs" / "fleet"
    assert not (folders["A"] / "runs" / "fleet" / "robots" / "r2").exists()
    for robot, host in enumerate("AABB"):
        for name in ("plant_trace.csv", "controller_log.csv"):
            served = folders[host] / "runs" / "fleet" / "robots" / f"r{robot}" / name
            assert (collected / "robots" / f"r{robot}" / name).read_bytes() == served.read_bytes()
    assert (collected / "relay_report.json").read_bytes() == \
        (folders["C"] / "runs" / "fleet" / "relay_report.json").read_bytes()
    # The monitor on host C, told no K, found every worker by its token and counted until each was done
    # or gone (a client's withdrawn token may overtake its "done" through the router; the count then
    # ended on quiet): never on the cap, waiting for a writer that never was.
    drain = json.loads((collected / "monitor_report.json").read_text())["drain"]
    assert drain["writers"] == ["controller-w0", "controller-w1", "plant-w0", "plant-w1", "relay"], drain
    assert drain["ended"] in ("done", "gone"), drain

    scenario = folders["any"] / "fleet.toml"
    loopback = _ncs("run", "--robots", "4", "--robots-per-process", "2", "--config", scenario, "--seed", "0",
                    "--out", tmp_path / "loopback")
    for robot in range(4):
        trace = f"robots/r{robot}/trace.csv"
        assert (collected / trace).read_bytes() == (tmp_path / "loopback" / trace).read_bytes()
    simulated = _ncs("simulate", "--config", scenario, "--seed", "0")
    assert summary["kind"] == loopback["kind"] == "fleet" and summary["clock"] == "lockstep"
    assert [robot["robot"] for robot in summary["robots"]] == [0, 1, 2, 3]
    assert summary["network_profile"] == "wifi-fleet" and summary["trigger"] == "event"
    assert summary["channel"]["air"]["frames"] > 0
    assert robot_figures(summary) == robot_figures(loopback) == robot_figures(simulated)
    assert [r["monitor"] for r in summary["robots"]] == [r["monitor"] for r in loopback["robots"]]
    assert summary["channel"] == loopback["channel"] == simulated["channel"]
    assert summary["fleet"] == loopback["fleet"] == simulated["fleet"]
