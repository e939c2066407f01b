"""The wire format: round trips, and every malformed frame refused at the edge."""

from __future__ import annotations

import dataclasses
import math
import zlib

import msgpack
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ncs.core.errors import WireError
from ncs.network.wire import (
    CRC_BYTES,
    SCHEMA_VERSION,
    Ack,
    Advance,
    Command,
    Control,
    Grant,
    Measurement,
    Status,
    Stopped,
    decode,
    encode,
    encode_with,
)

MEASUREMENT = Measurement(0, 7, 12, 0.12, 0.135, 1_797_000_000_000_000_000, (0.1, -0.2, 0.3), (0.0, 0.5, -0.5),
                          True, 0.4, 0.1, -0.01, (0.3, -0.2))
MESSAGES = [
    MEASUREMENT,
    Command(0, 3, 7, 12, 0.135, 0.15, 1_797_000_000_000_000_001, 1_797_000_000_000_000_000, (0.5, -1.0)),
    Advance(0, 12, 0.13, 8),
    Grant(0, 0.13, math.inf, 4),
    Ack(0, -1, 4),
    Stopped(3, 7.52),
    Status("relay", "done", 1234, "", {"links": {"uplink": {"sent": 3}}}),
    Control("start", 1_797_000_000_000_000_000),
]


def frame_of(items: list) -> bytes:
    body = msgpack.packb(items, use_bin_type=True)
    return body + zlib.crc32(body).to_bytes(CRC_BYTES, "big")


def measurement_items(**changes) -> list:
    fields = dict(vars(MEASUREMENT), **changes)
    return [SCHEMA_VERSION, Measurement.KIND, *[list(v) if isinstance(v, tuple) else v for v in fields.values()]]


@pytest.mark.parametrize("message", MESSAGES, ids=lambda m: type(m).__name__)
def test_every_kind_round_trips_exactly(message) -> None:
    assert decode(encode(message), type(message)) == message


BAD_FRAMES = [
    (b"\x01\x02", WireError, "expected a frame longer than 4 bytes"),
    (encode(MEASUREMENT)[:-1] + b"\x00", WireError, "checksum mismatch"),
    (frame_of([SCHEMA_VERSION + 1, 1]), WireError, "expected schema version 1, got 2"),
    (frame_of([SCHEMA_VERSION, 99]), WireError, "expected a known message kind, got 99"),
    (frame_of({"a": 1}), WireError, r"expected \[version, kind, ...\], got dict"),
    (frame_of(measurement_items()[:-1]), WireError, "Measurement: expected 13 fields, got 12"),
    (frame_of(measurement_items(seq=True)), WireError, "Measurement.seq: expected int, got bool"),
    (frame_of(measurement_items(seq=1.0)), WireError, "Measurement.seq: expected int, got float"),
    (frame_of(measurement_items(t_sim="0.1")), WireError, "Measurement.t_sim: expected float, got str"),
    (frame_of(measurement_items(t_sim=math.nan)), WireError, "Measurement.t_sim: expected a number, got NaN"),
    (frame_of(measurement_items(t_sim=math.inf)), WireError, "Measurement.t_sim: expected a finite number"),
    (frame_of(measurement_items(rate_valid=1)), WireError, "Measurement.rate_valid: expected bool, got int"),
    (frame_of(measurement_items(e=[0.1, 0.2])), WireError, r"Measurement.e: expected 3 numbers"),
    (frame_of(measurement_items(e=[0.1, "x", 0.3])), WireError, r"Measurement.e\[1\]: expected float, got str"),
    (frame_of(measurement_items(u_applied=[0.1, math.nan])), WireError, r"u_applied\[1\]: expected a number"),
    (b"\xc1" * 8 + zlib.crc32(b"\xc1" * 8).to_bytes(CRC_BYTES, "big"), WireError, "undecodable bytes"),
]


@pytest.mark.parametrize(("frame", "exc", "match"), BAD_FRAMES)
def test_malformed_frames_are_refused(frame: bytes, exc: type, match: str) -> None:
    with pytest.raises(exc, match=match):
        decode(frame)


