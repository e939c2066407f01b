"""Which commands start processes, and their fork server (kept light: no numpy, Zenoh or pydantic).

``ncs run`` and ``ncs compare`` fork the children's fork server (:mod:`ncs.runtime.launch`) from
themselves once they have imported the application, which holds most of what the children import:
the children's imports then cost nothing more. A process that cannot fork safely then (another
thread is running) starts the server as a fresh interpreter instead, as every other command does.
"""

from __future__ import annotations

import os
import sys

from ncs.runtime.launch import CHILD_MODULE, LAUNCH_ENV, LAUNCH_MODES, prestart

#: Commands that start processes: their fork server (ncs.runtime.launch) is forked from them.
LAUNCHING_COMMANDS = frozenset({"run", "compare"})


def launches(args: list[str]) -> bool:
    """Whether the command line ``args`` starts processes."""
    return bool(args) and args[0] in LAUNCHING_COMMANDS and "--help" not in args


def prepare_children(args: list[str]) -> None:
    """Before the application's imports: BLAS on one thread, for a command that starts processes.

    numpy starts BLAS's threads at its import, and a process with threads does not fork its
    server; the children run BLAS on one thread anyway, and this process's matrices are as small.
    """
    if launches(args):
        mode = os.environ.get(LAUNCH_ENV)
        if mode not in (None, *LAUNCH_MODES):  # (any other value was the default, in silence)
            print(f"error: {LAUNCH_ENV}: expected {' or '.join(LAUNCH_MODES)} (or unset: fork), got {mode!r}",
                  file=sys.stderr)
            sys.exit(2)
        os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


def prestart_children(args: list[str]) -> None:
    """After the application's imports: for a command that starts processes, its fork server."""
    if launches(args):
        prestart(CHILD_MODULE, here=True)
