"""Integration tests: plant, controller, relay and monitor as real processes over Zenoh."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from ncs.config.loading import load_config
from ncs.loop.simulation import simulate
from ncs.loop.tracefile import merge_trace, read_csv

pytestmark = pytest.mark.integration
ROOT = Path(__file__).resolve().parent.parent


def ncs(*args: str, timeout: float = 180.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "ncs.cli.app", *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=timeout)


def run_json(*args: str, timeout: float = 180.0) -> dict:
    result = ncs("run", "--json", *args, timeout=timeout)
    assert result.returncode == 0, result.stdout + result.stderr
    return json.loads(result.stdout)


def leftover_processes(run_dir: Path) -> list[str]:
    """Processes whose command line names this run's directory (children of ncs run)."""
    out = subprocess.run(["pgrep", "-af", str(run_dir)], capture_output=True, text=True).stdout
    return [line for line in out.splitlines() if "pgrep" not in line]


@pytest.mark.lockstep
def test_lockstep_ideal_link_reproduces_simulate(tmp_path: Path) -> None:
    out = tmp_path / "run"
    summary = run_json("--trigger", "event", "--seed", "3", "--out", str(out))
    config = load_config(out / "config.toml")
    distributed = merge_trace(read_csv(out / "plant_trace.csv"), read_csv(out / "controller_log.csv"), config)
    reference = simulate(config, 3).trace
    assert distributed.t.shape == reference.t.shape
    assert distributed.max_abs_difference(reference) <= 1e-12
    assert summary["n_updates"] == int(np.count_nonzero(reference.transmit))
    # The monitor counted on after the stop until each writer was done (or gone: a token's withdrawal
    # may overtake its "done"), never to the cap.
    drain = json.loads((out / "monitor_report.json").read_text())["drain"]
    assert drain["writers"] == ["controller", "plant", "relay"] and drain["ended"] in ("done", "gone"), drain


