"""Parsers of option values: each refuses a bad value as ``--option: expected …, got '…'``.

Typer calls them with the text as typed; a :class:`typer.BadParameter` they raise names the
option (see :mod:`ncs.cli.errors`), so every bad value ends as one line and exit code 2
before anything starts or is written.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from pathlib import Path
from typing import get_args

import typer

from ncs.config.profiles import list_profiles
from ncs.controller.laws import LawKind
from ncs.core.errors import ConfigError
from ncs.core.units import parse_duration
from ncs.plant.triggers import TRIGGER_ALIASES, TRIGGER_KINDS, canonical_trigger_kind

CLOCKS = ("lockstep", "realtime")
LAWS: tuple[str, ...] = get_args(LawKind)


def _refuse(expected: str, text: object) -> typer.BadParameter:
    return typer.BadParameter(f"expected {expected}, got {str(text)!r}")


def folder(text: str) -> Path:
    """A folder to write (``--out``): not empty (``''`` would be the working folder) and without control
    characters (a newline in a folder's name breaks every listing of it)."""
    if isinstance(text, Path):
        return text
    if not str(text).strip():
        raise _refuse("a folder's path", text)
    if any(ord(c) < 32 or ord(c) == 127 for c in str(text)):
        raise _refuse("a folder's path without control characters (a newline, a tab)", text)
    return Path(text)


def input_file(text: str) -> Path:
    """A file to read (``--config``): not empty, which ``Path`` would read as the working folder."""
    return path_argument(None, "a file's path")(text)


def path_argument(metavar: str | None, what: str) -> Callable[[str], Path]:
    """:func:`input_file` for an argument, whose errors are named by its ``metavar`` (``DIR``, ``FILE``;
    None: by the option's name), expecting ``what``."""
    def parse(text: str) -> Path:
        if not isinstance(text, Path) and not str(text).strip():
            raise typer.BadParameter(f"expected {what}, got {str(text)!r}", param_hint=metavar)
        return Path(text)

    return parse


def integer(minimum: int, what: str = "an integer", maximum: int | None = None) -> Callable[[str], int]:
    """A parser of whole numbers ≥ ``minimum`` (and ≤ ``maximum`` if given)."""
    expected = f"{what} ≥ {minimum}" if maximum is None else f"{what} from {minimum} to {maximum}"

    def parse(text: str) -> int:
        if isinstance(text, int):
            value = text
        else:
            try:
                value = int(str(text).strip())
            except ValueError:
                raise _refuse(expected, text) from None
        if value < minimum or (maximum is not None and value > maximum):
            raise _refuse(expected, text)
        return value

    return parse


def seconds(text: str) -> float:
    """A number of seconds > 0 (``50``, ``2.5``, or with a unit: ``90s``, ``1500ms``)."""
    expected = "a number of seconds > 0, e.g. 50 or 2.5"
    if isinstance(text, int | float):
        value = float(text)
    else:
        try:
            value = float(str(text).strip())
        except ValueError:
            try:
                value = parse_duration(str(text))
            except ConfigError:
                raise _refuse(expected, text) from None
    if not math.isfinite(value) or value <= 0:
        raise _refuse(expected, text)
    return value


#: The longest a process or ncs start waits for the others (a day: a longer wait is a typo, 1e300).
MAX_WAIT_S = 86_400.0


def wait_seconds(text: str) -> float:
    """A wait (``--wait``): :func:`seconds`, at most :data:`MAX_WAIT_S`."""
    value = seconds(text)
    if value > MAX_WAIT_S:
        raise _refuse(f"a number of seconds > 0 and at most {MAX_WAIT_S:g} (a day)", text)
    return value


def choice(options: tuple[str, ...], aliases: dict[str, str] | None = None) -> Callable[[str], str]:
    """A parser of one of ``options`` (or an alias of one), returning the canonical name."""
    aliases = aliases or {}
    listed = ", ".join(options) + (f" (or {', '.join(aliases)})" if aliases else "")

    def parse(text: str) -> str:
        name = aliases.get(text, text)
        if name not in options:
            raise _refuse(f"one of {listed}", text)
        return name

    return parse


def trigger_kind(text: str) -> str:
    """A trigger kind by any of its names, canonical (``lambda`` → ``event``)."""
    try:
        return canonical_trigger_kind(text)
    except ConfigError:
        raise _refuse(f"one of {', '.join(TRIGGER_KINDS)} (or {', '.join(TRIGGER_ALIASES)})", text) from None


def profile(text: str) -> str:
    names = list_profiles()
    if text not in names:
        raise _refuse(f"one of {', '.join(names)}", text)
    return text


def run_key(text: str) -> str:
    """A run id that is one key chunk: letters, digits, '-' and '_'."""
    if not text or not re.fullmatch(r"[A-Za-z0-9_-]+", text):
        raise _refuse("letters, digits, '-' or '_' (one key chunk, as in ncs/<ID>/)", text)
    return text


clock = choice(CLOCKS)
law = choice(LAWS)