def test_the_expected_kind_is_enforced() -> None:
    with pytest.raises(WireError, match="expected Command, got Measurement"):
        decode(encode(MEASUREMENT), Command)


def test_ints_are_accepted_as_floats() -> None:
    assert decode(frame_of(measurement_items(t_sim=1)), Measurement).t_sim == 1.0


@settings(max_examples=300, deadline=None)
@given(st.integers(min_value=0, max_value=len(encode(MEASUREMENT)) * 8 - 1))
def test_any_single_flipped_bit_is_rejected(bit: int) -> None:
    frame = bytearray(encode(MEASUREMENT))
    frame[bit // 8] ^= 0x80 >> (bit % 8)
    with pytest.raises(WireError):
        decode(bytes(frame), Measurement)


def _full_validation(items: list):
    """What decode gives without its fast path: the per-field validators' verdict."""
    import ncs.network.wire as wire

    cls = wire._BY_KIND[items[1]]
    spec = wire._VALIDATORS[cls]
    try:
        return cls(**{name: check(v) for (name, check), v in zip(spec, items[2:], strict=True)})
    except WireError as exc:
        return type(exc)


_numbers = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-5, 5),
                     st.sampled_from([1e308, -1e308, 5e-324]))


@settings(max_examples=400, deadline=None)
@given(t_sim=_numbers, e=st.tuples(_numbers, _numbers, _numbers), v_r=_numbers)
def test_the_fast_path_agrees_with_full_validation(t_sim, e, v_r) -> None:
    # decode's fast path takes only frames whose types are exact and numbers finite; every
    # other frame must meet the same verdict as field-by-field validation.
    items = measurement_items(t_sim=t_sim, e=list(e), v_r=v_r)
    expected = _full_validation(items)
    try:
        got = decode(frame_of(items), Measurement)
    except WireError as exc:
        got = type(exc)
    # repr, not ==: 1 == 1.0 and -0.0 == 0.0, but a decoded field must have the very same value.
    assert repr(got) == repr(expected)


def test_large_finite_numbers_are_accepted() -> None:
    # Their sum overflows to inf, which must only send the frame the slow way.
    message = decode(frame_of(measurement_items(e=[1e308, 1e308, 1e308], v_r=1e308)), Measurement)
    assert message.e == (1e308, 1e308, 1e308)


@pytest.mark.parametrize(("horizon", "ok"), [(math.inf, True), (-math.inf, True), (math.nan, False), (0.5, True)])
def test_a_grant_horizon_may_be_infinite_but_not_nan(horizon: float, ok: bool) -> None:
    frame = frame_of([SCHEMA_VERSION, Grant.KIND, 0, 0.13, horizon, 4])
    if ok:
        assert decode(frame, Grant).horizon == horizon
    else:
        with pytest.raises(WireError, match=r"Grant\.horizon: expected a number, got NaN"):
            decode(frame, Grant)


# -- the per-field checkers and the fast path, as the module builds them at import ---------------
def _checker(cls: type, name: str):
    """The checker of one field, built anew (decode uses the ones built at import)."""
    import ncs.network.wire as wire

    return wire._validator(cls, name, dict(wire._FIELDS[cls])[name])


CHECKS = [  # (kind, field, value, what the checker gives)
    (Measurement, "seq", 3, 3),
    (Measurement, "seq", -4, -4),
    (Measurement, "t_sim", 0.25, 0.25),
    (Measurement, "t_sim", 2, 2.0),             # an int where a float is due becomes a float
    (Grant, "horizon", math.inf, math.inf),     # the one float that may be infinite
    (Grant, "horizon", -math.inf, -math.inf),
    (Measurement, "rate_valid", True, True),
    (Measurement, "rate_valid", False, False),
    (Status, "role", "relay", "relay"),
    (Status, "report", {"a": 1}, {"a": 1}),
    (Measurement, "e", [0.1, -2, 0.3], (0.1, -2.0, 0.3)),
    (Measurement, "u_applied", (1, 2.5), (1.0, 2.5)),
]


