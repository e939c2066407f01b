"""How a command ends when something is wrong: one line ``error: …`` and an exit code, no traceback.

Every exception that leaves a command is turned into one line on stderr by
:func:`error_line` when the application is run as a program (``ncs``, ``python -m ncs.cli.app``:
:func:`ncs.cli.app.main` asks the application's group class, :class:`OneLineErrors`, to).
Invoked by a test's ``CliRunner``, the exception is left to the runner, as usual.

Exit codes: 2 for bad input (a flag's value, a file, a directory: the testbed's own errors
name what was wrong and what was expected), 1 for a failure that is not the input's fault,
128 + the signal's number when a signal ended the command (130 for Ctrl-C).

``--debug`` anywhere on the command line, or ``NCS_DEBUG=1`` in the environment, prints the
traceback before that line, for a bug report; the exit code is the same (an option that click
itself refuses has no traceback worth showing).
"""

from __future__ import annotations

import contextlib
import errno
import os
import signal
import sys
import traceback
from collections.abc import Sequence
from typing import Any

import typer
from rich.console import Console
from rich.markup import escape
from typer.core import TyperGroup

from ncs.core.errors import ConfigError, DivergenceError, Interrupted, ProcessFailure, TestbedError, interrupted_text
from ncs.runtime.session import zenoh_error_text

DEBUG_ENV = "NCS_DEBUG"
DEBUG_FLAG = "--debug"
EXIT_FAILURE = 1
EXIT_USAGE = 2


def debug_enabled(args: Sequence[str] = ()) -> bool:
    """Whether the traceback is wanted: ``--debug`` in ``args`` or NCS_DEBUG set to anything but 0."""
    return DEBUG_FLAG in args or os.environ.get(DEBUG_ENV, "0") not in ("", "0")


def _option_name(exc: typer.BadParameter) -> str:
    """``--seed`` for a bad option, ``RUN`` for an argument, whatever the exception knows."""
    hint = exc.param_hint
    if isinstance(hint, str) and hint:
        return hint.strip("'\"")
    if hint:
        return " / ".join(str(h) for h in hint)
    param = exc.param
    if param is not None:
        longs = [o for o in getattr(param, "opts", ()) if o.startswith("--")]
        if longs:
            return longs[0]
        return (param.name or "value").upper()
    return "value"


def _first_lower(text: str) -> str:
    return text[:1].lower() + text[1:] if text else text


def error_line(exc: BaseException) -> tuple[str, int]:
    """The one line (without ``error: ``) and the exit code that ``exc`` ends the command with."""
    if isinstance(exc, Interrupted):
        return str(exc), 128 + exc.signum
    if isinstance(exc, KeyboardInterrupt):  # worded as a run that the signal ended: one text for one Ctrl-C
        return interrupted_text(signal.SIGINT), 128 + signal.SIGINT
    if isinstance(exc, typer.BadParameter):
        name = _option_name(exc)
        message = exc.message
        if type(exc).__name__ == "MissingParameter" or not message:
            return f"{name}: expected a value, got none (it is required; see --help)", EXIT_USAGE
        # A message that already names its option is kept as it is.
        return (message if message.startswith(name) else f"{name}: {message}"), EXIT_USAGE
    if isinstance(exc, typer.TyperException):  # usage: no such option, a missing value, an extra argument
        message = _first_lower(exc.format_message()).rstrip(".")
        if message.startswith("got unexpected extra argument"):
            message += " (flags such as --json take no value)"
        elif message.startswith("no such option") and getattr(exc, "ctx", None) is not None:
            message += f"; expected one of the options that {exc.ctx.command_path} --help lists"
        return message, getattr(exc, "exit_code", EXIT_USAGE)
    if isinstance(exc, ProcessFailure | DivergenceError) and not isinstance(exc, ConfigError):
        # A process died or timed out, the loop diverged: not the input's fault.
        return str(exc), EXIT_FAILURE
    if isinstance(exc, TestbedError):
        return str(exc), EXIT_USAGE
    if type(exc).__name__ == "ZError":  # zenoh's own: a peer or router unreachable, an address in use
        return f"zenoh: {zenoh_error_text(exc)}", EXIT_FAILURE
    if isinstance(exc, MemoryError):
        return ("out of memory (a shorter --duration needs less: see the limits in ncs simulate --help)",
                EXIT_FAILURE)
    if isinstance(exc, OSError):
        where = f"{exc.filename}: " if exc.filename else ""
        what = exc.strerror or errno.errorcode.get(exc.errno or 0, "") or str(exc)
        return f"{where}{_first_lower(what)}", EXIT_FAILURE
    return (f"unexpected {type(exc).__name__}: {exc} (this is a bug: rerun with --debug or {DEBUG_ENV}=1 "
            "for the traceback, and report it)", EXIT_FAILURE)


