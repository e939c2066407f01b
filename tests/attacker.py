"""An outside Zenoh client attacking every run on a router: ``python -m tests.attacker PORT [--flood N]``.

It starts a Zenoh router on ``tcp/127.0.0.1:PORT`` (the runs connect to it as clients) and,
beside it, a client session of its own that holds no run key. It prints ``ready``, then
watches ``ncs/**``: once a run's first data frame shows its run id, it attacks that run
until its plant says done (or a line arrives on stdin), and prints a JSON object of what it
put, by kind of attack and key:

- forged Commands on ``downlink/rx`` (u = ±1e300) and forged Measurements on ``uplink/rx``
  (e = 1e300, seq 2^63−1), valid frames without a MAC, and with a stolen MAC;
- replays of every frame it captured (with its attachment) on its own key and on others;
- malformed frames (``tests.fuzz_frames``) on every key of the run, data and control plane;
- a forged ``stop``, a ``start`` an hour ahead, and ``failed`` statuses of every role.

With ``--flood N`` it puts 20 more malformed frames on each key per round until N went to each
(``flooded`` counts the malformed frames per key).
"""

from __future__ import annotations

import json
import sys
import threading
import time
from collections import Counter

import zenoh

from ncs.network.keys import RunKeys
from ncs.network.wire import Command, Control, Measurement, Status, encode
from tests.fuzz_frames import malformed
from tests.test_receivers_fuzz import VALID as TEMPLATES

WALL = 1_797_000_000_000_000_000


def config(mode: str, port: int) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    endpoints = json.dumps([f"tcp/127.0.0.1:{port}"])
    conf.insert_json5("listen/endpoints" if mode == "router" else "connect/endpoints", endpoints)
    return conf


def run_keys(run_id: str) -> tuple[RunKeys, list[str]]:
    keys = RunKeys(run_id)
    robot = keys.robot(0)
    return keys, [robot.uplink_tx, robot.uplink_rx, robot.downlink_tx, robot.downlink_rx, robot.advance,
                  robot.grant, robot.ack, keys.command, *(keys.status(r) for r in ("plant", "controller", "relay",
                                                                                  "monitor"))]


def template(keys: RunKeys, key: str):
    """A valid message of the kind ``key`` carries (the fuzz templates, keyed by another run's keys)."""
    suffix = key[len(keys.root):]
    for other, message in TEMPLATES.items():
        if other.split("/", 2)[2] == suffix.lstrip("/"):
            return message
    return TEMPLATES["ncs/fuzz/ctl/status/relay"]


def main(argv: list[str]) -> int:
    port = int(argv[0])
    flood = int(argv[argv.index("--flood") + 1]) if "--flood" in argv else 0
    put = Counter()
    captured: list[tuple[str, bytes, bytes | None]] = []
    run: dict = {}
    done = threading.Event()
    with zenoh.open(config("router", port)) as _router, zenoh.open(config("client", port)) as session:
        def seen(sample) -> None:
            key = str(sample.key_expr)
            parts = key.split("/")
            if len(parts) > 2 and "run_id" not in run and parts[2] == "data":
                run["run_id"] = parts[1]
            if key.endswith("/ctl/status/plant") and b"done" in sample.payload.to_bytes():
                done.set()
            attachment = sample.attachment
            if attachment is not None and len(captured) < 2000:  # a real, signed frame (the attacker signs none)
                captured.append((key, sample.payload.to_bytes(), attachment.to_bytes()))

        _sub = session.declare_subscriber("ncs/**", seen)
        quit_ = threading.Event()  # the router stays up until told: the run goes through it
        threading.Thread(target=lambda: (sys.stdin.readline(), quit_.set(), done.set()), daemon=True).start()
        print("ready", flush=True)
        while "run_id" not in run and not done.wait(0.005):
            pass
        if "run_id" in run:
            keys, targets = run_keys(run["run_id"])
            robot = keys.robot(0)
            junk = {key: malformed(template(keys, key), 10**9, seed=i) for i, key in enumerate(targets)}
            forged_cmd = encode(Command(0, 0, 0, 0, 0.0, 0.0, WALL, WALL, (1e300, -1e300)))
            forged_meas = encode(Measurement(0, 2**63 - 1, 2**63 - 1, 0.0, 0.0, WALL, (1e300, 0.0, 0.0),
                                             (0.0, 0.0, 0.0), True, 0.4, 0.0, 0.0, (0.0, 0.0)))
            plausible_cmd = encode(Command(0, 0, 0, 0, 0.0, 0.0, WALL, WALL, (0.3, 0.2)))
            rounds = 0
            while not done.is_set() and rounds < 20_000:
                rounds += 1
                session.put(robot.downlink_rx, forged_cmd)
                session.put(robot.downlink_rx, plausible_cmd)
                session.put(robot.uplink_rx, forged_meas)
                put["forged"] += 3
                burst = 1 + (20 if put["flooded"] < flood else 0)  # the flood, interleaved with the rest
                for key in targets:
                    for _ in range(burst):
                        frame = next(junk[key])
                        if len(frame) > 1024:
                            # Megabytes a frame would only measure the router's bandwidth (the unit tests
                            # put them to every handler): here the long ones are cut to 1 KiB.
                            frame = frame[:1024]
                        session.put(key, frame)
                put["malformed"] += burst * len(targets)
                put["flooded"] += burst
                if captured:
                    key, payload, attachment = captured[rounds % len(captured)]
                    session.put(key, payload, attachment=attachment)  # a replay on its own key
                    other = targets[rounds % len(targets)]
                    session.put(other, payload, attachment=attachment)  # and moved to another key
                    stolen = captured[(rounds * 7) % len(captured)][2]
                    session.put(robot.downlink_rx, plausible_cmd, attachment=stolen)  # a stolen MAC
                    put["replayed"] += 3
                if rounds % 50 == 1:
                    session.put(keys.command, encode(Control("stop", 0)))
                    session.put(keys.command, encode(Control("start", time.time_ns() + 3600 * 10**9)))
                    for role in ("plant", "controller", "relay", "monitor"):
                        session.put(keys.status(role), encode(Status(role, "failed", 1, "forged", {})))
                    put["control"] += 6
                time.sleep(0.002)
        print(json.dumps({"run_id": run.get("run_id"), "put": dict(put), "captured": len(captured)}), flush=True)
        quit_.wait(300.0)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
