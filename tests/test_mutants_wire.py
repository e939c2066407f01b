"""The frame-size limit for a set of expected kinds, written for mutants that survived the 2026-12-20 run.

The rule (network/wire.py's header): a frame of a data- or lockstep-plane kind (Measurement,
Command, Advance, Grant, Ack, Control) is at most MAX_SMALL_FRAME_BYTES long; a Status (a final
report is a few KiB) and a frame of no expected kind may be MAX_FRAME_BYTES long. When several
kinds are expected, the frame may be as long as the most generous of them allows.
"""

from __future__ import annotations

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
    max_frame_bytes,
)


@pytest.mark.parametrize(("expected", "limit"), [
    (None, MAX_FRAME_BYTES),
    (Measurement, MAX_SMALL_FRAME_BYTES),
    (Status, MAX_FRAME_BYTES),
    ((Measurement, Command), MAX_SMALL_FRAME_BYTES),
    ((Status,), MAX_FRAME_BYTES),
    ((Measurement, Status), MAX_FRAME_BYTES),   # the most generous kind sets the limit
    ((Ack, Status, Command), MAX_FRAME_BYTES),
])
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