def print_error(message: str) -> None:
    """``error: message`` on stderr, as typed (rich markup escaped), on one line however wide."""
    Console(stderr=True, soft_wrap=True).print(f"[bold red]error:[/] {escape(message)}")


def quiet_flag_placeholders(command: Any) -> None:
    """Show a flag as ``--json``, not ``--json <bool>``: a flag takes no value, and a placeholder says it does.

    Walks ``command`` and its subcommands, the help option included.
    """
    help_option = command.get_help_option(typer.Context(command))
    for param in [*command.params, *([help_option] if help_option is not None else [])]:
        if getattr(param, "is_flag", False):
            param.metavar = ""
    for sub in getattr(command, "commands", {}).values():
        quiet_flag_placeholders(sub)


def keep_unencodable() -> None:
    """Output in an encoding without the tables' characters (PYTHONIOENCODING=ascii, a latin-1 terminal):
    write those as escapes rather than fail the command on its first ‖ or –."""
    for stream in (sys.stdout, sys.stderr):
        encoding = (getattr(stream, "encoding", None) or "").lower().replace("-", "").replace("_", "")
        if stream is not None and hasattr(stream, "reconfigure") and encoding not in ("utf8", "utf8sig"):
            with contextlib.suppress(Exception):  # a stream that cannot be reconfigured stays as it is
                stream.reconfigure(errors="backslashreplace")


class OneLineErrors(TyperGroup):
    """The application's group: every error ends as one line and an exit code (see the module)."""

    def invoke(self, ctx: Any) -> Any:
        try:
            return super().invoke(ctx)
        except KeyboardInterrupt as exc:  # typer would end it as a silent 130: say so, in one line
            raise Interrupted(signal.SIGINT) from exc

    def main(self, args: Sequence[str] | None = None, prog_name: str | None = None,
             complete_var: str | None = None, standalone_mode: bool = True, one_line_errors: bool = False,
             **extra: Any) -> Any:
        argv = list(sys.argv[1:] if args is None else args)
        keep_unencodable()
        debug = debug_enabled(argv)
        argv = [a for a in argv if a != DEBUG_FLAG]
        quiet_flag_placeholders(self)
        if not (standalone_mode and one_line_errors):
            return super().main(argv, prog_name, complete_var, standalone_mode=standalone_mode, **extra)
        try:
            code = super().main(argv, prog_name, complete_var, standalone_mode=False, **extra)
        except BaseException as exc:  # every error ends the same way
            if isinstance(exc, SystemExit):
                raise
            if isinstance(exc, typer.Exit | typer.Abort) and not isinstance(exc, KeyboardInterrupt):
                sys.exit(getattr(exc, "exit_code", EXIT_FAILURE))
            if type(exc).__name__ == "NoArgsIsHelpError":
                typer.echo(exc.format_message(), err=True)  # type: ignore[attr-defined]
                sys.exit(EXIT_USAGE)
            message, status = error_line(exc)
            if debug and not isinstance(exc, typer.TyperException):
                traceback.print_exception(exc, file=sys.stderr)  # for a bug report; the exit code stays
            print_error(message)
            sys.exit(status)
        sys.exit(code if isinstance(code, int) else 0)
