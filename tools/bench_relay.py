"""How fast the relay forwards, with impairments on (issue 13, must-show 9: at least 50,000 messages/s).

    .venv/bin/python tools/bench_relay.py [--messages 100000] [--profile lossy-bursty] [--rounds 3]
    .venv/bin/python tools/bench_relay.py --lockstep     # the lockstep relay's own work per step

The relay of a realtime run, given a stream of valid, authenticated measurements of one robot on
its uplink as fast as they come, prints two figures per round, best of the rounds:

- ``relay code``: the relay's own work per frame, in one thread: the edge's admission (size and
  MAC), the wire checks, the link model's fate, the rx frame (re-encoded, bits flipped where its
  fate says), its signature, and a put on a publisher that only counts. A frame whose fate has a
  delay is handed to the relay's scheduler thread, as in a run; the figure counts until the last
  delivery is out.
- ``through Zenoh``: the same relay in its own Zenoh session, as ``ncs relay`` runs it (each sample
  handled in Zenoh's callback); a sender session puts the measurements (congestion control BLOCK)
  and a receiver session counts what arrives on the rx key. Sender, relay and receiver share this
  process and its two cores, so this is a floor for three separate processes.
- ``relay process``: the same, with the relay in a child process of its own (a Python process
  and its GIL, as ``ncs relay`` runs), the sender and the receiver in this one.
- ``validating forwarder``: that child doing only what any relay of this testbed must do per
  frame (the edge's admission with its MAC check, decoding and validating the frame, a signed
  put), with no link model: the floor of a relay written in Python.
- ``bare forwarder`` and ``bare forwarder, hand-off``: Zenoh's own floor in the same three
  sessions, with the relay replaced by a callback that puts each payload on the rx key at once
  (no checks, no link model), or hands it to a thread that puts it (as the relay's scheduler
  does for a delayed frame). What the relay adds is the gap between these and ``through Zenoh``.

The link is the profile's uplink (loss, jitter, duplication, corruption as the profile sets
them) with its delay and jitter scaled down by ``--delay-scale`` so that a round of 10⁵ frames
takes seconds, not the profile's hours of wall clock at 100 Hz.
"""

from __future__ import annotations

import argparse
import socket
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ncs.config.build import make_links
from ncs.config.loading import load_config
from ncs.network.auth import RunSecret, Signer
from ncs.network.keys import RunKeys
from ncs.network.wire import Measurement, encode
from ncs.runtime.edge import Edge, Rejections
from ncs.runtime.process import ProcessRuntime
from ncs.runtime.relay import RelayProcess, Scheduler
from ncs.runtime.session import ZenohOptions

DT = 0.01


def measurements(count: int, wall_ns: int) -> list[bytes]:
    """``count`` valid measurements of robot 0, one per sample."""
    return [encode(Measurement(0, k, k, k * DT, k * DT, wall_ns + k, (0.1, 0.2, 0.3), (0.0, 0.0, 0.0), True,
                               0.3, 0.1, 0.0, (0.0, 0.0))) for k in range(count)]


def links_of(profile: str, delay_scale: float):
    """The relay's links (the profile's uplink, delay and jitter scaled; an ideal downlink) and the uplink's config."""
    config = load_config(None, [f'network.profile="{profile}"'])
    uplink = config.network.uplink
    scaled = uplink.model_copy(update={"delay": uplink.delay * delay_scale, "jitter": uplink.jitter * delay_scale})
    network = config.network.model_copy(update={"uplink": scaled})
    ideal = load_config(None, []).network
    return {"uplink": make_links(network, 1, 0)["uplink"], "downlink": make_links(ideal, 1, 0)["downlink"]}, scaled


class CountingPublisher:
    def __init__(self) -> None:
        self.count = 0

    def put(self, frame: bytes, attachment: bytes | None = None) -> None:
        self.count += 1


