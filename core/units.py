"""Familiar units for link parameters, parsed to SI and formatted back.

Conventions follow ``tc``/netem, so that a value copied from a ``tc qdisc … netem`` line means
the same here:

- durations: ``s``, ``ms``, ``us`` (also ``µs``), ``ns``; a bare number is in seconds.
- fractions: ``2%``; a bare number is a fraction in [0, 1] (``0.02``).
- rates: ``bit``, ``kbit``, ``mbit``, ``gbit``, ``tbit`` are bits per second in powers of
  1000; ``kibit``, ``mibit``, ``gibit`` in powers of 1024; ``bps``, ``kbps``, ``mbps``,
  ``gbps`` are **bytes** per second (×8), exactly as tc reads them (``64kbps`` is 512 000
  bit/s, not 64 000). A bare number is in bit/s. Case is ignored.
- sizes: ``b`` bytes, ``kb``/``k``, ``mb``/``m``, ``gb``/``g`` in powers of 1024 bytes (tc's
  convention); ``bit``, ``kbit``, ``mbit`` in bits (must come to whole bytes). A bare integer
  is in bytes.

Every parser takes the value as a string or a plain number and raises
:class:`~core.errors.ConfigError` naming ``name`` when it is not understood. The
formatters write six significant digits in these units, for humans (``describe()``); the parsers
read them back.

:data:`Duration`, :data:`Fraction`, :data:`Rate` and :data:`Size` are the field types of the
configuration models: the one parser of each kind of unit, run once as the value is validated,
whether it comes from TOML, ``--set``, a command-line flag or a sweep axis.
"""

from __future__ import annotations

import math
import re
from typing import Annotated, Any

from pydantic import BeforeValidator, WithJsonSchema

from ncs.core.errors import ConfigError
from ncs.core.validation import show

_NUMBER_WITH_UNIT = re.compile(r"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*([a-zA-Zµ%]*)\s*$")

DURATION_UNITS: dict[str, float] = {"": 1.0, "s": 1.0, "sec": 1.0, "ms": 1e-3, "msec": 1e-3, "us": 1e-6,
                                    "usec": 1e-6, "µs": 1e-6, "ns": 1e-9}
RATE_UNITS: dict[str, float] = {
    "": 1.0, "bit": 1.0, "kbit": 1e3, "mbit": 1e6, "gbit": 1e9, "tbit": 1e12,
    "kibit": 1024.0, "mibit": 1024.0**2, "gibit": 1024.0**3,
    # tc reads "bps" as bytes per second: keep that, surprising as it is.
    "bps": 8.0, "kbps": 8e3, "mbps": 8e6, "gbps": 8e9, "tbps": 8e12,
}
SIZE_UNITS_BITS: dict[str, int] = {
    "": 8, "b": 8, "k": 8 * 1024, "kb": 8 * 1024, "m": 8 * 1024**2, "mb": 8 * 1024**2,
    "g": 8 * 1024**3, "gb": 8 * 1024**3, "bit": 1, "kbit": 1024, "mbit": 1024**2,
}


def _label(name: str) -> str:
    return f"{name}: " if name else ""


def _split(value: str | float | int, name: str, what: str, units: dict) -> tuple[float, str]:
    """The number and lower-cased unit of ``value``; plain numbers have the unit ``""``."""
    if isinstance(value, bool):
        raise ConfigError(f"{_label(name)}expected {what}, got {show(value)}")
    if isinstance(value, int | float):
        number, unit = float(value), ""
    elif isinstance(value, str):
        match = _NUMBER_WITH_UNIT.match(value)
        if match is None:
            raise ConfigError(f"{_label(name)}expected {what}, got {show(value)}")
        number, unit = float(match.group(1)), match.group(2).lower()
        if unit not in units:
            raise ConfigError(f"{_label(name)}expected {what} (units {', '.join(u for u in units if u)}), "
                              f"got {show(value)}")
    else:
        raise ConfigError(f"{_label(name)}expected {what}, got {show(value)}")
    if not math.isfinite(number):
        raise ConfigError(f"{_label(name)}expected {what}, got {show(value)}")
    return number, unit


def _non_negative_scaled(value: str | float | int, name: str, what: str, example: str,
                         units: dict[str, float]) -> float:
    number, unit = _split(value, name, f"{what} like {example}", units)
    if number < 0:
        raise ConfigError(f"{_label(name)}expected {what} ≥ 0 like {example}, got {show(value)}")
    return number * units[unit]


def parse_duration(value: str | float | int, name: str = "") -> float:
    """A duration in s from ``"20ms"``, ``"1.5s"``, ``"250us"`` or a number of seconds.

    Returns
    -------
    float
        Seconds, ≥ 0.
    """
    return _non_negative_scaled(value, name, "a duration", '"20ms"', DURATION_UNITS)


