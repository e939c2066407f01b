"""Run directories of in-process runs, and reading any run directory back.

``ncs simulate --out DIR`` writes the same layout as ``ncs run --out DIR`` (less the
process logs and the per-process CSVs): ``config.toml``, ``trace.csv`` written while the
simulation goes (flushed at least every 0.5 s) and ``summary.json``, written last and
atomically, so that a directory with a readable ``summary.json`` is a finished run.

A directory is one of three kinds: a *run* (``summary.json``), a *compare* (``event/`` and
``time/`` runs) or a *sweep* (``sweep.json``, or a ``sweep_spec.json`` while it is
unfinished).
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ncs.config.loading import config_to_dict, dumps_toml, load_config
from ncs.config.scenario import ScenarioConfig
from ncs.controller.sliding import sliding_variable
from ncs.core.errors import ConfigError
from ncs.loop.metrics import compute_metrics
from ncs.loop.simulation import simulate
from ncs.loop.summary import DIRECTIONS, Receivers, SimulateSummary, dump, messages_of, now, run_identity
from ncs.loop.trace import Trace
from ncs.loop.tracefile import TRACE_COLUMNS, IncrementalCsv, read_csv, trace_row, write_json_atomic, write_trace

SUMMARY = "summary.json"
SWEEP_SUMMARY = "sweep.json"
SWEEP_SPEC = "sweep_spec.json"
COMPARE_SIDES = ("event", "time")

#: Told (simulated time s, events so far) after every sample.
ProgressCallback = Callable[[float, int], None]


class RunDirError(ConfigError):
    """A path is not a run, compare or sweep directory, or one of its files is unreadable."""


def write_config(out: Path, config: ScenarioConfig) -> None:
    """``config.toml``: the fully resolved scenario, so the directory records exactly what ran."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.toml").write_text(dumps_toml(config_to_dict(config)))


def simulate_to_dir(config: ScenarioConfig, seed: int, out: Path | None,
                    progress: ProgressCallback | None = None) -> tuple[Trace, dict[str, Any]]:
    """Run :func:`loop.simulation.simulate`, writing a run directory when ``out`` is given.

    Parameters
    ----------
    config, seed
        The scenario and its seed.
    out
        The run directory, or None for no files.
    progress
        Optional; told the simulated time and the number of events after every sample.

    Returns
    -------
    The trace and the summary (what ``summary.json`` holds: a :class:`loop.summary.SimulateSummary`).
    """
    writer: IncrementalCsv | None = None
    if out is not None:
        write_config(out, config)
        # A stale summary would make a half-rewritten directory look finished.
        (out / SUMMARY).unlink(missing_ok=True)
        writer = IncrementalCsv(out / "trace.csv", TRACE_COLUMNS)
    events = 0

    def observe(k: int, buffers: Trace) -> None:
        nonlocal events
        events += bool(buffers.transmit[k])
        if writer is not None:
            # s is computed for the whole trace at the end; the same formula row by row gives the same bits.
            s_k = sliding_variable(buffers.e[k], buffers.v_r[k], config.surface)
            writer.write(trace_row(buffers, k, s_k))
        if progress is not None:
            progress(float(buffers.t[k]), events)

    observer = observe if (writer is not None or progress is not None) else None
    started = time.perf_counter()
    try:
        networked = simulate(config, seed, observer=observer)
        trace = networked.trace
    finally:
        if writer is not None:
            writer.close()
    wall = time.perf_counter() - started
    links = networked.links
    summary = dump(SimulateSummary(
        kind="simulate",
        clock="in-process",
        run_id=out.name if out is not None else "in-process",
        **run_identity(config, seed),
        created=now(),
        wall_s=wall,
        **compute_metrics(trace, config).as_dict(),
        messages=messages_of({d: links[d]["sent"] for d in DIRECTIONS}),
        links={d: {"emulator": links[d]} for d in DIRECTIONS},
        receivers=Receivers(**networked.receivers),
        channel=networked.channels or None,
    ))
    if out is not None:
        _rewrite_trace_if_different(out / "trace.csv", trace)
        write_json_atomic(out / SUMMARY, summary)
    return trace, summary


