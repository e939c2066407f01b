"""The process's file-creation mask, read without changing it."""

from __future__ import annotations

import os


def umask() -> int:
    """The process's umask (from /proc/self/status where it says, without changing it).

    Setting the mask to read it, even briefly, would race with the threads that create files
    meanwhile; that is only the fallback where the system does not show it.
    """
    try:
        with open("/proc/self/status") as status:
            for line in status:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)  # elsewhere: read it by setting it, and put it back at once
    os.umask(mask)
    return mask
