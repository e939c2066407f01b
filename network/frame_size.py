"""Frame sizes on the wire, by arithmetic (no encoder needed).

The in-process simulation offers messages to the same link models as the relay, and
rate limits depend on sizes, so it needs the exact byte count of each frame. A frame is
``msgpack([version, kind, *fields]) ‖ CRC-32``; msgpack encodes Python floats in 9 bytes,
wall-clock stamps in ns (≥ 2³²) in 9, and small non-negative ints in 1, 2, 3, 5 or 9
bytes. ``tests/test_frame_size.py`` checks these against :func:`network.wire.encode`.
"""

from __future__ import annotations

CRC_BYTES = 4
FLOAT = 9
WALL_STAMP = 9


def uint_size(value: int) -> int:
    """Bytes msgpack uses for the int ``value`` (negative ones too: an Ack may carry -1)."""
    if value < 0:
        if value >= -32:
            return 1
        return 2 if value >= -(1 << 7) else 3 if value >= -(1 << 15) else 5 if value >= -(1 << 31) else 9
    if value < 128:
        return 1
    return 2 if value < (1 << 8) else 3 if value < (1 << 16) else 5 if value < (1 << 32) else 9


def measurement_size(robot: int, seq: int, k: int) -> int:
    """Bytes of a ``Measurement`` frame (15 array items: header, 13 fields)."""
    ints = uint_size(robot) + uint_size(seq) + uint_size(k)
    floats = 2 * FLOAT + (1 + 3 * FLOAT) * 2 + 3 * FLOAT + (1 + 2 * FLOAT)
    return 1 + 2 + ints + WALL_STAMP + floats + 1 + CRC_BYTES


def command_size(robot: int, seq: int, meas_seq: int, k: int) -> int:
    """Bytes of a ``Command`` frame (11 array items: header, 9 fields)."""
    ints = uint_size(robot) + uint_size(seq) + uint_size(meas_seq) + uint_size(k)
    return 1 + 2 + ints + 2 * FLOAT + 2 * WALL_STAMP + (1 + 2 * FLOAT) + CRC_BYTES
