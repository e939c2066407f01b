"""The wire format: every message the testbed sends, and its encoding.

A frame is ``msgpack([SCHEMA_VERSION, kind, field_1, …, field_n]) ‖ CRC-32(body)`` with
the CRC as 4 big-endian bytes. :func:`decode` checks, in order, the length (before any
parsing: at most :data:`MAX_FRAME_BYTES`, or the expected kinds' own limit), the CRC (a
flipped bit anywhere is rejected here; it is unkeyed, so it guards against noise only, see
:mod:`network.auth` for authentication), the msgpack structure, the schema version (the
int 1: not 1.0, not True), the kind, the field count and each field's type and finiteness,
and raises :class:`~core.errors.WireError` on the first failure, with its ``cause``.
Nothing else ever leaves :func:`decode`, whatever the bytes (a property test checks it),
and its messages name types, never the offending values (whose ``repr`` may itself fail,
e.g. on a list nested a thousand deep). Nothing unvalidated reaches the control code.

Data-plane kinds carry a sequence number per link, the simulated time of the sample
(``t_sim``), the simulated time at which they take effect (``t_deliver``; the relay sets
it) and the sender's wall clock in ns.
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Callable, Iterable
from dataclasses import dataclass, fields
from operator import attrgetter
from typing import Any, TypeVar, dataclass_transform, get_type_hints

import msgpack

from ncs.core.errors import WireError
from ncs.core.signals import SensorSample

SCHEMA_VERSION = 1
CRC_BYTES = 4
#: The longest frame :func:`decode` parses at all (a final Status report is a few KiB).
MAX_FRAME_BYTES = 64 * 1024
#: The longest frame of each data- and lockstep-plane kind: far above what they encode to
#: (a Measurement is about 180 bytes), far below what would cost time to parse.
MAX_SMALL_FRAME_BYTES = 512

_T = TypeVar("_T")
Vec2 = tuple[float, float]
Vec3 = tuple[float, float, float]

#: Every message type by its kind, in the order they are declared below.
_BY_KIND: dict[int, type] = {}


@dataclass_transform(frozen_default=True)
def _message(kind: int) -> Callable[[type[_T]], type[_T]]:
    """Declare a message type of wire kind ``kind``: a frozen dataclass that encode and decode know."""
    def declare(cls: type[_T]) -> type[_T]:
        if kind in _BY_KIND:
            raise TypeError(f"expected a new kind for {cls.__name__}, got {kind}, {_BY_KIND[kind].__name__}'s")
        message = dataclass(frozen=True)(cls)
        message.KIND = kind  # type: ignore[attr-defined]
        _BY_KIND[kind] = message
        return message

    return declare


@_message(1)
class Measurement:
    """Sensor sample at an event, plant → controller (data plane, uplink)."""

    robot: int
    seq: int
    k: int
    t_sim: float
    t_deliver: float
    t_wall_ns: int
    e: Vec3
    e_dot: Vec3
    rate_valid: bool
    v_r: float
    omega_r: float
    v_r_dot: float
    u_applied: Vec2

    @property
    def sample(self) -> SensorSample:
        """The sensor sample this frame carries."""
        return SensorSample(self.k, self.t_sim, self.e, self.e_dot, self.rate_valid, self.v_r, self.omega_r,
                            self.v_r_dot, self.u_applied)

    @classmethod
    def of(cls, robot: int, seq: int, sample: SensorSample, t_deliver: float, t_wall_ns: int) -> Measurement:
        """The frame of ``sample``, the ``seq``-th measurement of ``robot``."""
        return cls(robot, seq, sample.k, sample.t, t_deliver, t_wall_ns, sample.e, sample.e_dot, sample.rate_valid,
                   sample.v_r, sample.omega_r, sample.v_r_dot, sample.u_applied)


@_message(2)
class Command:
    """Control input, controller → plant (data plane, downlink).

    ``meas_seq`` names the measurement it answers; ``meas_wall_ns`` is that
    measurement's wall stamp, for the measurement-to-command latency.
    """

    robot: int
    seq: int
    meas_seq: int
    k: int
    t_sim: float
    t_deliver: float
    t_wall_ns: int
    meas_wall_ns: int
    u: Vec2


@_message(10)
class Advance:
    """Lockstep: the plant has sent ``meas_sent`` measurements; deliver all before ``t_until``."""

    robot: int
    k: int
    t_until: float
    meas_sent: int


@_message(11)
class Grant:
    """Lockstep: every command due before ``t_until`` is out (``cmds_delivered`` in all);
    nothing else is due before ``horizon`` unless the plant transmits again."""

    robot: int
    t_until: float
    horizon: float
    cmds_delivered: int


@_message(12)
class Ack:
    """Lockstep: the controller has handled measurement ``meas_seq`` and sent ``cmds_sent``."""

    robot: int
    meas_seq: int
    cmds_sent: int


@_message(13)
class Stopped:
    """Lockstep, a fleet's plant worker → relay, before its Advance: robot ``robot``'s loop diverged
    at ``t_sim`` and has stopped; nothing more is delivered to its controller."""

    robot: int
    t_sim: float


@_message(20)
class Status:
    """A process's state (ready, running, done, failed) with an optional JSON-like report."""

    role: str
    state: str
    pid: int
    detail: str
    report: dict


