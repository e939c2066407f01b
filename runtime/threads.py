"""Zenoh's transmit threads moved off the lockstep loop's CPU (Linux).

``ncs run --pin-loop`` puts plant, relay and controller on one CPU, so that each hand-over of
a step is a local wake-up (see :func:`ncs.runtime.supervisor.choose_cpus`). Each put there
still wakes the sender's Zenoh transmit thread (``tx-0``), which writes the frame to one
socket per subscriber (the receiver and the monitor) on that same CPU, in the critical path.
Moved to the monitor's CPU, those writes run beside the loop. In runs alternating with and
without the move on 2 shared cores, the loop's wall time fell 9–16 % time-triggered (means of
8 and 10 runs: 4.65 against 5.54 s, 5.73 against 6.30 s). Event-triggered, with far fewer
puts, the difference was within the machine's noise (8–21 % less in such runs, 12 % more when
the two checkouts alternated). The bare chain of ``tools/zenoh_chain.py`` gains alike (its
``--tx-cpus``).

The threads are found by name (``/proc/self/task/*/comm``), once the run starts, when every
link is up and the threads exist; where none is found (another Zenoh, another system) nothing
moves, and the process's report says so.
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path

#: Where Linux lists a process's threads.
TASKS = Path("/proc/self/task")
#: The name of Zenoh's transmit threads (its runtime's ``tx`` pool: tx-0, tx-1, …).
TX_PREFIX = "tx-"


def move_threads(prefix: str, cpus: frozenset[int], tasks: Path = TASKS) -> dict[str, list[int]]:
    """Pin every thread of this process whose name starts with ``prefix`` to ``cpus``.

    Returns
    -------
    dict of str to list of int
        Each thread moved, by name (``tx-0``), with the CPUs the system then reports for it;
        empty where there is no /proc or no such thread.
    """
    try:
        entries = sorted(tasks.iterdir())
    except OSError:
        return {}
    moved = {}
    for entry in entries:
        # A thread may end between the listing and the move: it needs no CPU any more.
        with contextlib.suppress(OSError, ValueError):
            name = (entry / "comm").read_text().strip()
            if name.startswith(prefix):
                tid = int(entry.name)
                os.sched_setaffinity(tid, cpus)
                moved[name if name not in moved else f"{name} ({tid})"] = sorted(os.sched_getaffinity(tid))
    return moved