def _rewrite_trace_if_different(path: Path, trace: Trace) -> None:
    """The final file must equal ``write_trace`` of the result.

    Rows are written as samples are made; s is computed row by row and, behind a delayed
    link, ‖Ŵ‖ and ϱ̂ are only known once the measurement's answer comes, so check and rewrite.
    """
    written = read_csv(path)
    same = (np.array_equal(np.column_stack([written["s1"], written["s2"]]), trace.s)
            and np.array_equal(written["w_norm"], trace.w_norm) and np.array_equal(written["rho"], trace.rho))
    if not same:
        tmp = path.with_name(f".{path.name}.tmp")
        write_trace(tmp, trace)
        os.replace(tmp, path)


def is_complete_run(path: Path) -> bool:
    """Whether ``path`` holds a finished run: a ``summary.json`` that parses and has the metrics (a fleet's too)."""
    try:
        summary = json.loads((path / SUMMARY).read_text())
    except (OSError, ValueError):
        return False
    if isinstance(summary, dict) and summary.get("kind") == "fleet":
        return "fleet" in summary and "robots" in summary
    return isinstance(summary, dict) and "iae_ss" in summary and "n_updates" in summary


def directory_kind(path: Path) -> str | None:
    """``"run"``, ``"compare"``, ``"sweep"`` or None for any other directory."""
    if not path.is_dir():
        return None
    if (path / SWEEP_SUMMARY).is_file() or (path / SWEEP_SPEC).is_file():
        return "sweep"
    if all((path / side).is_dir() for side in COMPARE_SIDES):
        return "compare"
    if (path / SUMMARY).is_file() or (path / "trace.csv").is_file():
        return "run"
    return None


def read_json(path: Path) -> dict[str, Any]:
    """A JSON object from ``path``, or a :class:`RunDirError` saying what is wrong."""
    try:
        payload = json.loads(path.read_text())
    except FileNotFoundError as exc:
        raise RunDirError(f"expected a file {path}, got none (is the run finished?)") from exc
    except ValueError as exc:
        raise RunDirError(f"{path}: expected JSON, got unreadable text ({exc})") from exc
    if not isinstance(payload, dict):
        raise RunDirError(f"{path}: expected a JSON object, got {type(payload).__name__}")
    return payload


@dataclass(frozen=True)
class RunRecord:
    """One finished run directory: its summary and where it lives."""

    path: Path
    summary: dict[str, Any]

    @property
    def kind(self) -> str:
        # ``ncs run`` summaries predate the kind key: they are the distributed runs.
        return str(self.summary.get("kind", "run"))

    @property
    def created(self) -> str:
        if "created" in self.summary:
            return str(self.summary["created"])
        return time.strftime("%Y-%m-%dT%H:%M:%S", time.localtime((self.path / SUMMARY).stat().st_mtime))

    def key_figures(self) -> dict[str, Any]:
        """The figures ``ncs ls`` shows."""
        s = self.summary
        metrics = s["fleet"]["mean"] if self.kind == "fleet" else s  # a fleet: the means over its robots
        return {"id": str(self.path), "kind": self.kind, "trigger": s.get("trigger"), "clock": s.get("clock"),
                "n_updates": metrics.get("n_updates"), "iae_ss": metrics.get("iae_ss"),
                "iac_ss": metrics.get("iac_ss"), "wall_s": s.get("wall_s"), "date": self.created}


def load_run(path: Path) -> RunRecord:
    """The run in ``path`` (which must hold a ``summary.json``)."""
    return RunRecord(path, read_json(path / SUMMARY))


def load_config_of(path: Path) -> ScenarioConfig:
    """The scenario a run directory recorded in ``config.toml``."""
    file = path / "config.toml"
    if not file.is_file():
        raise RunDirError(f"expected {file}, got no such file")
    return load_config(file)


def load_trace_columns(path: Path) -> dict[str, np.ndarray]:
    """The columns of a run directory's ``trace.csv``."""
    file = path / "trace.csv"
    if not file.is_file():
        raise RunDirError(f"expected {file}, got no such file")
    return read_csv(file)