@pytest.mark.lockstep
def test_paper_scenario_counted_on_the_wire(tmp_path: Path) -> None:
    result = ncs("compare", "--json", "--out", str(tmp_path / "cmp"), timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    payload = json.loads(result.stdout)
    time_run, event_run = payload["time"], payload["event"]
    for direction in ("uplink", "downlink"):
        for counter in ("relay", "monitor"):
            assert time_run["links"][direction][counter]["sent"] == 5001
            assert time_run["links"][direction][counter]["delivered"] == 5001
            assert event_run["links"][direction][counter]["sent"] == event_run["n_updates"]
            assert event_run["links"][direction][counter]["dropped"] == 0
        assert (event_run["links"][direction]["monitor"]["bytes"]
                == event_run["links"][direction]["relay"]["bytes"])
    assert time_run["n_updates"] == 5001
    assert event_run["n_updates"] <= 0.06 * 5001
    assert payload["reduction"] >= 0.94
    assert (tmp_path / "cmp" / "compare.json").is_file()


def test_realtime_run_reports_jitter_and_latency(tmp_path: Path) -> None:
    summary = run_json("--clock", "realtime", "--duration", "5", "--out", str(tmp_path / "rt"))
    assert summary["n_samples"] == 501
    lateness = summary["tick_lateness_ms"]
    assert lateness["n"] == 501
    assert lateness["p50"] is not None and lateness["p99"] is not None
    assert 0 <= lateness["p50"] <= lateness["p99"]
    latency = summary["latency_ms"]
    # One latency per command the plant took, and every measurement answered but those sent just
    # before the end: the plant stops at its last sample, and an answer on its way then is not taken
    # (4 % of samples transmit, so about one run in 25 sends at the last one). None missed longer
    # than the fault deadline (0.5 s), or the plant would have reported a fault.
    assert latency["n"] == summary["receivers"]["plant"]["received"] > 0
    processes = json.loads((tmp_path / "rt" / "summary.json").read_text())["processes"]
    assert processes["plant"]["faults"] == []
    trace = read_csv(tmp_path / "rt" / "plant_trace.csv")
    at_the_end = int(trace["transmit"][trace["t"] > trace["t"][-1] - 0.5].sum())
    assert 0 <= summary["n_updates"] - latency["n"] <= at_the_end
    assert 0 < latency["p50"] < 1000
    # The run took about its simulated duration in wall time, not less.
    assert 5.0 <= summary["wall_s"] < 10.0
    assert summary["links"]["uplink"]["monitor"]["sent"] == summary["n_updates"]
    assert processes["plant"]["cpus"] == sorted(os.sched_getaffinity(0))  # not pinned unless asked
    # The monitor counted on after the stop until plant, controller and relay were done (or gone).
    assert json.loads((tmp_path / "rt" / "monitor_report.json").read_text())["drain"]["ended"] in ("done", "gone")


ZENOH_ROUTER = """
import sys, json, time, zenoh
port = int(sys.argv[1])
conf = zenoh.Config()
conf.insert_json5("mode", '"router"')
conf.insert_json5("scouting/multicast/enabled", "false")
conf.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
counts = {}
with zenoh.open(conf) as session:
    def seen(sample):
        key = str(sample.key_expr)
        counts[key] = counts.get(key, 0) + 1
    sub = session.declare_subscriber("ncs/*/data/**", seen)
    print("ready", flush=True)
    sys.stdin.readline()
    print(json.dumps(counts), flush=True)
"""


def test_client_mode_through_a_router_with_an_outside_subscriber(tmp_path: Path) -> None:
    from ncs.runtime.session import free_port

    port = free_port()
    router = subprocess.Popen([sys.executable, "-c", ZENOH_ROUTER, str(port)], stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, text=True)
    try:
        assert router.stdout.readline().strip() == "ready"
        config = tmp_path / "client.json5"
        config.write_text(json.dumps({"mode": "client", "connect": {"endpoints": [f"tcp/127.0.0.1:{port}"]},
                                      "scouting": {"multicast": {"enabled": False}}}))
        summary = run_json("--trigger", "event", "--duration", "10", "--zenoh-config", str(config),
                           "--out", str(tmp_path / "client"))
        router.stdin.write("\n")
        router.stdin.flush()
        counts = json.loads(router.stdout.readline())
    finally:
        router.kill()
        router.wait()
    by_suffix = {key.split("/data/", 1)[1]: n for key, n in counts.items()}
    n = summary["n_updates"]
    assert n > 0
    assert by_suffix == {"r0/uplink/tx": n, "r0/uplink/rx": n, "r0/downlink/tx": n, "r0/downlink/rx": n}


@pytest.mark.parametrize("clock", ["lockstep", "realtime"])
@pytest.mark.parametrize("victim", ["plant", "controller", "relay", "monitor"])
def test_killing_any_process_fails_fast_and_leaves_nothing(tmp_path: Path, victim: str, clock: str) -> None:
    out = tmp_path / f"kill-{victim}"
    cmd = [sys.executable, "-m", "ncs.cli.app", "run", "--json", "--trigger", "time", "--clock", clock,
           "--duration", "30", "--out", str(out)]
    parent = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        # Wait until the run is under way: the plant has written trace rows.
        trace = out / "plant_trace.csv"
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            if trace.exists() and trace.stat().st_size > 2000:
                break
            assert parent.poll() is None, parent.communicate()
            time.sleep(0.05)
        else:
            pytest.fail("the run never started")
        pids = subprocess.run(["pgrep", "-f", f"cli.process_app {victim} .*{out}"], capture_output=True,
                              text=True).stdout.split()
        assert len(pids) == 1, pids
        os.kill(int(pids[0]), signal.SIGKILL)
        killed = time.monotonic()
        _, stderr = parent.communicate(timeout=10)
        elapsed = time.monotonic() - killed
    finally:
        if parent.poll() is None:
            parent.kill()
    assert parent.returncode != 0
    assert elapsed <= 5.0
    assert f"process '{victim}'" in stderr
    time.sleep(0.2)
    assert leftover_processes(out) == []


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two CPUs to separate the monitor")
def test_lockstep_puts_the_loop_on_one_cpu_and_the_monitor_on_another(tmp_path: Path) -> None:
    summary = run_json("--trigger", "time", "--duration", "1", "--out", str(tmp_path / "run"))
    processes = json.loads((tmp_path / "run" / "summary.json").read_text())["processes"]
    loop = {tuple(processes[r]["cpus"]) for r in ("plant", "relay", "controller")}
    assert len(loop) == 1 and len(next(iter(loop))) == 1
    assert processes["monitor"]["cpus"] != processes["plant"]["cpus"]
    # Sharing a CPU, the loop's processes do not preempt each other on every put.
    assert {processes[r]["policy"] for r in ("plant", "relay", "controller")} == {"batch"}
    assert processes["monitor"]["policy"] == "other"
    # Their Zenoh transmit threads write to the sockets from the monitor's CPU (ncs.runtime.threads).
    for role in ("plant", "relay", "controller"):
        assert processes[role]["tx_cpus"] == processes["monitor"]["cpus"]
        moved = processes[role]["tx_threads"]
        assert moved and all(name.startswith("tx-") and cpus == processes["monitor"]["cpus"]
                             for name, cpus in moved.items()), (role, moved)
    assert processes["monitor"]["tx_cpus"] is None and processes["monitor"]["tx_threads"] == {}
    assert summary["links"]["uplink"]["monitor"]["sent"] == 101


def test_no_pin_loop_leaves_the_processes_where_the_system_puts_them(tmp_path: Path) -> None:
    run_json("--trigger", "time", "--duration", "1", "--no-pin-loop", "--out", str(tmp_path / "run"))
    processes = json.loads((tmp_path / "run" / "summary.json").read_text())["processes"]
    allowed = sorted(os.sched_getaffinity(0))
    children = ("plant", "controller", "relay", "monitor")
    assert set(processes) == {*children, "orchestrator"}
    assert all(processes[r]["cpus"] == allowed and processes[r]["policy"] == "other" for r in children)
    assert all(processes[r]["tx_cpus"] is None and processes[r]["tx_threads"] == {} for r in children)


def test_a_process_that_fails_after_its_report_fails_the_run(tmp_path: Path) -> None:
    out = tmp_path / "run"
    (out / "fates.json").mkdir(parents=True)  # the relay cannot write its fate log there
    result = ncs("run", "--json", "--duration", "1", "--out", str(out))
    assert result.returncode != 0
    assert "relay" in result.stderr
    assert not leftover_processes(out)


@pytest.mark.lockstep
def test_run_listens_on_its_listen_endpoint_and_its_processes_connect_there(tmp_path: Path) -> None:
    # Every process used to get the same --listen, so all but the first failed to bind it.
    from ncs.runtime.session import free_port

    endpoint = f"tcp/0.0.0.0:{free_port()}"
    summary = run_json("--duration", "2", "--listen", endpoint, "--out", str(tmp_path / "run"))
    reference = run_json("--duration", "2", "--out", str(tmp_path / "default"))
    assert summary["n_updates"] == reference["n_updates"] and summary["messages"] == reference["messages"]