class CodeOnlyRuntime:
    """Just enough of a process runtime for the relay: keys, the edge, counting publishers."""

    def __init__(self, secret: RunSecret, keys: RunKeys) -> None:
        self.keys = keys
        self.rejections = Rejections(keys)
        self.edge = Edge(secret, keys, "relay", self.rejections)
        self.publishers: dict[str, CountingPublisher] = {}

    def declare_publisher(self, key: str):
        publisher = self.publishers[key] = CountingPublisher()
        return self.edge.wrap(publisher, key)


def relay_code(count: int, profile: str, delay_scale: float) -> tuple[float, dict]:
    secret, keys = RunSecret.generate(), RunKeys("bench")
    links, _ = links_of(profile, delay_scale)
    runtime = CodeOnlyRuntime(secret, keys)
    relay = RelayProcess(runtime, links, "realtime", DT)
    relay._up_pub = runtime.declare_publisher(keys.robot(0).uplink_rx)
    relay._down_pub = runtime.declare_publisher(keys.robot(0).downlink_rx)
    key = keys.robot(0).uplink_tx
    sign = Signer(secret, key, "plant", time.time_ns).sign
    frames = [(frame, sign(frame)) for frame in measurements(count, time.time_ns())]
    admit, on_message = runtime.edge.admit, relay.on_message
    scheduler = relay.scheduler
    assert isinstance(scheduler, Scheduler)
    scheduler.start()
    relay.t0_ns = time.time_ns()
    start = time.perf_counter()
    for frame, tag in frames:
        if admit(key, len(frame), frame, tag):
            on_message(key, frame)
    counters = relay.counters["uplink"]
    sink = runtime.publishers[keys.robot(0).uplink_rx]
    while True:  # until the scheduler has put every copy it holds
        with relay.lock:
            if counters.report()["in_flight"] == 0:
                break
        time.sleep(0.0005)
    elapsed = time.perf_counter() - start
    scheduler.close()
    scheduler.join(timeout=2)
    assert relay.failure is None, relay.failure
    return count / elapsed, {"forwarded": sink.count, "rejected": runtime.rejections.total,
                             **{k: v for k, v in counters.report().items() if k in ("sent", "delivered", "dropped",
                                                                                   "duplicated", "corrupted")}}


