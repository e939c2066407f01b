"""Integration tests of the relay as a link emulator: real processes over Zenoh."""

from __future__ import annotations

import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from ncs.config.build import make_links
from ncs.config.loading import load_config
from ncs.loop.simulation import simulate
from ncs.loop.tracefile import merge_trace, read_csv
from ncs.network.auth import RunSecret
from ncs.network.keys import RunKeys
from ncs.network.links import RecordingLink
from ncs.network.wire import Command, Control, Measurement, decode, encode
from ncs.runtime.edge import Edge
from ncs.runtime.session import ZenohOptions, free_port

pytestmark = pytest.mark.integration
ROOT = Path(__file__).resolve().parent.parent
IMPAIRED = ("--delay", "15ms", "--jitter", "5ms", "--loss", "10%")


def ncs(*args: str, timeout: float = 180.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "ncs.cli.app", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout)


def run_json(*args: str) -> dict:
    result = ncs("run", "--json", *args)
    assert result.returncode == 0, result.stdout + result.stderr
    return json.loads(result.stdout)


def distributed_trace(out: Path):
    config = load_config(out / "config.toml")
    return config, merge_trace(read_csv(out / "plant_trace.csv"), read_csv(out / "controller_log.csv"), config)


@pytest.mark.lockstep
@pytest.mark.parametrize("trigger", ["event", "time"])
def test_lockstep_over_impaired_links_reproduces_simulate(tmp_path: Path, trigger: str) -> None:
    out = tmp_path / "run"
    summary = run_json("--trigger", trigger, "--duration", "5", "--seed", "4", *IMPAIRED, "--out", str(out))
    config, trace = distributed_trace(out)
    reference = simulate(config, 4)
    assert trace.max_abs_difference(reference.trace) == 0.0
    for direction in ("uplink", "downlink"):
        relay, expected = summary["links"][direction]["relay"], reference.links[direction]
        assert (relay["sent"], relay["dropped"], relay["delivered"]) == \
            (expected["sent"], expected["dropped"], expected["delivered"])
        assert relay["drops_by_cause"].get("loss", 0) > 0
        # The monitor sees what crossed the wire: offers on tx, deliveries on rx.
        assert summary["links"][direction]["monitor"]["sent"] == relay["sent"]
        assert summary["links"][direction]["monitor"]["delivered"] == relay["delivered"]


@pytest.mark.lockstep
def test_event_and_time_triggered_runs_meet_the_same_fates(tmp_path: Path) -> None:
    runs = {}
    for trigger in ("event", "time"):
        out = tmp_path / trigger
        run_json("--trigger", trigger, "--duration", "5", "--seed", "2", *IMPAIRED, "--out", str(out))
        runs[trigger] = json.loads((out / "fates.json").read_text())
    event, periodic = runs["event"]["uplink"], runs["time"]["uplink"]
    assert 0 < len(event) < len(periodic)
    for mine, theirs in zip(event, periodic, strict=False):
        assert mine["index"] == theirs["index"]
        assert mine["delays"] == theirs["delays"]
        assert mine["cause"] == theirs["cause"]


@pytest.mark.lockstep
def test_replaying_a_fate_log_reproduces_the_run_bit_for_bit(tmp_path: Path) -> None:
    first, second = tmp_path / "first", tmp_path / "second"
    recorded = run_json("--trigger", "event", "--duration", "5", "--seed", "5", *IMPAIRED, "--out", str(first))
    # Another seed would draw other fates; the replayed log must win over them.
    replayed = run_json("--trigger", "event", "--duration", "5", "--seed", "5", "--replay-fates",
                        str(first / "fates.json"), "--out", str(second))
    # The summary says whose fates they were (it said only the scenario's network, found by a helper).
    assert (recorded["replayed_fates"], replayed["replayed_fates"]) == (None, str((first / "fates.json").resolve()))
    _, a = distributed_trace(first)
    _, b = distributed_trace(second)
    assert a.max_abs_difference(b) == 0.0
    assert json.loads((first / "fates.json").read_text())["uplink"] == \
        json.loads((second / "fates.json").read_text())["uplink"]