@_message(21)
class Control:
    """Orchestrator → all: ``start`` (with the wall-clock origin) or ``stop``."""

    action: str
    t0_wall_ns: int


MESSAGE_TYPES: tuple[type, ...] = tuple(_BY_KIND.values())
_FIELDS = {cls: [(f.name, get_type_hints(cls)[f.name]) for f in fields(cls)] for cls in MESSAGE_TYPES}
#: Float fields that may be ±inf on the wire (never NaN): a grant's horizon when nothing is queued.
MAY_BE_INFINITE = frozenset({"horizon"})


#: How deep a map field (a Status report) may nest.
MAX_DEPTH = 16


def _json_like(value: Any, depth: int) -> bool:
    """Whether ``value`` is JSON data (str keys) at most ``depth`` levels deep, checked without recursion."""
    stack = [(value, depth)]
    while stack:
        item, left = stack.pop()
        kind = type(item)
        if kind is dict:
            if left <= 0 or any(type(key) is not str for key in item):
                return False
            stack.extend((v, left - 1) for v in item.values())
        elif kind is list:
            if left <= 0:
                return False
            stack.extend((v, left - 1) for v in item)
        elif kind is float:
            if item != item:
                return False
        elif kind not in (str, int, bool) and item is not None:
            return False
    return True


def _validator(cls: type, name: str, tp: Any) -> Callable[[Any], Any]:
    """A checker for one field, built once per message kind: decoding runs it on every frame."""
    where = f"{cls.__name__}.{name}"
    allow_inf = name in MAY_BE_INFINITE

    def fail(expected: str, value: Any) -> WireError:
        return WireError(f"{where}: expected {expected}, got {type(value).__name__}")

    if tp is bool:
        def check(value: Any) -> Any:
            if value is True or value is False:
                return value
            raise fail("bool", value)
    elif tp is int:
        def check(value: Any) -> Any:
            if type(value) is int:  # bool is not an int on the wire
                return value
            raise fail("int", value)
    elif tp is float:
        def check(value: Any) -> Any:
            kind = type(value)
            if kind is not float:
                if kind is not int:
                    raise fail("float", value)
                value = float(value)
            if not math.isfinite(value):
                if math.isnan(value):
                    raise WireError(f"{where}: expected a number, got NaN", "range")
                if not allow_inf:
                    raise WireError(f"{where}: expected a finite number, got {value}", "range")
            return value
    elif tp is str:
        def check(value: Any) -> Any:
            if type(value) is str:
                return value
            raise fail("str", value)
    elif tp is dict:
        def check(value: Any) -> Any:
            if type(value) is not dict:
                raise WireError(f"{where}: expected map, got {type(value).__name__}")
            if not _json_like(value, MAX_DEPTH):
                raise WireError(f"{where}: expected a JSON-like map (string keys, at most {MAX_DEPTH} deep)")
            return value
    elif tp in (Vec2, Vec3):
        size = 2 if tp == Vec2 else 3
        items = [_validator(cls, f"{name}[{i}]", float) for i in range(size)]

        def check(value: Any) -> Any:
            if not isinstance(value, list | tuple) or len(value) != size:
                what = f"{len(value)} items" if isinstance(value, list | tuple) else type(value).__name__
                raise WireError(f"{where}: expected {size} numbers, got {what}")
            return tuple(item(v) for item, v in zip(items, value, strict=True))
    else:  # pragma: no cover
        raise TypeError(f"{where}: unsupported type {tp}")
    return check


