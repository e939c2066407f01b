"""Attacks from an outside Zenoh client beside real runs: nothing gets in, nothing changes.

An attacker (:mod:`tests.attacker`) runs the router the run's processes connect to, and from
a client session of its own floods every key with malformed frames, forges commands,
measurements, starts, stops and statuses, and replays what it captured, while the run goes.
"""

from __future__ import annotations

import contextlib
import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ncs.config.loading import load_config
from ncs.loop.simulation import simulate
from ncs.loop.tracefile import merge_trace, read_csv
from ncs.network.keys import RunKeys
from ncs.runtime.session import ZenohOptions, free_port

pytestmark = pytest.mark.integration
ROOT = Path(__file__).resolve().parent.parent
COUNTERS = ("sent", "delivered", "dropped", "duplicated", "reordered", "corrupted", "rejected", "bytes",
            "in_flight", "bytes_delivered", "drops_by_cause")


def attacked_run(tmp_path: Path, *args: str, flood: int = 0) -> tuple[dict, dict]:
    """``ncs run`` through the attacker's router; the run's summary and what the attacker put."""
    port = free_port()
    attacker = subprocess.Popen([sys.executable, "-m", "tests.attacker", str(port), "--flood", str(flood)],
                                cwd=ROOT, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert attacker.stdout.readline().strip() == "ready"
        client = tmp_path / "client.json5"
        client.write_text(json.dumps({"mode": "client", "connect": {"endpoints": [f"tcp/127.0.0.1:{port}"]},
                                      "scouting": {"multicast": {"enabled": False}}}))
        result = subprocess.run([sys.executable, "-m", "ncs.cli.app", "run", "--json", "--zenoh-config", str(client),
                                 "--out", str(tmp_path / "run"), *args], cwd=ROOT, capture_output=True, text=True,
                                timeout=180)
        put = json.loads(attacker.stdout.readline())  # it stops attacking once the plant is done
        with contextlib.suppress(BrokenPipeError):
            attacker.stdin.write("\n")
            attacker.stdin.flush()
        assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
        return json.loads(result.stdout), put
    finally:
        if attacker.poll() is None:
            attacker.kill()
        attacker.wait()


def rejected(summary: dict, role: str) -> dict:
    return summary["processes"][role]["rejected"]


@pytest.mark.alone  # the flood takes a core
def test_a_lockstep_run_under_attack_is_the_clean_run(tmp_path: Path) -> None:
    summary, put = attacked_run(tmp_path, "--trigger", "time", "--duration", "10", "--seed", "3",
                                "--profile", "lossy-bursty", flood=10_000)
    # The attacker found the run's key prefix (the run directory's id with a random suffix).
    assert put["run_id"].startswith(summary["run_id"] + "-") and put["put"]["forged"] > 0 and put["put"]["replayed"] > 0
    out = tmp_path / "run"
    config = load_config(out / "config.toml")
    trace = merge_trace(read_csv(out / "plant_trace.csv"), read_csv(out / "controller_log.csv"), config)
    clean = simulate(config, 3)
    assert trace.max_abs_difference(clean.trace) == 0.0  # bit for bit the clean run
    for direction in ("uplink", "downlink"):
        relay = summary["links"][direction]["relay"]
        assert {k: relay[k] for k in COUNTERS} == {k: clean.links[direction][k] for k in COUNTERS}
        monitor = summary["links"][direction]["monitor"]
        assert (monitor["sent"], monitor["bytes"]) == (relay["sent"], relay["bytes"])
        assert monitor["delivered"] == relay["delivered"]
    assert summary["receivers"] == clean.receivers
    # The attack was seen, counted apart, at every receiver.
    for role in ("plant", "controller", "relay", "monitor", "orchestrator"):
        assert rejected(summary, role)["total"] > 0, role
    # The flood stops when the plant is done, and the attacker's puts may be dropped by Zenoh under load
    # (its client uses the default congestion control): the unit fuzz tests put 10,000 to every handler;
    # here thousands must have reached the plant's edge and been refused there.
    flooded = put["put"]["flooded"]
    assert flooded > 1_000
    assert rejected(summary, "plant")["by_key"]["data/r0/downlink/rx"]["auth"] >= 1_000
    assert rejected(summary, "monitor")["total"] >= 4 * 1_000


@pytest.mark.alone  # beside another realtime run, its controller missed measurements the relay delivered
def test_a_realtime_run_under_attack_applies_no_forged_frame(tmp_path: Path) -> None:
    summary, put = attacked_run(tmp_path, "--clock", "realtime", "--duration", "5", "--trigger", "event")
    assert put["put"]["forged"] > 0
    plant, controller = summary["processes"]["plant"], summary["processes"]["controller"]
    # Everything the plant took in came from the relay, which forwarded only the controller's commands.
    downlink = summary["links"]["downlink"]["relay"]
    # The answer to the last measurement may still be on its way to the relay when the run stops.
    sent = controller["counters"]["commands_sent"]
    assert summary["receivers"]["plant"]["received"] <= downlink["delivered"]
    assert sent - 1 <= downlink["delivered"] <= sent
    # The last measurement the relay forwarded may still be on its way when the realtime run stops.
    delivered = summary["links"]["uplink"]["relay"]["delivered"]
    assert delivered - 1 <= summary["receivers"]["controller"]["received"] <= delivered
    assert summary["links"]["uplink"]["monitor"]["sent"] == plant["counters"]["measurements_sent"]
    assert rejected(summary, "plant")["by_key"]["data/r0/downlink/rx"]["auth"] > 0
    assert rejected(summary, "controller")["by_key"]["data/r0/uplink/rx"]["auth"] > 0
    assert summary["latency_ms"]["max"] < 1000
    # Every command the plant applied, sample by sample, is one the controller sent (to the bit), or
    # the zero command of a fault's failsafe: no forged frame reached the wheels.
    out = tmp_path / "run"
    applied, answers = read_csv(out / "plant_trace.csv"), read_csv(out / "controller_log.csv")
    commands = set(zip(answers["v"].tolist(), answers["omega"].tolist(), strict=True)) | {(0.0, 0.0)}
    assert plant["counters"]["saturated"] == 0
    assert set(zip(applied["v"].tolist(), applied["omega"].tolist(), strict=True)) <= commands
    # And every measurement the controller answered is one the plant sent, in its order: the i-th
    # measurement (meas_seq i) is the plant's i-th transmitted sample. No forged measurement steered it.
    # (Not IAE_ss against the in-process run: realtime latency moves the events, and a flood's load
    # with them: 10 % above to 29 % below were measured in attacked runs that met both checks.)
    sent_k = applied["k"][applied["transmit"].astype(bool)].astype(int).tolist()
    answered = list(zip(answers["meas_seq"].astype(int).tolist(), answers["k"].astype(int).tolist(), strict=True))
    assert answered and all(seq < len(sent_k) and sent_k[seq] == k for seq, k in answered), answered[:5]


def test_a_second_process_of_a_role_in_a_live_run_refuses_to_start(tmp_path: Path) -> None:
    from ncs.network.auth import RunSecret

    key = tmp_path / "run.key"
    RunSecret.generate().save(key)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    common = ["-m", "ncs.cli.app", "relay", "--run-id", "twice", "--key-file", str(key), "--out", str(tmp_path)]
    first = subprocess.Popen([sys.executable, *common, "--listen", endpoint], cwd=ROOT, stdout=subprocess.PIPE,
                             stderr=subprocess.STDOUT, text=True)
    try:
        import zenoh

        # Its instance token is up (it then waits for its peers): seen from a session of our own.
        with zenoh.open(ZenohOptions(None, (endpoint,), ()).build()) as session:
            deadline = time.monotonic() + 30
            while not any(reply.ok is not None
                          for reply in session.liveliness().get(RunKeys("twice").instance("relay"), timeout=1.0)):
                assert time.monotonic() < deadline and first.poll() is None, "the first relay's token never came"
                time.sleep(0.05)
        second = subprocess.run([sys.executable, *common, "--connect", endpoint], cwd=ROOT, capture_output=True,
                                text=True, timeout=60)
        assert second.returncode == 2
        (line,) = second.stderr.strip().splitlines()
        assert line == f"error: relay: run twice already has a live relay (pid {first.pid}); expected a new run id"
    finally:
        first.kill()
        first.wait()


def run_beside_tokens(tmp_path: Path, tokens: list[str], *args: str) -> dict:
    """``ncs run --json ARGS…`` through a router on which an outsider holds liveliness ``tokens``; its summary."""
    import zenoh

    port = free_port()
    with zenoh.open(ZenohOptions("router", (), (f"tcp/127.0.0.1:{port}",)).build()) as router:
        declared = [router.liveliness().declare_token(key) for key in tokens]
        client = tmp_path / "client.json5"
        client.write_text(json.dumps({"mode": "client", "connect": {"endpoints": [f"tcp/127.0.0.1:{port}"]},
                                      "scouting": {"multicast": {"enabled": False}}}))
        result = subprocess.run([sys.executable, "-m", "ncs.cli.app", "run", "--json", "--trigger", "time",
                                 "--duration", "1", *args, "--zenoh-config", str(client),
                                 "--out", str(tmp_path / "run")],
                                cwd=ROOT, capture_output=True, text=True, timeout=180)
        for token in declared:
            token.undeclare()
    assert result.returncode == 0, result.stderr[-3000:]
    return json.loads(result.stdout)


@pytest.mark.lockstep
def test_hundreds_of_liveliness_tokens_keep_no_run_from_starting(tmp_path: Path) -> None:
    """zenoh's default reply channel holds 256 replies, and a liveliness query with more never
    returned: 257 outsiders' tokens (which need no key) matching ``alive/*`` kept every run from
    starting. 300 on every run's alive keys and 300 on its instance keys must not."""
    tokens = [key for i in range(300) for key in (f"ncs/*/alive/z{i}", f"ncs/*/instance/*/{i}-1")]
    summary = run_beside_tokens(tmp_path, tokens, "--robots", "2")
    assert summary["fleet"]["total"]["n_updates"] == 2 * 101


@pytest.mark.lockstep
def test_a_wildcard_liveliness_token_keeps_no_run_from_starting(tmp_path: Path) -> None:
    """One token on ``ncs/**`` matches every run's instance and alive keys; a run must still start."""
    summary = run_beside_tokens(tmp_path, ["ncs/**", "ncs/*/instance/*/*", "ncs/*/alive/*"])
    assert summary["n_updates"] == 101
