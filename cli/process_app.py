"""The command line of a run's children: its processes' commands only (see :mod:`ncs.cli.process_commands`).

``ncs run`` starts its processes as ``python -m ncs.cli.process_app ROLE …`` (``CHILD_MODULE``): the
same commands, options and errors as ``ncs ROLE``, without the rest of the command line (results,
figures, sweeps, summaries), which their fork server would otherwise import for nothing.
"""

from __future__ import annotations

import functools
from typing import Annotated, Any

import typer
import typer.main

from ncs.cli import fleet_commands, process_commands
from ncs.cli.errors import OneLineErrors
from ncs.cli.output import fit_consoles

#: What every child of a run imports only once it runs (Zenoh's bindings; numpy's random and masked
#: arrays, which numpy loads on first use): the fork server imports them once for all (ncs.runtime.launch).
FORK_PRELOAD = ("zenoh", "numpy.random", "numpy.ma", "typer._adapters", "typer._click.decorators")

app = typer.Typer(cls=OneLineErrors, no_args_is_help=True, rich_markup_mode="rich",
                  help="The processes of a run (as ncs plant, controller, relay, monitor, fleet-*).")


@app.callback()
def _root(
    debug: Annotated[bool, typer.Option("--debug", help="Show the traceback of an error (also NCS_DEBUG=1).")]
    = False,
) -> None:
    """The processes of a run."""


process_commands.register(app)
fleet_commands.register(app)


@functools.cache
def click_command() -> Any:
    """The click command tree of ``app``, built once per process."""
    return typer.main.get_command(app)


#: Called once by the fork server before it forks (ncs.runtime.launch): every child's command line
#: then starts from the command tree built there.
FORK_PREPARE = click_command


def main(argv: list[str] | None = None) -> None:
    """Entry point: every error ends as one line and an exit code (see :mod:`ncs.cli.errors`)."""
    # A child forked from ncs run has the consoles ncs made for its own streams.
    fit_consoles()
    click_command()(args=argv, prog_name="ncs", one_line_errors=True)


if __name__ == "__main__":
    from ncs.runtime.launch import end_as_main

    end_as_main(main)
