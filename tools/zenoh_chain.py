"""The floor of a lockstep step: a bare four-hop Zenoh chain that does no work.

``driver`` → ``forwarder`` → ``echo`` → ``forwarder`` → ``driver``, like plant → relay →
controller → relay → plant, with the testbed's publisher settings (BLOCK, reliable,
not express), its way of receiving (callbacks on Zenoh's network thread; the driver's main
thread waits on a queue), with ``--cpus``, its scheduling (SCHED_BATCH), and with
``--tx-cpus``, Zenoh's transmit threads moved there once the chain answers, as ``ncs run
--pin-loop`` moves the loop's (:mod:`ncs.runtime.threads`).
``python tools/zenoh_chain.py [--rounds N] [--cpus C] [--tx-cpus T]`` prints the mean time per
round; ``tests/test_bench.py`` runs it beside the real loop. With ``--every-ms P`` the rounds start
P ms apart instead of back to back, and it prints their p50 and p99 as well: the floor of a
realtime run's measurement-to-command latency, whose rounds come every sample period (10 ms,
time-triggered) or every event (an event-triggered robot's measurements are about 0.2 s apart).
"""

from __future__ import annotations

import argparse
import json
import os
import queue
import subprocess
import sys
import threading
import time

ROLES = ("forwarder", "echo", "monitor")


def _session(endpoint: str, listen: bool):
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints" if listen else "connect/endpoints", json.dumps([endpoint]))
    return zenoh.open(conf)


def _publisher(session, key: str):
    import zenoh

    return session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK,
                                     reliability=zenoh.Reliability.RELIABLE)


def _tx_cpus(spec: str | None) -> frozenset[int] | None:
    return frozenset(int(c) for c in spec.split(",")) if spec else None


def _keep_moving_tx(cpus: frozenset[int], seconds: float = 10.0) -> None:
    """Move this process's transmit threads to ``cpus`` as soon as they exist (Zenoh starts them
    with the first link), looking every 0.1 s for at most ``seconds``, from a thread of its own."""
    from ncs.runtime.threads import TX_PREFIX, move_threads

    def again() -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline and not move_threads(TX_PREFIX, cpus):
            time.sleep(0.1)

    threading.Thread(target=again, daemon=True).start()


def serve(role: str, endpoint: str, seconds: float, tx_cpus: frozenset[int] | None = None) -> None:
    """Run ``forwarder`` or ``echo`` (or ``monitor``) for ``seconds``."""
    from ncs.runtime.callbacks import direct_callback

    with _session(endpoint, listen=False) as session:
        if role == "forwarder":
            up, down = _publisher(session, "chain/up/rx"), _publisher(session, "chain/down/rx")
            session.declare_subscriber("chain/up/tx", direct_callback(lambda s: up.put(s.payload.to_bytes())))
            session.declare_subscriber("chain/down/tx", direct_callback(lambda s: down.put(s.payload.to_bytes())))
        elif role == "monitor":
            counts: dict[str, int] = {}

            def count(sample) -> None:
                key = str(sample.key_expr)
                counts[key] = counts.get(key, 0) + len(sample.payload)

            session.declare_subscriber("chain/**", direct_callback(count))
        else:
            reply = _publisher(session, "chain/down/tx")
            session.declare_subscriber("chain/up/rx", direct_callback(lambda s: reply.put(s.payload.to_bytes())))
        if tx_cpus:
            _keep_moving_tx(tx_cpus)
        time.sleep(seconds)


