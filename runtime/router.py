"""``ncs router``: a Zenoh router in a Python session (no zenohd needed), until SIGINT or SIGTERM.

With ``--zenoh-config router.json5`` from ``ncs secure-config`` it is the TLS router of a
deployment on several hosts: mutual TLS, usrpwd and the ACL (:mod:`network.acl`) are enforced
here, on every message a client brings in.
"""

from __future__ import annotations

import json
import signal
import threading
from collections.abc import Callable

from ncs.core.errors import Interrupted
from ncs.runtime.session import ZenohOptions


def run_router(options: ZenohOptions, ready: Callable[[list[str]], None]) -> None:
    """Open a router session with ``options`` (mode router whatever the file says), call ``ready`` with its
    listen endpoints, and keep it open until SIGINT or SIGTERM, then raise :class:`Interrupted`."""
    import zenoh

    conf = options.build("router")
    conf.insert_json5("mode", json.dumps("router"))
    stop = threading.Event()
    received: list[int] = []

    def on_signal(signum: int, _frame: object) -> None:
        received.append(signum)
        stop.set()

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        with zenoh.open(conf):
            endpoints = json.loads(conf.get_json("listen/endpoints"))
            ready(endpoints if isinstance(endpoints, list) else [json.dumps(endpoints)])
            while not stop.wait(1.0):
                pass
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    # Stopped as asked, the session closed: end the way every command a signal ends does (130 for Ctrl-C).
    raise Interrupted(received[0], "the router stopped")