def lockstep_step_us(steps: int) -> float:
    """The lockstep relay's own work per time-triggered step, without Zenoh, in µs: the measurement
    (admitted, checked, forwarded to the controller) and the controller's command (admitted,
    checked, forwarded to the plant, then the plant's grant), on the default ideal network."""
    from ncs.core.grid import sample_time
    from ncs.network.wire import Command

    secret, keys = RunSecret.generate(), RunKeys("bench")
    runtime = CodeOnlyRuntime(secret, keys)
    relay = RelayProcess(runtime, make_links(load_config(None, []).network, 1, 0), "lockstep", DT, 0, steps + 1)
    robot = keys.robot(0)
    relay._up_pub = runtime.declare_publisher(robot.uplink_rx)
    relay._down_pub = runtime.declare_publisher(robot.downlink_rx)
    relay._grant_pub = runtime.declare_publisher(robot.grant)
    wall_ns = time.time_ns()
    sign_up = Signer(secret, robot.uplink_tx, "plant", time.time_ns).sign
    sign_down = Signer(secret, robot.downlink_tx, "controller", time.time_ns).sign
    commands = [encode(Command(0, k, k, k, sample_time(k, DT), sample_time(k, DT), wall_ns + k, wall_ns + k,
                               (0.1, 0.2))) for k in range(steps)]
    frames = [((m, sign_up(m)), (c, sign_down(c))) for m, c in zip(measurements(steps, wall_ns), commands,
                                                                   strict=True)]
    admit, on_message = runtime.edge.admit, relay.on_message
    start = time.perf_counter()
    for (meas, meas_tag), (command, command_tag) in frames:
        if admit(robot.uplink_tx, len(meas), meas, meas_tag):
            on_message(robot.uplink_tx, meas)
        if admit(robot.downlink_tx, len(command), command, command_tag):
            on_message(robot.downlink_tx, command)
    elapsed = time.perf_counter() - start
    forwarded = {key.rsplit("/", 2)[-2]: publisher.count for key, publisher in runtime.publishers.items()}
    assert relay.failure is None and runtime.rejections.total == 0, (relay.failure, runtime.rejections.report())
    assert set(forwarded.values()) == {steps}, forwarded  # every frame forwarded and every step granted
    return elapsed / steps * 1e6


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def send_and_count(sender: Any, receiver: Any, keys: RunKeys, secret: RunSecret, count: int,
                   before_start: Callable[[], None] = lambda: None) -> tuple[float, int]:
    """Put ``count`` signed measurements from ``sender`` on the uplink's tx key and count what ``receiver``
    gets on its rx key: (seconds from the first put to the last arrival, frames arrived)."""
    import zenoh

    arrived, last = [0], [time.perf_counter()]

    def count_one(sample) -> None:
        arrived[0] += 1
        last[0] = time.perf_counter()

    subscriber = receiver.declare_subscriber(keys.robot(0).uplink_rx, count_one)
    publisher = sender.declare_publisher(keys.robot(0).uplink_tx, congestion_control=zenoh.CongestionControl.BLOCK,
                                         reliability=zenoh.Reliability.RELIABLE)
    time.sleep(1.0)  # the three sessions find each other
    sign = Signer(secret, keys.robot(0).uplink_tx, "plant", time.time_ns).sign
    frames = [(frame, sign(frame)) for frame in measurements(count, time.time_ns())]
    before_start()
    start = time.perf_counter()
    for frame, tag in frames:
        publisher.put(frame, attachment=tag)
    # Wait until nothing more arrives for 0.5 s (losses mean fewer arrive than were sent).
    while time.perf_counter() - max(last[0], start) < 0.5:
        time.sleep(0.05)
    subscriber.undeclare()
    return last[0] - start, arrived[0]


def through_zenoh(count: int, profile: str, delay_scale: float) -> tuple[float, dict]:
    import zenoh

    keys = RunKeys("bench")
    links, _ = links_of(profile, delay_scale)
    with tempfile.TemporaryDirectory() as folder:
        key_file = Path(folder) / "run.key"
        secret = RunSecret.generate()
        secret.save(key_file)
        port = free_port()
        relay_options = ZenohOptions(listen=(f"tcp/127.0.0.1:{port}",), key_file=str(key_file))
        peer_options = ZenohOptions(connect=(f"tcp/127.0.0.1:{port}",), insecure=True)
        with ProcessRuntime("relay", keys, relay_options) as run, \
                zenoh.open(peer_options.build()) as sender, zenoh.open(peer_options.build()) as receiver:
            relay = RelayProcess(run, links, "realtime", DT)
            relay._up_pub = run.declare_publisher(keys.robot(0).uplink_rx)
            relay._down_pub = run.declare_publisher(keys.robot(0).downlink_rx)
            run.subscribe(keys.robot(0).uplink_tx, relay.on_message)

            def start_relay() -> None:
                relay.scheduler.start()
                relay.t0_ns = time.time_ns()

            elapsed, arrived = send_and_count(sender, receiver, keys, secret, count, start_relay)
            relay.scheduler.close()
            relay.scheduler.join(timeout=2)
            with relay.lock:
                counters = relay.counters["uplink"].report()
            assert relay.failure is None, relay.failure
            received = counters["sent"]
            return received / elapsed, {"arrived": arrived, "rejected": run.rejections.total,
                                        **{k: v for k, v in counters.items()
                                           if k in ("sent", "delivered", "dropped", "duplicated", "corrupted")}}