@pytest.mark.parametrize(("cls", "name", "value", "expected"), CHECKS)
def test_a_fields_checker_accepts_and_normalises(cls: type, name: str, value, expected) -> None:
    assert repr(_checker(cls, name)(value)) == repr(expected)


def _nested(depth: int) -> dict:
    value: dict = {}
    for _ in range(depth - 1):
        value = {"a": value}
    return value


CHECK_ERRORS = [  # (kind, field, value, match)
    (Measurement, "seq", True, r"^Measurement\.seq: expected int, got bool$"),
    (Measurement, "seq", 1.0, r"^Measurement\.seq: expected int, got float$"),
    (Measurement, "t_sim", "0.1", r"^Measurement\.t_sim: expected float, got str$"),
    (Measurement, "t_sim", None, r"^Measurement\.t_sim: expected float, got NoneType$"),
    (Measurement, "t_sim", math.nan, r"^Measurement\.t_sim: expected a number, got NaN$"),
    (Measurement, "t_sim", math.inf, r"^Measurement\.t_sim: expected a finite number, got inf$"),
    (Measurement, "t_sim", -math.inf, r"^Measurement\.t_sim: expected a finite number, got -inf$"),
    (Grant, "horizon", math.nan, r"^Grant\.horizon: expected a number, got NaN$"),
    (Measurement, "rate_valid", 1, r"^Measurement\.rate_valid: expected bool, got int$"),
    (Status, "role", 3, r"^Status\.role: expected str, got int$"),
    (Status, "report", [1], r"^Status\.report: expected map, got list$"),
    (Measurement, "e", [0.1, 0.2], r"^Measurement\.e: expected 3 numbers, got 2 items$"),
    (Measurement, "e", "abc", r"^Measurement\.e: expected 3 numbers, got str$"),
    (Measurement, "e", [0.1, "x", 0.3], r"^Measurement\.e\[1\]: expected float, got str$"),
    (Measurement, "u_applied", [0.1, math.nan], r"^Measurement\.u_applied\[1\]: expected a number, got NaN$"),
    (Measurement, "u_applied", [0.1, 0.2, 0.3], r"^Measurement\.u_applied: expected 2 numbers"),
    (Status, "report", {"a": {1: 2}}, r"^Status\.report: expected a JSON-like map \(string keys, at most 16 deep\)$"),
    (Status, "report", _nested(17), r"^Status\.report: expected a JSON-like map \(string keys, at most 16 deep\)$"),
]


@pytest.mark.parametrize(("cls", "name", "value", "match"), CHECK_ERRORS)
def test_a_fields_checker_refuses_with_the_field_named(cls: type, name: str, value, match: str) -> None:
    with pytest.raises(WireError, match=match) as raised:
        _checker(cls, name)(value)
    # A number that is no number, or infinite, is implausible (range); anything else malformed (schema).
    assert raised.value.cause == ("range" if "a number" in match or "finite" in match else "schema")


def test_a_map_16_deep_is_json_like() -> None:
    assert _checker(Status, "report")(_nested(16)) == _nested(16)




def test_a_checker_refuses_a_type_the_wire_has_not() -> None:
    import ncs.network.wire as wire

    with pytest.raises(TypeError, match=r"^Measurement\.x: unsupported type"):
        wire._validator(Measurement, "x", bytes)


def test_the_fast_path_of_each_kind_lists_its_fields_by_hand() -> None:
    import ncs.network.wire as wire

    measurement = wire._FastPath.of(wire._FIELDS[Measurement])
    # robot seq k t_sim t_deliver t_wall_ns e e_dot rate_valid v_r omega_r v_r_dot u_applied
    assert measurement.types == (int, int, int, float, float, int, list, list, bool, float, float, float, list)
    assert measurement.vectors == ((6, (float,) * 3), (7, (float,) * 3), (12, (float,) * 2))
    assert (measurement.finite, measurement.not_nan) == ((3, 4, 9, 10, 11), ())
    grant = wire._FastPath.of(wire._FIELDS[Grant])  # robot t_until horizon cmds_delivered
    assert (grant.types, grant.vectors, grant.finite, grant.not_nan) == ((int, float, float, int), (), (1,), (2,))
    items = [0, 0.5, math.inf, 3]
    assert grant.build(Grant, items) == Grant(0, 0.5, math.inf, 3)
    assert grant.build(Grant, [0, 0.5, math.nan, 3]) is None  # the slow way says why


