"""The frame-size limit for a set of expected kinds, written for mutants that survived the 2026-12-20 run.

The rule (network/wire.py's header): a frame of a data- or lockstep-plane kind (Measurement,
Command, Advance, Grant, Ack, Control) is at most MAX_SMALL_FRAME_BYTES long; a Status (a final
report is a few KiB) and a frame of no expected kind may be MAX_FRAME_BYTES long. When several
kinds are expected, the frame may be as long as the most generous of them allows.
"""

from __future__ import annotations

import math

import pytest

from ncs.core.errors import WireError
from ncs.network.wire import (
    MAX_FRAME_BYTES,
    MAX_SMALL_FRAME_BYTES,
    Ack,
    Command,
    Measurement,
    Status,
    decode,
    encode,
    max_frame_bytes,
)
from tests.fuzz_frames import packed


@pytest.mark.parametrize(("expected", "limit"), [
    (None, MAX_FRAME_BYTES),
    (Measurement, MAX_SMALL_FRAME_BYTES),
    (Status, MAX_FRAME_BYTES),
    ((Measurement, Command), MAX_SMALL_FRAME_BYTES),
    ((Status,), MAX_FRAME_BYTES),
    ((Measurement, Status), MAX_FRAME_BYTES),   # the most generous kind sets the limit
    ((Ack, Status, Command), MAX_FRAME_BYTES),
], ids=["none", "Measurement", "Status", "Measurement,Command", "Status,", "Measurement,Status", "Ack,Status,Command"])
def test_the_limit_is_the_most_generous_of_the_kinds_expected(expected, limit: int) -> None:
    assert max_frame_bytes(expected) == limit


def test_two_small_kinds_expected_refuse_a_frame_one_byte_too_long_by_its_size() -> None:
    # Any bytes will do: the size is checked before the checksum.
    frame = b"\x00" * (MAX_SMALL_FRAME_BYTES + 1)
    with pytest.raises(WireError, match=rf"^expected a frame of at most {MAX_SMALL_FRAME_BYTES} bytes, "
                                        rf"got {MAX_SMALL_FRAME_BYTES + 1}$") as caught:
        decode(frame, (Measurement, Command))
    assert caught.value.cause == "size"


def test_a_small_kind_or_a_status_lets_the_same_frame_through_to_the_checksum() -> None:
    frame = b"\x00" * (MAX_SMALL_FRAME_BYTES + 1)
    with pytest.raises(WireError) as caught:
        decode(frame, (Measurement, Status))
    assert caught.value.cause == "crc"


# -- what a Status report may hold ------------------------------------------------------------
# JSON data: maps with string keys, lists, strings, integers, booleans, null and numbers other
# than NaN, at most MAX_DEPTH (16) maps and lists deep, counting the report itself.
def _status(report: dict) -> bytes:
    return encode(Status("relay", "done", 1234, "", report))


def _deep(containers: int, innermost: list | dict) -> dict:
    """``containers`` maps and lists nested, the report a map, ``innermost`` the last of them."""
    value: list | dict = innermost
    for _ in range(containers - 1):
        value = {"a": value}
    return value


REPORT_REFUSED = r"^Status\.report: expected a JSON-like map \(string keys, at most 16 deep\)$"


@pytest.mark.parametrize("report", [
    {"rate": 0.5, "delays": [1.5, -2.0], "worst": math.inf},
    _deep(16, [0.25]),                       # the 16th container a list
    {"a": [_deep(14, {})]},                  # a list with 14 maps below it: 16 in all
    {"a": [[_deep(12, {"b": [1, "x", None, True]})]]},  # 3 + 12 + the innermost list
], ids=["numbers", "list-16th", "list-over-14-maps", "scalars-16th"])
def test_a_report_of_json_data_at_most_16_deep_is_taken(report: dict) -> None:
    assert decode(_status(report), Status).report == report


@pytest.mark.parametrize("report", [
    {"rate": math.nan},
    {"delays": [0.5, math.nan]},
    {"blob": b"\x00"},                       # bytes are not JSON
    _deep(17, []),                           # the 17th container a list
    {"a": [_deep(15, {})]},                  # a list with 15 maps below it: 17 in all
], ids=["nan", "nan-in-list", "bytes", "list-17th", "list-over-15-maps"])
def test_a_report_that_is_not_json_data_or_too_deep_is_refused(report: dict) -> None:
    with pytest.raises(WireError, match=REPORT_REFUSED) as caught:
        decode(_status(report), Status)
    assert caught.value.cause == "schema"


def test_a_frame_exactly_at_its_kinds_limit_passes_the_size_check() -> None:
    frame = b"\x00" * MAX_SMALL_FRAME_BYTES
    for expected in (Measurement, (Measurement, Command)):
        with pytest.raises(WireError) as caught:
            decode(frame, expected)
        assert caught.value.cause == "crc"


# -- what decode takes, and what it says ------------------------------------------------------
MEASUREMENT = Measurement(0, 7, 12, 0.12, 0.135, 1_797_000_000_000_000_000, (0.1, -0.2, 0.3), (0.0, 0.5, -0.5),
                          True, 0.4, 0.1, -0.01, (0.3, -0.2))


def test_a_payload_that_only_converts_to_bytes_decodes_as_its_bytes() -> None:
    import zenoh

    frame = encode(MEASUREMENT)
    for payload in (bytearray(frame), memoryview(frame), zenoh.ZBytes(frame)):  # Zenoh hands over ZBytes
        assert decode(payload, Measurement) == MEASUREMENT


def test_what_fails_in_an_unforeseen_way_is_a_decode_error() -> None:
    with pytest.raises(WireError, match=r"^expected a well-formed frame, got one that fails to decode "
                                        r"\(TypeError\)$") as caught:
        decode("text, not bytes")  # bytes() of a str needs an encoding
    assert caught.value.cause == "decode"


@pytest.mark.parametrize(("items", "match"), [
    ([None, 1], r"^expected schema version 1, got None$"),
    ([2, 1], r"^expected schema version 1, got 2$"),
    ([1.5, 1], r"^expected schema version 1, got 1\.5$"),
    (["1", 1], r"^expected schema version 1, got a str$"),
    ([1, 99], r"^expected a known message kind, got 99$"),
    ([1, -2.2250738585072014e-308], r"^expected a known message kind, got -2\.2250738585072014e-308$"),
    ([1, [1]], r"^expected a known message kind, got a list$"),
], ids=["None", "int", "float", "str", "kind-int", "kind-24-chars", "kind-list"])  # 24 chars: -DBL_MIN
def test_a_wrong_version_or_kind_is_named_in_the_error(items: list, match: str) -> None:
    with pytest.raises(WireError, match=match) as caught:
        decode(packed(items))
    assert caught.value.cause == "schema"


@pytest.mark.parametrize(("value", "text"), [
    (None, "None"), (True, "True"), (-3, "-3"), (0.5, "0.5"),
    (10**23, "1" + "0" * 23),                  # 24 characters: kept whole
    (10**24, "1" + "0" * 20 + "..."),          # 25: cut to 21 and "..."
    ("1", "a str"), (b"\x01", "a bytes"), ({"a": 1}, "a dict"),
], ids=["None", "bool", "int", "float", "24-chars", "25-chars", "str", "bytes", "dict"])
def test_a_value_in_an_error_message_is_at_most_24_characters_and_never_an_objects_repr(value, text: str) -> None:
    from ncs.network.wire import _short

    assert _short(value) == text
