"""A summary is written whole or not at all: write_json_atomic under injected faults and SIGKILL, and reruns;
so are the tables' records and the figures."""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
from pathlib import Path

import pytest

import ncs.experiments.rundir as rundir
from ncs.config.loading import load_config
from ncs.experiments.rundir import is_complete_run, simulate_to_dir
from ncs.loop.tracefile import write_json_atomic
from tests.cli_helpers import ROOT

OLD = {"run": "old", "values": list(range(50))}
NEW = {"run": "new", "values": list(range(5000))}


class Crash(Exception):
    """Stands for the process dying at that point."""


def _raise(*args, **kwargs):
    raise Crash("injected")


_FDOPEN = os.fdopen


class _HalfWriter:
    """A file that takes half of what it is given, then the writer dies."""

    def __init__(self, handle) -> None:
        self.handle = handle

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.handle.close()

    def write(self, data) -> None:
        self.handle.write(data[: len(data) // 2])
        self.handle.flush()
        raise Crash("injected")


def _open_half(fd, *args, **kwargs):
    return _HalfWriter(_FDOPEN(fd, *args, **kwargs))


@pytest.mark.parametrize("previous", [None, OLD], ids=["no-previous-file", "previous-file"])
@pytest.mark.parametrize(("target", "fault"), [
    ("os.fdopen", _open_half),   # half the payload written, then the writer dies
    ("os.fsync", _raise),        # the data never reached the disk
    ("os.replace", _raise),      # the rename never happened
], ids=["mid-dump", "fsync", "replace"])
def test_a_writer_that_dies_leaves_the_previous_file_or_none(tmp_path: Path, monkeypatch, previous, target,
                                                             fault) -> None:
    path = tmp_path / "summary.json"
    if previous is not None:
        path.write_text(json.dumps(previous))
    monkeypatch.setattr(target, fault)
    with pytest.raises(Crash, match="injected"):
        write_json_atomic(path, NEW)
    monkeypatch.undo()
    if previous is None:
        assert not path.exists()
    else:
        assert json.loads(path.read_text()) == previous
    # Nor is the temporary file left behind.
    assert [p.name for p in tmp_path.iterdir()] == ([] if previous is None else ["summary.json"])


def test_a_writer_that_lives_replaces_the_file_whole(tmp_path: Path) -> None:
    path = tmp_path / "summary.json"
    path.write_text(json.dumps(OLD))
    write_json_atomic(path, NEW)
    assert json.loads(path.read_text()) == NEW
    assert [p.name for p in tmp_path.iterdir()] == ["summary.json"]  # no temporary file left behind


def test_a_rerun_into_a_folder_drops_the_old_summary_before_it_runs(tmp_path: Path, monkeypatch) -> None:
    out = tmp_path / "run"
    config = load_config(None, ["duration=0.2"])
    simulate_to_dir(config, 0, out)
    assert is_complete_run(out)
    monkeypatch.setattr(rundir, "simulate", _raise)  # the rerun dies mid-simulation
    with pytest.raises(Crash):
        simulate_to_dir(config, 1, out)
    # An old summary would make the half-rewritten folder look like a finished run.
    assert not (out / "summary.json").exists() and not is_complete_run(out)


def test_a_distributed_rerun_into_a_folder_drops_the_old_summary_before_it_runs(tmp_path: Path,
                                                                               monkeypatch) -> None:
    from ncs.runtime.session import ZenohOptions
    from ncs.runtime.supervisor import Orchestrator, RunRequest

    out = tmp_path / "run"
    out.mkdir()
    (out / "summary.json").write_text(json.dumps(OLD))
    monkeypatch.setattr(Orchestrator, "_run_key", _raise)  # the rerun dies before any process starts
    with pytest.raises(Crash):
        Orchestrator(RunRequest(load_config(None), 0, "lockstep", out, ZenohOptions())).execute()
    assert not (out / "summary.json").exists()


WRITER = """
import sys
from pathlib import Path
from ncs.loop.tracefile import write_json_atomic
path, n = Path(sys.argv[1]), 0
while True:
    print("begin", n, flush=True)
    write_json_atomic(path, {"n": n, "data": [n] * 200_000})
    print("end", n, flush=True)
    n += 1
"""


@pytest.mark.integration
@pytest.mark.alone  # a busy writer and a busy wait: it would take the CPU of a realtime test beside it
def test_a_writer_killed_at_random_points_never_leaves_a_torn_file(tmp_path: Path) -> None:
    path = tmp_path / "summary.json"
    rng = random.Random(14)
    mid_write = 0
    seen: set[int] = set()
    for _ in range(12):
        child = subprocess.Popen([sys.executable, "-c", WRITER, str(path)], cwd=ROOT, stdout=subprocess.PIPE,
                                 text=True)
        try:
            assert child.stdout.readline().startswith("begin")
            # Wait for a random number of completed writes (0 to 3), then kill at a random point after.
            for _ in range(rng.randrange(4)):
                assert child.stdout.readline().startswith("end")
                assert child.stdout.readline().startswith("begin")
            spin = rng.randrange(200_000)
            while spin:  # a random delay without sleeping: busy work of random length
                spin -= 1
            child.send_signal(signal.SIGKILL)
            log = child.stdout.read().split()
        finally:
            child.kill()
            child.wait()
        mid_write += not log or log[-2] == "begin"
        if path.exists():
            payload = json.loads(path.read_text())  # never torn: it parses, and is one whole payload
            n = payload["n"]
            assert payload["data"] == [n] * 200_000
            seen.add(n)
    assert mid_write >= 6, "the kills should mostly land inside a write"
    assert seen, "some writes should have completed"


def _a_trace():
    """A short run's trace with what a CSV writer must get right: NaN rows (a stopped robot's), −0.0,
    ±inf, and floats that need all 17 digits."""
    import dataclasses

    import numpy as np

    from ncs.loop.simulation import simulate

    trace = simulate(load_config(None, ["duration=0.5"]), 0).trace
    q = trace.q.copy()
    q[-3:] = np.nan
    q[0] = (-0.0, np.inf, -np.inf)
    q[1] = (0.1 + 0.2, 1e-310, 2.0 ** 60)
    return dataclasses.replace(trace, q=q)


def test_the_trace_is_what_a_csv_writer_makes_of_its_rows(tmp_path: Path) -> None:
    """write_trace joins the lines itself, for speed: they must be the csv module's, byte for byte."""
    import csv
    import io

    from ncs.loop.tracefile import TRACE_COLUMNS, read_csv, trace_row, write_trace

    trace = _a_trace()
    write_trace(tmp_path / "trace.csv", trace)
    expected = io.StringIO(newline="")
    writer = csv.writer(expected)
    writer.writerow(TRACE_COLUMNS)
    writer.writerows(trace_row(trace, k) for k in range(trace.t.size))
    assert (tmp_path / "trace.csv").read_bytes() == expected.getvalue().encode()
    assert read_csv(tmp_path / "trace.csv")["x"].tobytes() == trace.q[:, 0].tobytes()


def test_a_trace_join_that_dies_leaves_the_previous_trace(tmp_path: Path, monkeypatch) -> None:
    from ncs.loop import tracefile

    path = tmp_path / "trace.csv"
    path.write_text("the previous run's trace\n")
    monkeypatch.setattr(tracefile.os, "fsync", _raise)
    with pytest.raises(Crash):
        tracefile.write_trace(path, _a_trace())
    assert path.read_text() == "the previous run's trace\n"
    assert [p.name for p in tmp_path.iterdir() if p.name != "trace.csv"] == [".trace.csv.partial"]
    assert rundir._a_runs_leftover(".trace.csv.partial")


def test_a_figure_that_fails_to_save_leaves_the_file_before_whole(tmp_path: Path, monkeypatch) -> None:
    import matplotlib.figure

    from ncs.experiments.plots import save_figure

    (tmp_path / "fig.svg").write_text("the figure before")
    real = matplotlib.figure.Figure.savefig

    def half_then_fail(self, target, **kwargs):
        if kwargs.get("format") == "svg":
            target.write(b"<svg half")
            raise OSError("disk full")
        return real(self, target, **kwargs)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", half_then_fail)
    fig = matplotlib.figure.Figure()
    fig.add_subplot().plot([0, 1], [0, 1])
    with pytest.raises(OSError, match="disk full"):
        save_figure(fig, tmp_path, "fig", ("png", "svg"))
    assert (tmp_path / "fig.svg").read_text() == "the figure before"
    assert (tmp_path / "fig.png").read_bytes().startswith(b"\x89PNG")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fig.png", "fig.svg"]  # no temporary file left


def test_a_record_file_that_fails_to_write_leaves_the_file_before_whole(tmp_path: Path) -> None:
    from ncs.experiments.records import write_records_csv

    class Unprintable(float):
        def __repr__(self) -> str:
            raise ValueError("cannot print")

    path = tmp_path / "table.csv"
    path.write_text("a,b\n1,2\n")
    records = [{"a": 1.0, "b": 2.0}] * 100 + [{"a": Unprintable(3.0), "b": 4.0}]
    with pytest.raises(ValueError, match="cannot print"):
        write_records_csv(path, ("a", "b"), records)
    assert path.read_text() == "a,b\n1,2\n"
    assert [p.name for p in tmp_path.iterdir()] == ["table.csv"]
    write_records_csv(path, ("a", "b"), records[:2])
    assert path.read_bytes() == b"a,b\r\n1.0,2.0\r\n1.0,2.0\r\n"