def test_in_process_replay_matches_recorded_fates() -> None:
    config = load_config(None, ['network.delay="15ms"', 'network.jitter="5ms"', 'network.loss="10%"',
                                "duration=5.0"])
    recording = {d: RecordingLink(m) for d, m in make_links(config.network, 1, 0).items()}
    original = simulate(config, 1, links=recording)
    from ncs.network.links import ReplayLink

    replayed = simulate(config, 1, links={d: ReplayLink(link.log) for d, link in recording.items()})
    assert original.trace.max_abs_difference(replayed.trace) == 0.0


@pytest.mark.alone  # it measures the relay's timing to the ms: beside another test it read 1.16 ms
def test_realtime_delay_measured_from_outside_the_relay(tmp_path: Path) -> None:
    """A test process stamps what it sends through a realtime relay and what comes back: the uplink
    holds 20 ms ± 5 ms, the downlink nothing, so the downlink's copies, sent in between, measure the
    path itself (two Zenoh hops, the relay's checks, its scheduler's wake-up) at the same moments."""
    import zenoh

    run_id = f"delay{int(time.time())}"
    keys = RunKeys(run_id)
    robot = keys.robot(0)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    own = ZenohOptions(None, (), (endpoint,))
    secret = RunSecret.generate()
    secret.save(tmp_path / "run.key")
    relay = subprocess.Popen([sys.executable, "-m", "ncs.cli.app", "relay", "--run-id", run_id, "--clock", "realtime",
                              "--set", "network.uplink.delay=0.02", "--set", "network.uplink.jitter=0.005",
                              "--set", 'network.uplink.distribution="normal"', "--connect", endpoint,
                              "--key-file", str(tmp_path / "run.key"), "--out", str(tmp_path),
                              "--record-fates", str(tmp_path / "fates.json")], cwd=ROOT,
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    arrivals: dict[str, dict[int, int]] = {"uplink": {}, "downlink": {}}
    sent: dict[str, dict[int, int]] = {"uplink": {}, "downlink": {}}
    try:
        with zenoh.open(own.build()) as session:
            tokens = [session.liveliness().declare_token(keys.alive(r)) for r in ("plant", "controller", "monitor")]
            statuses: list[bytes] = []
            session.declare_subscriber(keys.all_status, lambda s: statuses.append(s.payload.to_bytes()))
            for direction, key in (("uplink", robot.uplink_rx), ("downlink", robot.downlink_rx)):
                session.declare_subscriber(key, lambda s, got=arrivals[direction]:
                                           got.setdefault(decode(s.payload.to_bytes()).seq, time.time_ns()))
            # The test signs as the plant, the controller and the orchestrator would (ncs.runtime.edge).
            block = zenoh.CongestionControl.BLOCK
            up = Edge(secret, keys, "plant").wrap(session.declare_publisher(robot.uplink_tx, congestion_control=block),
                                                  robot.uplink_tx)
            down = Edge(secret, keys, "controller").wrap(
                session.declare_publisher(robot.downlink_tx, congestion_control=block), robot.downlink_tx)
            control = Edge(secret, keys, "orchestrator").wrap(
                session.declare_publisher(keys.command, congestion_control=block), keys.command)
            deadline = time.monotonic() + 30
            while not statuses and time.monotonic() < deadline:
                time.sleep(0.02)
            assert statuses, "the relay never said ready"
            control.put(encode(Control("start", time.time_ns())))
            for seq in range(400):
                sent["uplink"][seq] = time.time_ns()
                up.put(encode(Measurement(0, seq, seq, seq * 0.01, seq * 0.01, sent["uplink"][seq], (0.0, 0.0, 0.0),
                                          (0.0, 0.0, 0.0), True, 0.0, 0.0, 0.0, (0.0, 0.0))))
                time.sleep(0.0025)
                sent["downlink"][seq] = time.time_ns()
                down.put(encode(Command(0, seq, seq, seq, seq * 0.01, seq * 0.01, sent["downlink"][seq],
                                        sent["uplink"][seq], (0.0, 0.0))))
                time.sleep(0.0025)
            deadline = time.monotonic() + 5
            while sum(map(len, arrivals.values())) < 800 and time.monotonic() < deadline:
                time.sleep(0.02)
            control.put(encode(Control("stop", 0)))
            relay.wait(timeout=10)
            del tokens
    finally:
        if relay.poll() is None:
            relay.kill()
    one_way_ms = {d: [(arrivals[d][s] - sent[d][s]) / 1e6 for s in sent[d] if s in arrivals[d]] for d in sent}
    for direction, values in one_way_ms.items():
        assert len(values) == 400, (direction, relay.stdout.read().decode(errors="replace")[-2000:])
    held, path = statistics.median(one_way_ms["uplink"]), statistics.median(one_way_ms["downlink"])
    # What each uplink frame was held beyond the delay its fate drew, less the path measured by the
    # downlink frame sent 2.5 ms after it: the scheduler's lateness (the median of 400 draws of
    # 20 ± 5 ms alone strays by 0.3 ms, one standard error, from 20).
    drawn_ms = {record["index"]: record["delays"][0] * 1e3 for record in json.loads(
        (tmp_path / "fates.json").read_text())["uplink"]}
    assert sorted(drawn_ms) == list(range(400))
    late = [(arrivals["uplink"][s] - sent["uplink"][s]) / 1e6 - drawn_ms[s]
            - (arrivals["downlink"][s] - sent["downlink"][s]) / 1e6 for s in range(400)]
    print(f"\nrealtime relay, uplink 20 ms ± 5 ms normal: median one-way {held:.3f} ms (drawn "
          f"{statistics.median(drawn_ms.values()):.3f}); downlink (no delay) {path:.3f} ms; held beyond the "
          f"draw and the path: median {statistics.median(late):.3f} ms, p90 {np.percentile(late, 90):.3f} ms")
    # The downlink holds nothing: its path is well under the uplink's 20 ms. (Not an absolute bound: on
    # this VM the path alone took 1.2–2.7 ms in one hour and 5.7–9.4 ms in another, the relay's code
    # the same.)
    assert path < held / 2, (path, held)
    # At most 1 ms, or one more path where the path itself is slower than that: a held frame's delivery
    # is one more wake-up (the scheduler's timer) than the path's, and on a VM whose wake-ups are slow
    # both are (2–4.4 ms paths here on 21 December, their lateness 1.1–2.3 ms; 0.7–0.8 ms at ~2 ms).
    bound = max(1.0, path)
    assert abs(statistics.median(late)) <= bound, \
        f"median lateness {statistics.median(late):.2f} ms, expected at most {bound:.2f} ms"
    assert np.std(one_way_ms["uplink"]) > 2.0  # the jitter is there


@pytest.mark.lockstep
def test_a_shared_channel_behaves_the_same_distributed_and_in_process(tmp_path: Path) -> None:
    """Uplink and downlink share one 64 kbit/s medium: offers meet its queue in time order either way."""
    config_file = tmp_path / "air.toml"
    config_file.write_text('duration = 3.0\n[network]\ndelay = "5ms"\n[network.uplink]\nchannel = "air"\n'
                           '[network.downlink]\nchannel = "air"\n[[network.channels]]\nname = "air"\n'
                           'rate = "64kbit"\nqueue_limit = 5\n')
    out = tmp_path / "run"
    summary = run_json("--config", str(config_file), "--trigger", "time", "--out", str(out))
    config, trace = distributed_trace(out)
    reference = simulate(config, 0)
    assert trace.max_abs_difference(reference.trace) == 0.0
    for direction in ("uplink", "downlink"):
        relay = summary["links"][direction]["relay"]
        assert relay["drops_by_cause"]["queue"] == reference.links[direction]["drops_by_cause"]["queue"] > 0
        assert relay["delivered"] == reference.links[direction]["delivered"]


@pytest.mark.lockstep
def test_a_profile_named_on_the_command_line_reproduces_simulate(tmp_path: Path) -> None:
    # Every recorded profile runs through real processes in tests/test_golden.py; this is the
    # --profile flag of ncs run reaching them.
    profile = "lossy-bursty"
    out = tmp_path / profile
    run_json("--trigger", "time", "--duration", "3", "--seed", "1", "--profile", profile, "--out", str(out))
    config, trace = distributed_trace(out)
    assert config.network.profile == profile
    assert trace.max_abs_difference(simulate(config, 1).trace) == 0.0