def serve_relay(port: int, key_file: str, profile: str, delay_scale: float, forward_only: bool) -> None:
    """The child of :func:`relay_process`: a relay listening on ``port`` until its standard input ends, or
    (``forward_only``) the least a validating relay does: admit, decode, and put each frame signed as it came."""
    import json
    import sys

    from ncs.network.eventqueue import LinkCounters
    from ncs.network.wire import decode

    keys = RunKeys("bench")
    links, _ = links_of(profile, delay_scale)
    with ProcessRuntime("relay", keys, ZenohOptions(listen=(f"tcp/127.0.0.1:{port}",), key_file=key_file)) as run:
        relay = RelayProcess(run, links, "realtime", DT)
        if forward_only:
            counters = LinkCounters()
            out = run.declare_publisher(keys.robot(0).uplink_rx)

            def forward(key: str, payload: bytes) -> None:
                message = decode(payload, Measurement)
                out.put(payload)
                counters.offered += 1
                counters.count_delivery(message.seq, len(payload))

            run.subscribe(keys.robot(0).uplink_tx, forward)
        else:
            relay._up_pub = run.declare_publisher(keys.robot(0).uplink_rx)
            relay._down_pub = run.declare_publisher(keys.robot(0).downlink_rx)
            run.subscribe(keys.robot(0).uplink_tx, relay.on_message)
            relay.scheduler.start()
            counters = relay.counters["uplink"]
        relay.t0_ns = time.time_ns()
        print("ready", flush=True)
        sys.stdin.read()
        if not forward_only:
            relay.scheduler.close()
            relay.scheduler.join(timeout=2)
        with relay.lock:
            report = counters.report()
        print(json.dumps({"failure": repr(relay.failure) if relay.failure else None,
                          "rejected": run.rejections.total, **report}), flush=True)