EXACT_ERRORS = [  # (frame, expected kind, the whole message)
    (b"\x00" * 4, None, r"^expected a frame longer than 4 bytes, got 4$"),
    (encode(MEASUREMENT)[:-1] + b"\x00", None, r"^checksum mismatch: frame corrupted$"),
    (frame_of(5), None, r"^expected \[version, kind, \.\.\.\], got int$"),
    (frame_of([SCHEMA_VERSION]), None, r"^expected \[version, kind, \.\.\.\], got list$"),
    (frame_of([SCHEMA_VERSION, True, *measurement_items()[2:]]), None,
     r"^expected a known message kind, got True$"),  # a bool is not a kind, though True == 1
    (frame_of([SCHEMA_VERSION, Status.KIND, "relay", "done", 1, "", {1: 2}]), None, r"^expected a msgpack array, "
     r"got undecodable bytes \(ValueError\)$"),  # names the type, never the bytes
    (encode(MEASUREMENT), (Command, Ack), r"^expected Command or Ack, got Measurement$"),
    (encode(MEASUREMENT), Advance, r"^expected Advance, got Measurement$"),
]


@pytest.mark.parametrize(("frame", "expected", "match"), EXACT_ERRORS)
def test_a_refused_frame_says_exactly_why(frame: bytes, expected, match: str) -> None:
    with pytest.raises(WireError, match=match):
        decode(frame, expected)


def test_a_well_formed_frame_skips_the_per_field_checks(monkeypatch) -> None:
    import ncs.network.wire as wire

    def per_field(value):
        raise AssertionError("the per-field checks ran")

    monkeypatch.setitem(wire._VALIDATORS, Measurement, [(name, per_field) for name, _ in wire._VALIDATORS[Measurement]])
    assert decode(encode(MEASUREMENT), Measurement) == MEASUREMENT
    # An int for a float goes the slow way; decode turns the checker's failure into a WireError.
    with pytest.raises(WireError, match=r"fails to decode \(AssertionError\)$"):
        decode(frame_of(measurement_items(t_sim=1)), Measurement)




def test_one_of_several_expected_kinds_is_accepted() -> None:
    assert decode(encode(MEASUREMENT), (Command, Measurement)) == MEASUREMENT


@pytest.mark.parametrize("message", MESSAGES, ids=lambda m: type(m).__name__)
def test_encode_with_changes_one_field_and_nothing_else(message) -> None:
    def other(value):  # a different value of the same type
        return value + ("x" if isinstance(value, str) else 1)

    changed = {field.name: other(getattr(message, field.name)) for field in dataclasses.fields(message)[:2]}
    frame = encode_with(message, **changed)
    assert frame == encode(dataclasses.replace(message, **changed))
    assert decode(frame, type(message)) == dataclasses.replace(message, **changed)
    assert encode_with(message) == encode(message)


@pytest.mark.parametrize(("message", "changes", "exc", "match"), [
    (MEASUREMENT, {"t_delivered": 1.0}, TypeError, "Measurement: expected one of its fields, got 't_delivered'"),
    (object(), {}, WireError, "^expected one of Measurement, .*, got object$"),
])
def test_encode_with_refuses_what_is_no_field_or_no_message(message, changes, exc, match) -> None:
    with pytest.raises(exc, match=match):
        encode_with(message, **changes)


def test_encode_refuses_what_is_no_message() -> None:
    with pytest.raises(WireError, match=r"^expected one of Measurement, Command, Advance, Grant, Ack, Stopped, Status, "
                                         r"Control, got object$"):
        encode(object())


