"""Which commands start processes, and their fork server started early (kept light: no numpy, Zenoh or pydantic).

``ncs run`` and ``ncs compare`` start the children's fork server (:mod:`ncs.runtime.launch`)
before they import the application, so that its imports (about 0.9 s) overlap theirs.
"""

from __future__ import annotations

from ncs.runtime.launch import CHILD_MODULE, prestart

#: Commands that start processes: their fork server (ncs.runtime.launch) imports while this one does.
LAUNCHING_COMMANDS = frozenset({"run", "compare"})


def prestart_children(args: list[str]) -> None:
    """For a command that starts processes, start their fork server now: it imports while we do."""
    if args and args[0] in LAUNCHING_COMMANDS and "--help" not in args:
        prestart(CHILD_MODULE)