def parse_fraction(value: str | float | int, name: str = "") -> float:
    """A probability in [0, 1] from ``"2%"`` or a bare fraction ``0.02``."""
    what = 'a fraction like "2%" or 0.02'
    try:
        if isinstance(value, str) and value.strip().endswith("%"):
            number, _ = _split(value.strip()[:-1], name, what, {"": 1.0})
            number /= 100.0
        else:
            number, _ = _split(value, name, what, {"": 1.0})
    except ConfigError:  # as typed: "50%%" is no fraction, whatever the part before its last %
        raise ConfigError(f"{_label(name)}expected {what}, got {show(value)}") from None
    if not 0.0 <= number <= 1.0:
        raise ConfigError(f"{_label(name)}expected {what} in [0, 1], got {show(value)}")
    return number


def parse_rate(value: str | float | int, name: str = "") -> float:
    """A rate in bit/s from ``"64kbit"``, ``"1.5mbit"``, ``"100kbps"`` (bytes/s, as tc) or bit/s."""
    return _non_negative_scaled(value, name, "a rate", '"64kbit"', RATE_UNITS)


def parse_size(value: str | float | int, name: str = "") -> int:
    """A size in whole bytes from ``"1500b"``, ``"2kb"`` (2048 bytes, as tc), ``"64bit"`` or a count."""
    what = 'a size like "1500b"'
    number, unit = _split(value, name, what, SIZE_UNITS_BITS)
    bits = number * SIZE_UNITS_BITS[unit]
    if number < 0 or bits % 8 != 0:
        raise ConfigError(f"{_label(name)}expected {what} of whole bytes ≥ 0, got {show(value)}")
    return int(bits // 8)


# -- the unit-aware field types of the configuration ----------------------------------------------
def _schema(description: str, number: dict[str, Any], suffix: str) -> WithJsonSchema:
    """A plain number, or a string of a number and a unit."""
    text = {"type": "string", "pattern": r"^\s*[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?\s*" + suffix + r"\s*$"}
    return WithJsonSchema({"anyOf": [number, text], "description": description})


#: Seconds: a number of seconds, or ``"20ms"``, ``"1.5s"``, ``"250us"``, ``"3ns"``.
Duration = Annotated[float, BeforeValidator(parse_duration),
                     _schema('a duration >= 0: seconds, or a string like "20ms" (s, ms, us, ns)',
                             {"type": "number", "minimum": 0}, "[a-zA-Zµ]*")]
#: A probability in [0, 1]: a bare fraction, or a percentage ``"2%"``.
Fraction = Annotated[float, BeforeValidator(parse_fraction),
                     _schema('a fraction in [0, 1], or a percentage like "2%"',
                             {"type": "number", "minimum": 0, "maximum": 1}, "%?")]
#: bit/s: a number of bit/s, or ``"64kbit"``, ``"1.5mbit"``, ``"100kbps"`` (bytes/s, as tc reads it).
Rate = Annotated[float, BeforeValidator(parse_rate),
                 _schema('a rate >= 0: bit/s, or a string like "64kbit" (bit, kbit, mbit, gbit, kibit, mibit; '
                         "bps, kbps, mbps are bytes/s, as in tc)", {"type": "number", "minimum": 0}, "[a-zA-Z]*")]
#: Whole bytes: a count of bytes, or ``"1500b"``, ``"2kb"`` (2048 bytes, as tc), ``"64bit"``.
Size = Annotated[int, BeforeValidator(parse_size),
                 _schema('a size in whole bytes: a count, or a string like "1500b" (b, kb, mb, gb in powers of '
                         "1024; bit, kbit, mbit)", {"type": "integer", "minimum": 0}, "[a-zA-Z]*")]


def _scaled(number: float, units: list[tuple[str, float]]) -> str:
    """``number`` in the largest unit that keeps it ≥ 1, to six significant digits."""
    for unit, scale in units:
        if abs(number) >= scale:
            return f"{number / scale:.6g}{unit}"
    unit, scale = units[-1]
    return f"{number / scale:.6g}{unit}"


def format_duration(seconds: float) -> str:
    """``0.02`` → ``"20ms"``."""
    if seconds == 0:
        return "0s"
    return _scaled(seconds, [("s", 1.0), ("ms", 1e-3), ("us", 1e-6), ("ns", 1e-9)])


def format_fraction(fraction: float) -> str:
    """``0.02`` → ``"2%"``."""
    return f"{fraction * 100:.6g}%"


def format_rate(bits_per_second: float) -> str:
    """``64000.0`` → ``"64kbit"`` (always in bits, never tc's byte-based ``bps``)."""
    if bits_per_second == 0:
        return "unlimited"
    return _scaled(bits_per_second, [("gbit", 1e9), ("mbit", 1e6), ("kbit", 1e3), ("bit", 1.0)])


def format_size(size_bytes: int) -> str:
    """``1500`` → ``"1500B"``."""
    return f"{size_bytes}B"