def drive(rounds: int, cpus: str | None, monitor_cpus: str | None = None, tx_cpus: str | None = None,
          every_s: float = 0.0) -> list[float]:
    """Start the chain, run ``rounds`` round trips, return each round's seconds.

    With ``monitor_cpus``, a passive subscriber to every key runs there, as ``ncs run``'s monitor;
    with ``tx_cpus``, the transmit threads of driver, forwarder and echo move there; with
    ``every_s``, round i starts ``i * every_s`` after the first (else each at once after the last).
    """
    from ncs.runtime.session import free_port

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    from ncs.runtime.callbacks import direct_callback

    pin = ["taskset", "-c", cpus, "chrt", "--batch", "0"] if cpus else []
    if cpus:
        os.sched_setaffinity(0, {int(c) for c in cpus.split(",")})
        os.sched_setscheduler(0, os.SCHED_BATCH, os.sched_param(0))
    budget = 20.0 + rounds * (0.002 + every_s)
    roles = [r for r in ROLES if r != "monitor" or monitor_cpus]
    moves = ["--tx-cpus", tx_cpus] if tx_cpus else []
    children = [subprocess.Popen([*(["taskset", "-c", monitor_cpus] if role == "monitor" else pin), sys.executable,
                                  __file__, "--serve", role, "--endpoint", endpoint, "--seconds", str(budget),
                                  *(moves if role != "monitor" else [])])
                for role in roles]
    try:
        with _session(endpoint, listen=True) as session:
            inbox: queue.Queue = queue.Queue()
            session.declare_subscriber("chain/down/rx", direct_callback(lambda s: inbox.put(s.payload.to_bytes())))
            tx = _publisher(session, "chain/up/tx")
            payload = b"x" * 140  # a measurement's size
            deadline = time.monotonic() + 15.0
            while time.monotonic() < deadline:  # until the chain answers
                tx.put(payload)
                try:
                    inbox.get(timeout=0.2)
                    break
                except queue.Empty:
                    continue
            if tx_cpus:
                from ncs.runtime.threads import TX_PREFIX, move_threads

                moved = move_threads(TX_PREFIX, _tx_cpus(tx_cpus))
                if not moved:
                    raise SystemExit("expected Zenoh transmit threads (tx-*) to move, found none")
                time.sleep(0.5)  # the others look for theirs every 0.1 s
            while not inbox.empty():
                inbox.get_nowait()
            times = []
            first = time.perf_counter()
            for i in range(rounds):
                if every_s:
                    time.sleep(max(0.0, first + i * every_s - time.perf_counter()))
                started = time.perf_counter()
                tx.put(payload)
                inbox.get(timeout=5.0)
                times.append(time.perf_counter() - started)
            return times
    finally:
        for child in children:
            child.kill()
            child.wait()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5000)
    parser.add_argument("--cpus", help="pin the whole chain to these CPUs, e.g. 1")
    parser.add_argument("--monitor-cpus", help="also run a passive subscriber to every key on these CPUs")
    parser.add_argument("--tx-cpus", type=lambda spec: ",".join(str(int(c)) for c in spec.split(",")),
                        help="move the transmit threads of the chain (not the monitor's) to these CPUs, e.g. 0")
    parser.add_argument("--every-ms", type=float, default=0.0,
                        help="start the rounds this many ms apart (default: back to back)")
    parser.add_argument("--serve", choices=ROLES, help=argparse.SUPPRESS)
    parser.add_argument("--endpoint", help=argparse.SUPPRESS)
    parser.add_argument("--seconds", type=float, default=60.0, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.serve:
        serve(args.serve, args.endpoint, args.seconds, _tx_cpus(args.tx_cpus))
        return
    times = drive(args.rounds, args.cpus, args.monitor_cpus, args.tx_cpus, args.every_ms / 1e3)
    ordered = sorted(times)
    spread = {"p50_round_ms": ordered[len(ordered) // 2] * 1e3,
              "p99_round_ms": ordered[min(len(ordered) - 1, int(0.99 * len(ordered)))] * 1e3} if args.every_ms else {}
    print(json.dumps({"rounds": args.rounds, "cpus": args.cpus, "monitor_cpus": args.monitor_cpus,
                      "tx_cpus": args.tx_cpus, "every_ms": args.every_ms or None,
                      "mean_round_ms": sum(times) / len(times) * 1e3, **spread}))


if __name__ == "__main__":
    main()
