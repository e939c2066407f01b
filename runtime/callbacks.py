"""Zenoh callbacks run on Zenoh's own network thread, without a hop to a Python thread.

zenoh-python runs a Python callback on a thread of its own by default (``indirect=True``):
every sample then costs a wake-up of that thread, which on the lockstep loop is one per
hop. ``Callback(fn, indirect=False)`` calls ``fn`` on the network thread that read the
sample. Those threads are not Python threads, so each call would create and destroy a
Python thread state (slower than the hop it saves, measured with ``tools/zenoh_chain.py``);
:func:`direct_callback` keeps one alive per network thread by taking one unmatched
``PyGILState_Ensure`` on the thread's first call. The callback must never wait: it holds
up every sample behind it on that thread.
"""

from __future__ import annotations

import ctypes
import threading
from collections.abc import Callable
from typing import Any

_local = threading.local()


def _keep_thread_state() -> None:
    # Called with the GIL held, so this Ensure only bumps the thread state's counter; the
    # caller's matching Release then never drops it to zero, and the state outlives the call.
    ctypes.pythonapi.PyGILState_Ensure()
    _local.kept = True


def direct_callback(function: Callable[[Any], None], drop: Callable[[], None] | None = None) -> Any:
    """``function(sample)`` (or a query's reply) as a Zenoh handler that runs on the network thread;
    ``drop()`` once the handler is done with (a query's end)."""
    import zenoh

    def call(sample: Any) -> None:
        if not getattr(_local, "kept", False):
            _keep_thread_state()
        function(sample)

    return zenoh.handlers.Callback(call, drop, indirect=False)
