"""Malformed frames for the receivers' fuzz tests: every way a stranger's bytes can be wrong.

:func:`malformed` yields ``n`` frames for a key that expects messages like ``valid``, drawn
from a seeded generator, in equal shares of: random bytes, truncations, bit flips (with the
CRC recomputed, so that the decoder's later checks are reached), wrong versions (2, 1.0,
True, "1"), wrong kinds, wrong field types, NaN and ±inf in every float, deep nesting,
huge arrays, and payloads up to 1 MB.
"""

from __future__ import annotations

import math
import random
import zlib
from collections.abc import Iterator
from dataclasses import astuple
from typing import Any

import msgpack

from ncs.network.wire import CRC_BYTES, SCHEMA_VERSION, encode

ONE_MB = 1 << 20
_LONG = random.Random(7).randbytes(ONE_MB)  # made once: a long payload is its prefix, changed at the front


def with_crc(body: bytes) -> bytes:
    return body + zlib.crc32(body).to_bytes(CRC_BYTES, "big")


def packed(items: Any) -> bytes:
    return with_crc(msgpack.packb(items, use_bin_type=True))


def _items(message: Any) -> list:
    return [SCHEMA_VERSION, message.KIND, *[list(v) if isinstance(v, tuple) else v for v in astuple(message)]]


def _nested(depth: int) -> bytes:
    """[version, kind] with the version a list nested ``depth`` deep (whose repr raises RecursionError)."""
    # msgpack.packb refuses to nest this deep, so the array headers are written by hand.
    return with_crc(b"\x92" + b"\x91" * depth + b"\x01" + b"\x01")


def _strange_value(rng: random.Random) -> Any:
    return rng.choice([None, True, False, "x" * rng.randint(0, 40), b"\x00\x01", -1, 2**63 - 1, -(2**63), 2**64 - 1,
                       1e300, -1e300, math.nan, math.inf, -math.inf, [], {}, [[[]]], {"a": [1, {"b": None}]},
                       msgpack.ExtType(5, b"zz"), 0.5, 3])


def malformed(valid: Any, n: int, seed: int = 0) -> Iterator[bytes]:
    """``n`` malformed frames, each of them refused by a receiver that expects ``type(valid)``."""
    rng = random.Random(seed)
    good = encode(valid)
    body = good[:-CRC_BYTES]
    items = _items(valid)
    huge = [packed([SCHEMA_VERSION, items[1], *([0] * size)]) for size in (100, 10_000)]
    makers = [
        lambda: rng.randbytes(rng.randint(0, 300)),                                   # random bytes
        lambda: good[:rng.randint(0, len(good) - 1)],                                 # truncations
        lambda: good[:-CRC_BYTES] + bytes(b ^ 0xFF for b in good[-CRC_BYTES:]),       # a bad CRC
        lambda: with_crc(_flip(body, rng)),                                           # bit flips, CRC recomputed
        lambda: packed([rng.choice([2, 0, 1.0, True, "1", None, [1]]), *items[1:]]),   # wrong versions
        lambda: packed([SCHEMA_VERSION, rng.choice([0, 3, 99, -1, 1.0, True, "1"]), *items[2:]]),  # wrong kinds
        lambda: packed(_retyped(items, rng)),                                         # wrong field types
        lambda: packed(_non_finite(items, rng)),                                      # NaN and inf
        lambda: packed(items[: rng.randint(0, len(items) - 1)] or [SCHEMA_VERSION]),  # missing fields
        lambda: _nested(rng.choice([100, 1000, 5000])),                               # deep nesting
        lambda: rng.choice(huge),                                                     # huge arrays
        lambda: rng.randbytes(8) + _LONG[:rng.choice([600, 70_000, ONE_MB])],         # long payloads, up to 1 MB
    ]
    for i in range(n):
        yield makers[i % len(makers)]()


def _flip(body: bytes, rng: random.Random) -> bytes:
    data = bytearray(body)
    for _ in range(rng.randint(1, 4)):
        data[rng.randrange(len(data))] ^= 1 << rng.randrange(8)
    return bytes(data)


def _retyped(items: list, rng: random.Random) -> list:
    changed = list(items)
    i = rng.randrange(2, len(changed))
    value = _strange_value(rng)
    while type(value) is type(changed[i]):
        value = _strange_value(rng)
    changed[i] = value
    return changed


def _non_finite(items: list, rng: random.Random) -> list:
    changed = list(items)
    floats = [i for i, v in enumerate(changed) if type(v) is float] or [2]
    changed[rng.choice(floats)] = rng.choice([math.nan, math.inf, -math.inf])
    return changed
