"""Zenoh callbacks on the network thread (network/callbacks.py)."""

from __future__ import annotations

import threading

from network.callbacks import direct_callback


def test_a_direct_callback_runs_on_the_calling_thread() -> None:
    seen: list[str] = []
    handler = direct_callback(lambda sample: seen.append(f"{sample}:{threading.current_thread().name}"))
    assert handler.indirect is False
    worker = threading.Thread(target=lambda: [handler(i) for i in range(3)], name="network")
    worker.start()
    worker.join()
    assert seen == ["0:network", "1:network", "2:network"]
