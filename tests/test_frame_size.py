"""The arithmetic frame sizes equal the encoder's."""

from __future__ import annotations

import time

import pytest

from ncs.network.frame_size import command_size, measurement_size
from ncs.network.wire import Command, Measurement, encode

SEQS = [0, 1, 127, 128, 255, 256, 4999, 65535, 65536, 2**32 - 1, 2**32]


@pytest.mark.parametrize("seq", SEQS)
@pytest.mark.parametrize("k", [0, 130, 5000, 70000])
def test_measurement_size_matches_encoder(seq: int, k: int) -> None:
    frame = encode(Measurement(0, seq, k, 0.01, 0.01, time.time_ns(), (0.1, -0.2, 0.3), (0.0, 0.0, 0.0),
                               True, 0.5, 0.1, 0.0, (0.2, -0.1)))
    assert len(frame) == measurement_size(0, seq, k)


@pytest.mark.parametrize("seq", SEQS)
@pytest.mark.parametrize("meas_seq", [0, 200, 70000])
def test_command_size_matches_encoder(seq: int, meas_seq: int) -> None:
    now = time.time_ns()
    frame = encode(Command(3, seq, meas_seq, 17, 0.02, 0.02, now, now, (0.5, -1.0)))
    assert len(frame) == command_size(3, seq, meas_seq, 17)