_VALIDATORS = {cls: [(name, _validator(cls, name, tp)) for name, tp in spec] for cls, spec in _FIELDS.items()}
if any(len(spec) < 2 for spec in _FIELDS.values()):  # attrgetter of one name gives a value, not a tuple
    raise TypeError("every message kind needs at least two fields")
_GETTERS = {cls: attrgetter(*(name for name, _ in spec)) for cls, spec in _FIELDS.items()}
_POSITIONS = {cls: {name: i for i, (name, _) in enumerate(spec)} for cls, spec in _FIELDS.items()}


@dataclass(frozen=True)
class _FastPath:
    """What a well-formed frame of one kind looks like, checked with a few calls per frame.

    A frame whose field types are exactly the expected ones and whose numbers are finite
    needs no per-field work; any other frame goes to the per-field validators, which
    either accept it (e.g. an int where a float is due) or say what is wrong.
    """

    types: tuple[type, ...]
    vectors: tuple[tuple[int, tuple[type, ...]], ...]
    finite: tuple[int, ...]
    not_nan: tuple[int, ...]

    @classmethod
    def of(cls, spec: list[tuple[str, Any]]) -> _FastPath:
        types, vectors, finite, not_nan = [], [], [], []
        for i, (name, tp) in enumerate(spec):
            if tp in (Vec2, Vec3):
                types.append(list)
                vectors.append((i, (float,) * (2 if tp == Vec2 else 3)))
            else:
                types.append(tp)
                if tp is float:
                    (not_nan if name in MAY_BE_INFINITE else finite).append(i)
        return cls(tuple(types), tuple(vectors), tuple(finite), tuple(not_nan))

    def build(self, message_type: type, values: list[Any]) -> Any | None:
        """The message, or None if the frame needs the full validation."""
        if tuple(map(type, values)) != self.types:
            return None
        total = 0.0
        for i, types in self.vectors:
            vector = values[i]
            if tuple(map(type, vector)) != types:
                return None
            total += sum(vector)
            values[i] = tuple(vector)
        for i in self.finite:
            total += values[i]
        for i in self.not_nan:
            if values[i] != values[i]:
                return None
        # inf − inf and NaN are NaN: one test covers every number (an overflowing sum of
        # finite numbers only sends the frame the slow way).
        if total - total != 0.0:
            return None
        return message_type(*values)


_MAX_BYTES = {cls: MAX_SMALL_FRAME_BYTES for cls in (Measurement, Command, Advance, Grant, Ack, Control)}
_FAST_PATHS = {cls: _FastPath.of(spec) for cls, spec in _FIELDS.items() if dict not in (tp for _, tp in spec)}


def encode(message: Any) -> bytes:
    """Encode a message as a checksummed frame."""
    getter = _GETTERS.get(type(message))
    if getter is None:
        raise WireError(f"expected one of {', '.join(c.__name__ for c in MESSAGE_TYPES)}, "
                        f"got {type(message).__name__}")
    return _frame(message.KIND, getter(message))


def _frame(kind: int, values: Iterable[Any]) -> bytes:
    # msgpack writes tuples as arrays, as it does lists.
    body = msgpack.packb([SCHEMA_VERSION, kind, *values], use_bin_type=True)
    return body + zlib.crc32(body).to_bytes(CRC_BYTES, "big")


