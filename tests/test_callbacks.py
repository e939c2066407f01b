"""Zenoh callbacks on the network thread (network/callbacks.py)."""

from __future__ import annotations

import threading

from ncs.runtime.callbacks import direct_callback


def test_a_direct_callback_runs_on_the_calling_thread() -> None:
    seen: list[str] = []
    handler = direct_callback(lambda sample: seen.append(f"{sample}:{threading.current_thread().name}"))
    assert handler.indirect is False
    worker = threading.Thread(target=lambda: [handler(i) for i in range(3)], name="network")
    worker.start()
    worker.join()
    assert seen == ["0:network", "1:network", "2:network"]


def test_on_zenoh_threads_the_python_thread_state_outlives_each_call() -> None:
    # A thread-local value survives between calls only if the thread state does: without the
    # kept state each call on Zenoh's (non-Python) thread would start from a fresh one.
    import json

    import zenoh

    from ncs.runtime.session import free_port

    local = threading.local()
    counts: list[tuple[int, int]] = []
    finished = threading.Event()

    def on_sample(_sample) -> None:
        local.calls = getattr(local, "calls", 0) + 1
        counts.append((threading.get_ident(), local.calls))
        if len(counts) == 20:
            finished.set()

    endpoint = f"tcp/127.0.0.1:{free_port()}"

    def config(side: str) -> zenoh.Config:
        conf = zenoh.Config()
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5(f"{side}/endpoints", json.dumps([endpoint]))
        return conf

    # Two sessions, so that samples arrive over TCP on the subscriber's network thread.
    with zenoh.open(config("listen")) as receiver, zenoh.open(config("connect")) as sender:
        receiver.declare_subscriber("test/direct", direct_callback(on_sample))
        publisher = sender.declare_publisher("test/direct")
        for _ in range(200):  # until the subscription has reached the sender
            publisher.put(b"x")
            if counts:
                break
            finished.wait(0.05)
        for _ in range(20):
            publisher.put(b"x")
        assert finished.wait(10.0)
    assert threading.get_ident() not in {ident for ident, _ in counts}
    for ident in {ident for ident, _ in counts}:
        calls = [n for i, n in counts if i == ident]
        assert calls == list(range(1, len(calls) + 1))