def relay_process(count: int, profile: str, delay_scale: float, forward_only: bool = False) -> tuple[float, dict]:
    """As :func:`through_zenoh`, with the relay in a process of its own (as ``ncs relay`` runs), the sender
    and the receiver in this one: the relay has a core and its GIL to itself."""
    import json
    import subprocess
    import sys

    import zenoh

    keys = RunKeys("bench")
    with tempfile.TemporaryDirectory() as folder:
        key_file = Path(folder) / "run.key"
        secret = RunSecret.generate()
        secret.save(key_file)
        port = free_port()
        child = subprocess.Popen([sys.executable, __file__, "--serve-relay", str(port), str(key_file),
                                  "--profile", profile, "--delay-scale", str(delay_scale),
                                  *(["--forward-only"] if forward_only else [])],
                                 stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        try:
            assert child.stdout.readline().strip() == "ready", "the relay did not start"
            peer_options = ZenohOptions(connect=(f"tcp/127.0.0.1:{port}",), insecure=True)
            with zenoh.open(peer_options.build()) as sender, zenoh.open(peer_options.build()) as receiver:
                elapsed, arrived = send_and_count(sender, receiver, keys, secret, count)
            out, _ = child.communicate(timeout=30)
        finally:
            if child.poll() is None:
                child.kill()
                child.wait()
    report = json.loads(out.strip().splitlines()[-1])
    assert report["failure"] is None, report["failure"]
    assert report["sent"] == count and report["delivered"] == arrived, (report, arrived)
    return count / elapsed, {"arrived": arrived, **{k: report[k] for k in ("rejected", "sent", "delivered",
                                                                             "dropped", "duplicated", "corrupted")}}


def validating_forwarder(count: int, profile: str, delay_scale: float) -> tuple[float, dict]:
    """:func:`relay_process` with only the checks every relay must make (no link model, no re-timing)."""
    return relay_process(count, profile, delay_scale, forward_only=True)


def bare_forwarder(count: int, hand_off: bool) -> float:
    """Zenoh's floor: sender → a forwarding callback (or a thread it hands to) → receiver, in messages/s."""
    import queue
    import threading

    import zenoh

    keys = RunKeys("bench")
    tx, rx = keys.robot(0).uplink_tx, keys.robot(0).uplink_rx
    port = free_port()
    listen = ZenohOptions(listen=(f"tcp/127.0.0.1:{port}",), insecure=True)
    peer = ZenohOptions(connect=(f"tcp/127.0.0.1:{port}",), insecure=True)
    frames = measurements(count, time.time_ns())
    with zenoh.open(listen.build()) as forwarder, zenoh.open(peer.build()) as sender, \
            zenoh.open(peer.build()) as receiver:
        out = forwarder.declare_publisher(rx, congestion_control=zenoh.CongestionControl.BLOCK)
        handed: queue.SimpleQueue[bytes | None] = queue.SimpleQueue()

        def pump() -> None:
            while (frame := handed.get()) is not None:
                out.put(frame)

        pumper = threading.Thread(target=pump, daemon=True)
        if hand_off:
            pumper.start()
        forward = (lambda sample: handed.put(sample.payload.to_bytes())) if hand_off else \
            (lambda sample: out.put(sample.payload.to_bytes()))
        forwarding = forwarder.declare_subscriber(tx, forward)
        arrived, last = [0], [time.perf_counter()]

        def count_one(sample) -> None:
            arrived[0] += 1
            last[0] = time.perf_counter()

        counting = receiver.declare_subscriber(rx, count_one)
        publisher = sender.declare_publisher(tx, congestion_control=zenoh.CongestionControl.BLOCK,
                                             reliability=zenoh.Reliability.RELIABLE)
        time.sleep(1.0)  # the three sessions find each other
        start = time.perf_counter()
        for frame in frames:
            publisher.put(frame)
        while arrived[0] < count and time.perf_counter() - max(last[0], start) < 2.0:
            time.sleep(0.05)
        handed.put(None)
        if hand_off:
            pumper.join(timeout=2)
        forwarding.undeclare()
        counting.undeclare()
        assert arrived[0] == count, f"{arrived[0]} of {count} arrived"
        return count / (last[0] - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--messages", type=int, default=100_000)
    parser.add_argument("--profile", default="lossy-bursty")
    parser.add_argument("--delay-scale", type=float, default=0.01)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--lockstep", action="store_true",
                        help="instead: the lockstep relay's own work per time-triggered step, without Zenoh")
    parser.add_argument("--serve-relay", nargs=2, metavar=("PORT", "KEY_FILE"), help=argparse.SUPPRESS)
    parser.add_argument("--forward-only", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.serve_relay:
        serve_relay(int(args.serve_relay[0]), args.serve_relay[1], args.profile, args.delay_scale,
                    args.forward_only)
        return
    if args.lockstep:
        best = min(lockstep_step_us(5001) for _ in range(args.rounds))
        print(f"lockstep relay code: {best:.1f} us per time-triggered step (measurement, command, grant), "
              f"best of {args.rounds} rounds of 5001 steps")
        return
    _, link = links_of(args.profile, args.delay_scale)
    print(f"uplink of {args.profile}, delay and jitter x{args.delay_scale:g}: {link}")
    for name, bench in (("relay code", relay_code), ("through Zenoh", through_zenoh),
                        ("relay process", relay_process), ("validating forwarder", validating_forwarder)):
        rates = []
        for _ in range(args.rounds):
            rate, counts = bench(args.messages, args.profile, args.delay_scale)
            rates.append(rate)
            print(f"  {name}: {rate:,.0f} measurements/s  {counts}", flush=True)
        print(f"{name}: best {max(rates):,.0f} measurements/s over {args.rounds} rounds of {args.messages:,}")
    for name, hand_off in (("bare forwarder", False), ("bare forwarder, hand-off", True)):
        rates = [bare_forwarder(args.messages, hand_off) for _ in range(args.rounds)]
        print(f"{name}: best {max(rates):,.0f} messages/s over {args.rounds} rounds of {args.messages:,} "
              f"(Zenoh's floor: {', '.join(f'{rate:,.0f}' for rate in rates)})")


if __name__ == "__main__":
    main()
