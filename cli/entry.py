"""The ``ncs`` console script: imports the application, so that a Ctrl-C while it loads ends quietly.

The command line pulls in numpy, pydantic, rich and Zenoh's bindings, which take a moment (more on a
loaded machine); a Ctrl-C then ends it as one after: ``error: interrupted by signal 2 (SIGINT, Ctrl-C)`` and 130, no
traceback. Kept free of heavy imports: worker processes spawned by ``ncs sweep`` re-run the
console script as their main module, and this keeps that cheap.
"""

from __future__ import annotations

import multiprocessing
import signal
import sys

from ncs.cli.launching import prepare_children, prestart_children
from ncs.runtime.launch import end_as_main

if multiprocessing.parent_process() is not None:
    # A worker of ncs sweep, importing this as its main module: Ctrl-C (sent to the whole process
    # group) is the sweep's to handle, so the worker ignores it from here on, not only once its
    # pool's initializer has run, which a Ctrl-C during its start-up would beat.
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _caused_by_ctrl_c(exc: BaseException | None) -> bool:
    """Whether ``exc`` is a Ctrl-C, or an error one caused (an import it cut short may raise another)."""
    while exc is not None:
        if isinstance(exc, KeyboardInterrupt):
            return True
        exc = exc.__cause__ or exc.__context__
    return False


def main() -> None:
    prepare_children(sys.argv[1:])
    try:
        from ncs.cli.app import main as run_command

        prestart_children(sys.argv[1:])
    except BaseException as exc:
        if not _caused_by_ctrl_c(exc):
            raise
        from ncs.core.errors import interrupted_text

        print(f"error: {interrupted_text(signal.SIGINT)}", file=sys.stderr)
        sys.exit(128 + signal.SIGINT)
    # Exits as Python would, without its teardown (0.2-0.3 s at the end of every command).
    end_as_main(run_command)


if __name__ == "__main__":
    main()
