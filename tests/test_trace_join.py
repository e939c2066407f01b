"""join_traces, the fast join of a plant's trace with its controller's updates, writes what the plain join writes.

The plain join is ``write_trace(merge_trace(pad_rows(read_csv(plant), n), controller, config))``: it reads
every number with ``float`` and formats every one again with ``repr``. join_traces keeps the plant's text
instead and reads with numpy; these tests hold it to the plain join's bytes and arrays, bit for bit.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ncs.config.loading import load_config
from ncs.loop.tracefile import PLANT_COLUMNS, IncrementalCsv, join_traces, merge_trace, pad_rows, read_csv, write_trace

#: inf and NaN in a posture error make the sliding variable warn, in both joins alike.
pytestmark = pytest.mark.filterwarnings("ignore::RuntimeWarning")

CONFIG = load_config(None, ["duration=0.5"])
UPDATES = {"k": np.array([0.0, 2.0, 2.0, 7.0]), "w_norm": np.array([0.5, 0.25, 1e-310, 3.0]),
           "rho": np.array([0.1, -0.0, 0.3, math.inf])}
SPECIAL = [-0.0, math.inf, -math.inf, math.nan, 1e-310, 5e-324, 2.0 ** 60, 0.1 + 0.2, 1e16, 1e-5, 123456789.123]


def _row(k: int, values: list[float], transmit: bool) -> list:
    """A row as the plant writes it: k, 16 floats around transmit, fault."""
    return [k, *values[:13], transmit, *values[13:15], 0]


def _write_plant(path: Path, rows: list[list], tail: str = "") -> Path:
    with IncrementalCsv(path, PLANT_COLUMNS) as csv_file:
        for row in rows:
            csv_file.write(row)
    if tail:
        with open(path, "a", newline="") as handle:
            handle.write(tail)
    return path


def _plain(plant: Path, out: Path, n: int | None):
    trace = merge_trace(pad_rows(read_csv(plant), n or 0), UPDATES, CONFIG)
    write_trace(out, trace)
    return trace


def _assert_same(tmp_path: Path, plant: Path, n: int | None = None) -> None:
    """The same bytes and arrays as the plain join, or the same kind of error."""
    try:
        expected = _plain(plant, tmp_path / "plain.csv", n)
    except Exception as exc:  # whatever the plain join raises, the fast one must raise too
        with pytest.raises(type(exc)):
            join_traces(plant, UPDATES, CONFIG, tmp_path / "fast.csv", n)
        return
    got = join_traces(plant, UPDATES, CONFIG, tmp_path / "fast.csv", n)
    assert (tmp_path / "fast.csv").read_bytes() == (tmp_path / "plain.csv").read_bytes()
    for name, array in expected.arrays().items():
        assert getattr(got, name).dtype == array.dtype, name
        assert getattr(got, name).tobytes() == array.tobytes(), name


def _rows(n: int) -> list[list]:
    rng = np.random.default_rng(7)
    rows = []
    for k in range(n):
        values = rng.normal(size=15).tolist()
        values[k % 15] = SPECIAL[k % len(SPECIAL)]
        rows.append(_row(k, values, bool(k % 3 == 0)))
    return rows


def test_a_plant_trace_with_every_kind_of_float_joins_to_the_same_bytes(tmp_path: Path) -> None:
    _assert_same(tmp_path, _write_plant(tmp_path / "plant.csv", _rows(51)))


def test_a_short_trace_is_padded_as_the_plain_join_pads_it(tmp_path: Path) -> None:
    _assert_same(tmp_path, _write_plant(tmp_path / "plant.csv", _rows(20)), n=51)


def test_a_torn_last_line_is_dropped_as_read_csv_drops_it(tmp_path: Path) -> None:
    plant = _write_plant(tmp_path / "plant.csv", _rows(10), tail="10,0.1,0.2,0.3")
    _assert_same(tmp_path, plant, n=51)
    assert join_traces(plant, UPDATES, CONFIG, tmp_path / "t.csv").t.size == 10


@pytest.mark.parametrize("edit, why", [
    (lambda text: text.replace(",0.0,", ",0,", 1), "a bare integer where a float's repr has a point"),
    (lambda text: text.replace("k,t,", "k,time,", 1), "another header"),
    (lambda text: text.replace(",True,", ",yes,", 1), "a transmit flag that is not True or False"),
    (lambda text: text.replace("\r\n", '\r\n"', 2).replace('\r\n"', "\r\n", 1), "a quote, which csv reads"),
    (lambda text: text.replace("\r\n", "\r", 3).replace("\r", "\r\n", 2), "a line break inside a row"),
])
def test_a_file_the_fast_join_does_not_recognise_is_joined_the_plain_way(tmp_path: Path, edit, why) -> None:
    rows = _rows(12)
    rows[4][2] = 0.0
    plant = _write_plant(tmp_path / "plant.csv", rows)
    text = plant.read_bytes().decode()
    edited = edit(text)
    assert edited != text, why
    plant.write_text(edited, newline="")
    _assert_same(tmp_path, plant)


def test_a_number_nothing_can_read_fails_both_joins_alike(tmp_path: Path) -> None:
    plant = _write_plant(tmp_path / "plant.csv", _rows(5))
    lines = plant.read_bytes().decode().split("\r\n")
    fields = lines[2].split(",")
    fields[3] = "abc"
    lines[2] = ",".join(fields)
    plant.write_text("\r\n".join(lines), newline="")
    with pytest.raises(ValueError):
        _plain(plant, tmp_path / "plain.csv", None)
    _assert_same(tmp_path, plant)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(st.lists(st.floats(allow_nan=True, allow_infinity=True, allow_subnormal=True), min_size=15,
                         max_size=15), min_size=1, max_size=12),
       st.lists(st.booleans(), min_size=12, max_size=12))
def test_any_floats_join_to_the_plain_joins_bytes(tmp_path: Path, values: list[list[float]], sent: list[bool]) -> None:
    rows = [_row(k, row, sent[k]) for k, row in enumerate(values)]
    _assert_same(tmp_path, _write_plant(tmp_path / "plant.csv", rows), n=len(rows) + 2)


_FIELD = st.one_of(st.integers(-10**20, 10**20), st.floats(allow_nan=True, allow_infinity=True, allow_subnormal=True),
                   st.booleans(), st.floats(allow_nan=True).map(np.float64),
                   st.integers(-2**63, 2**63 - 1).map(np.int64), st.booleans().map(np.bool_))


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(st.lists(_FIELD, min_size=1, max_size=18), min_size=1, max_size=10), st.integers(1, 4))
def test_the_trace_writer_writes_what_csv_writes(tmp_path: Path, rows: list[list], batch: int) -> None:
    """IncrementalCsv joins a row's fields itself (csv's writer cost twice as much): the same text, field
    for field, numpy's scalars included, whether rows come one at a time or several in one write."""
    import csv
    import io

    expected = io.StringIO(newline="")
    writer = csv.writer(expected)
    writer.writerow(PLANT_COLUMNS)
    for row in rows:
        writer.writerow(row)
    path = tmp_path / "rows.csv"
    with IncrementalCsv(path, PLANT_COLUMNS) as out:
        for start in range(0, len(rows), batch):
            chunk = rows[start:start + batch]
            if len(chunk) == 1:
                out.write(chunk[0], float(start))
            else:
                out.write_rows(chunk, float(start))
    assert path.read_bytes().decode() == expected.getvalue()