def encode_with(message: Any, **changes: Any) -> bytes:
    """The frame of ``message`` with ``changes`` to its fields: ``encode(dataclasses.replace(message,
    **changes))`` without building the changed message (the realtime relay re-times every delayed frame)."""
    getter = _GETTERS.get(type(message))
    if getter is None:
        return encode(message)  # raises WireError, naming the types it expected
    values = list(getter(message))
    positions = _POSITIONS[type(message)]
    for name, value in changes.items():
        if name not in positions:
            raise TypeError(f"{type(message).__name__}: expected one of its fields, got {name!r}")
        values[positions[name]] = value
    return _frame(message.KIND, values)


def max_frame_bytes(expected: type | tuple[type, ...] | None = None) -> int:
    """The longest frame :func:`decode` accepts when it expects ``expected``."""
    if expected is None:
        return MAX_FRAME_BYTES
    allowed = expected if isinstance(expected, tuple) else (expected,)
    return max(_MAX_BYTES.get(cls, MAX_FRAME_BYTES) for cls in allowed)


def _short(value: Any) -> str:
    """A value for an error message, without ever calling an arbitrary object's repr."""
    if value is None or type(value) in (bool, int, float):
        text = repr(value)
        return text if len(text) <= 24 else text[:21] + "..."
    return f"a {type(value).__name__}"


def decode(frame: bytes, expected: type | tuple[type, ...] | None = None) -> Any:
    """Decode and validate a frame; optionally require its kind to be ``expected``.

    Raises :class:`~core.errors.WireError`, and nothing else, for any frame that is not a
    valid message (of an expected kind).
    """
    try:
        return _decode(frame, expected)
    except WireError:
        raise
    except Exception as exc:  # RecursionError, MemoryError-free by the size limit, anything unforeseen
        raise WireError(f"expected a well-formed frame, got one that fails to decode ({type(exc).__name__})",
                        "decode") from None


def _decode(frame: bytes, expected: type | tuple[type, ...] | None) -> Any:
    if type(frame) is not bytes:
        frame = bytes(frame)
    limit = _MAX_BYTES.get(expected, MAX_FRAME_BYTES) if type(expected) is type else max_frame_bytes(expected)
    if len(frame) <= CRC_BYTES:
        raise WireError(f"expected a frame longer than {CRC_BYTES} bytes, got {len(frame)}", "size")
    if len(frame) > limit:
        raise WireError(f"expected a frame of at most {limit} bytes, got {len(frame)}", "size")
    body, crc = frame[:-CRC_BYTES], frame[-CRC_BYTES:]
    if zlib.crc32(body).to_bytes(CRC_BYTES, "big") != crc:
        raise WireError("checksum mismatch: frame corrupted", "crc")
    try:
        items = msgpack.unpackb(body, raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several unrelated types
        raise WireError(f"expected a msgpack array, got undecodable bytes ({type(exc).__name__})",
                        "decode") from None
    if type(items) is not list or len(items) < 2:
        raise WireError(f"expected [version, kind, ...], got {type(items).__name__}")
    version, kind = items[0], items[1]
    if type(version) is not int or version != SCHEMA_VERSION:
        raise WireError(f"expected schema version {SCHEMA_VERSION}, got {_short(version)}")
    cls = _BY_KIND.get(kind) if type(kind) is int else None
    if cls is None:
        raise WireError(f"expected a known message kind, got {_short(kind)}")
    if expected is not None and cls is not expected:
        allowed = expected if isinstance(expected, tuple) else (expected,)
        if cls not in allowed:
            raise WireError(f"expected {' or '.join(c.__name__ for c in allowed)}, got {cls.__name__}")
    values = items[2:]
    fast = _FAST_PATHS.get(cls)
    if fast is not None:
        message = fast.build(cls, values[:])
        if message is not None:
            return message
    spec = _VALIDATORS[cls]
    if len(values) != len(spec):
        raise WireError(f"{cls.__name__}: expected {len(spec)} fields, got {len(values)}")
    return cls(**{name: check(v) for (name, check), v in zip(spec, values, strict=True)})
