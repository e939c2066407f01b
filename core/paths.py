"""Where a run may write: checked before anything is written (light: the processes' own command line needs it)."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from ncs.core.errors import RunDirError

#: The longest name of one file or folder (bytes), as on Linux's file systems.
NAME_MAX = 255


def check_writable_dir(path: Path, option: str = "--out") -> None:
    """Refuse a directory that cannot be created or written, without leaving anything behind."""
    path = Path(path)
    too_long = next((part for part in path.parts if len(os.fsencode(part)) > NAME_MAX), None)
    if too_long is not None:
        raise RunDirError(f"{option}: expected names of at most {NAME_MAX} bytes in the path, got one of "
                          f"{len(os.fsencode(too_long))}: {too_long[:24]!r}…")
    probe = path
    while not probe.exists() and probe.parent != probe:
        if probe.is_symlink():  # a link that leads nowhere: mkdir would fail after the checks, exit 1
            raise RunDirError(f"{option}: expected a directory that can be created, got {str(path)!r} ({probe} is "
                              "a symbolic link that leads nowhere: a loop, or a missing target)")
        probe = probe.parent
    if probe.exists() and not probe.is_dir():
        raise RunDirError(f"{option}: expected a directory that can be created, got {str(path)!r} "
                          f"({probe} is a file)")
    try:
        os.rmdir(tempfile.mkdtemp(prefix=".ncs-write-test-", dir=probe))
    except OSError as exc:
        raise RunDirError(f"{option}: expected a directory that can be written, got {str(path)!r} "
                          f"(nothing can be created in {probe}: {exc.strerror or exc})") from None
