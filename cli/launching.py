"""Which commands start processes, and their fork server started early (kept light: no numpy, Zenoh or pydantic).

``ncs run`` and ``ncs compare`` start the children's fork server (:mod:`ncs.runtime.launch`)
before they import the application, so that its imports (about 0.9 s) overlap theirs.
"""

from __future__ import annotations

import os
import sys
import threading
from collections.abc import Callable

from ncs.runtime.launch import CHILD_MODULE, prestart, run_as_main

#: Commands that start processes: their fork server (ncs.runtime.launch) imports while this one does.
LAUNCHING_COMMANDS = frozenset({"run", "compare"})


def prestart_children(args: list[str]) -> None:
    """For a command that starts processes, start their fork server now: it imports while we do."""
    if args and args[0] in LAUNCHING_COMMANDS and "--help" not in args:
        prestart(CHILD_MODULE)


def exit_after(main: Callable[[], object]) -> None:
    """Run the process's ``main`` and exit as Python would, without the interpreter's teardown.

    Freeing every object of numpy, pydantic, rich and Zenoh one by one took 0.2–0.3 s at the end
    of every ``ncs`` command, after its last file was written. With a thread still running that
    is not a daemon (whose end Python would wait for), the normal exit is kept.
    """
    code = run_as_main(main)
    if any(thread.is_alive() and not thread.daemon for thread in threading.enumerate()
           if thread is not threading.main_thread()):
        sys.exit(code)
    os._exit(code)
