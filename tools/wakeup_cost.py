"""What a wake-up and a message cost in CPU on this machine: why a realtime fleet falls behind.

    .venv/bin/python tools/wakeup_cost.py [--rates 100,1000,10000] [--messages 1000] [--ticks 500]

Prints

- the CPU time of one tick of a bare 100-Hz sleep loop (a wake-up, and nothing else);
- for each rate, the CPU time per message of a bare Zenoh pair in two processes: a publisher
  that puts a 120-byte frame at that rate (congestion control BLOCK, as the testbed's
  publishers) and a subscriber whose callback only counts.

At low rates every message wakes both processes from sleep, and on a small virtual machine the
wake-ups, not the bytes, are the cost; at high rates the threads stay awake and the cost per
message falls. A realtime run's processes pay this for each message they put or take, which
sets how many robots a machine can keep at 100 Hz (README, "Realtime (wall clock)").
"""

from __future__ import annotations

import argparse
import json
import resource
import socket
import subprocess
import sys
import time

FRAME = b"x" * 120


def cpu_s() -> float:
    """This process's CPU time so far (user + system), s."""
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def sleep_loop_us(ticks: int = 500, rate: float = 100.0) -> float:
    """CPU per tick of a loop that sleeps to absolute deadlines at ``rate`` Hz, µs."""
    before, start = cpu_s(), time.monotonic()
    for k in range(ticks):
        remaining = start + (k + 1) / rate - time.monotonic()
        if remaining > 0:
            time.sleep(remaining)
    return (cpu_s() - before) / ticks * 1e6


def _session(endpoint: str, listen: bool):
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints" if listen else "connect/endpoints", json.dumps([endpoint]))
    return zenoh.open(conf)


def publish(endpoint: str, rate: float, messages: int) -> None:
    """Put ``messages`` frames at ``rate`` Hz once the subscriber is there; print the CPU per put, µs."""
    import zenoh

    with _session(endpoint, listen=True) as session:
        publisher = session.declare_publisher("wakeup/cost", congestion_control=zenoh.CongestionControl.BLOCK)
        deadline = time.monotonic() + 30.0
        while not publisher.matching_status.matching:
            if time.monotonic() > deadline:
                raise SystemExit("wakeup_cost: no subscriber came within 30 s")
            time.sleep(0.01)
        time.sleep(0.2)
        before, start = cpu_s(), time.monotonic()
        for k in range(messages):
            publisher.put(FRAME)
            remaining = start + (k + 1) / rate - time.monotonic()
            if remaining > 0:
                time.sleep(remaining)
        print(json.dumps({"put_us": (cpu_s() - before) / messages * 1e6}), flush=True)
        time.sleep(0.3)


def subscribe(endpoint: str, messages: int) -> None:
    """Count ``messages`` frames in Zenoh's callback; print the CPU per message taken, µs."""
    count, first = [0], [0.0]

    def counted(sample) -> None:
        if count[0] == 0:
            first[0] = cpu_s()
        count[0] += 1

    with _session(endpoint, listen=False) as session:
        session.declare_subscriber("wakeup/cost", counted)
        print("ready", flush=True)
        deadline = time.monotonic() + 120.0
        while count[0] < messages and time.monotonic() < deadline:
            time.sleep(0.05)
        print(json.dumps({"take_us": (cpu_s() - first[0]) / max(count[0], 1) * 1e6, "taken": count[0]}), flush=True)


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def pair_us(rate: float, messages: int, attempts: int = 3) -> tuple[float, float]:
    """(CPU per put, CPU per message taken) of a bare Zenoh pair at ``rate`` Hz, µs.

    The publisher listens on a port found free a moment before; another process may take it in
    between (tests run side by side), and then the pair is tried again on another port.
    """
    me = [sys.executable, __file__]
    for attempt in range(attempts):
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        sub = subprocess.Popen([*me, "--role", "sub", "--endpoint", endpoint, "--messages", str(messages)],
                               stdout=subprocess.PIPE, text=True)
        try:
            pub = subprocess.Popen([*me, "--role", "pub", "--endpoint", endpoint, "--messages", str(messages),
                                    "--rate", str(rate)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            out, err = pub.communicate(timeout=300)
            if pub.returncode != 0:
                if "Address already in use" in err and attempt + 1 < attempts:
                    continue
                raise SystemExit(f"the publisher failed (exit code {pub.returncode}):\n{err}")
            put = json.loads(out.strip().splitlines()[-1])["put_us"]
            taken = json.loads(sub.communicate(timeout=300)[0].strip().splitlines()[-1])
        finally:
            sub.kill()
            sub.wait()
        if taken["taken"] < messages:
            raise SystemExit(f"the subscriber took {taken['taken']} of {messages} messages")
        return put, taken["take_us"]
    raise AssertionError("unreachable: the last attempt returns or raises")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rates", default="100,1000,10000", help="message rates of the Zenoh pair, Hz")
    parser.add_argument("--messages", type=int, default=1000, help="messages per rate")
    parser.add_argument("--ticks", type=int, default=500, help="ticks of the 100-Hz sleep loop")
    parser.add_argument("--role", choices=("pub", "sub"), help=argparse.SUPPRESS)
    parser.add_argument("--endpoint", help=argparse.SUPPRESS)
    parser.add_argument("--rate", type=float, default=100.0, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.role == "pub":
        return publish(args.endpoint, args.rate, args.messages)
    if args.role == "sub":
        return subscribe(args.endpoint, args.messages)
    print(f"a bare 100-Hz sleep loop: {sleep_loop_us(args.ticks):.0f} us of CPU per tick")
    for rate in (float(r) for r in args.rates.split(",")):
        put, take = pair_us(rate, args.messages)
        print(f"a bare Zenoh pair at {rate:g} Hz: {put:.0f} us of CPU per put, {take:.0f} us per message taken")


if __name__ == "__main__":
    main()
