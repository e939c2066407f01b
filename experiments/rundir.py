"""Run directories of in-process runs, and reading any run directory back.

``ncs simulate --out DIR`` writes the same layout as ``ncs run --out DIR`` (less the
process logs and the per-process CSVs): ``config.toml``, ``trace.csv`` written while the
simulation goes (flushed at least every 0.5 s) and ``summary.json``, written last and
atomically, so that a directory with a readable ``summary.json`` is a finished run.

A directory is one of three kinds: a *run* (``summary.json``), a *compare* (``event/`` and
``time/`` runs) or a *sweep* (``sweep.json``, or a ``sweep_spec.json`` while it is
unfinished).

Every run directory also holds ``status.json`` (:func:`recording_status`): ``running`` while
it runs, then ``finished``, ``failed`` (with the error) or ``interrupted`` (by a signal), so a
directory without a summary still says what happened to it.

A run's **id** is its directory's path under the runs directory (``runs/``), e.g.
``20261215-153632-event`` or ``20261215-153640-compare/time``: what ``ncs run`` prints, what
``ncs ls`` lists and what ``ncs show``, ``ncs plot`` and ``ncs sweep --resume`` accept
(:func:`resolve_run`). A directory elsewhere is named by its path.
"""

from __future__ import annotations

import contextlib
import csv
import json
import os
import shutil
import signal
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ncs.config.loading import config_to_dict, dumps_toml, load_config
from ncs.config.scenario import ScenarioConfig
from ncs.controller.sliding import sliding_variable
from ncs.core.errors import (
    ConfigError,
    DivergenceError,
    Interrupted,
    InterruptedBeforeStart,
    NeverStarted,
    ProcessFailure,
    RunDirError,
    TestbedError,
)
from ncs.core.paths import check_writable_dir
from ncs.loop.metrics import compute_metrics
from ncs.loop.simulation import simulate
from ncs.loop.summary import DIRECTIONS, Receivers, SimulateSummary, dump, messages_of, now, run_identity
from ncs.loop.trace import Trace
from ncs.loop.tracefile import (
    TRACE_COLUMNS,
    IncrementalCsv,
    read_csv,
    trace_lines,
    trace_row,
    write_json_atomic,
    write_trace,
)

SUMMARY = "summary.json"
STATUS = "status.json"
SWEEP_SUMMARY = "sweep.json"
SWEEP_SPEC = "sweep_spec.json"
COMPARE_SIDES = ("event", "time")
#: Where run directories go unless --out says otherwise, and where run ids are looked up.
RUNS_ROOT = Path("runs")
#: What a run writes (``ncs run --force`` removes them before it starts; config.toml is rewritten).
RUN_FILES = ("trace.csv", "plant_trace.csv", "controller_log.csv", SUMMARY, STATUS, "fates.json",
             "relay_report.json", "monitor_report.json", "compare.json", "failure.json")
RUN_SUBDIRS = ("logs", "robots", *COMPARE_SIDES)
#: What marks a directory as holding a run already (the files a run writes first, and its end).
RUN_MARKS = ("trace.csv", "plant_trace.csv", "controller_log.csv", SUMMARY, STATUS, "compare.json")

#: Told (simulated time s, events so far) after every sample.
ProgressCallback = Callable[[float, int], None]


# -- ids ---------------------------------------------------------------------------------------
def _id_under(path: Path, root: Path) -> str | None:
    """``path`` relative to ``root`` (``cmp/event``), or None when it is elsewhere."""
    try:
        return Path(os.path.abspath(path)).relative_to(os.path.abspath(root)).as_posix()
    except ValueError:
        return None


def run_id_of_dir(path: Path, root: Path = RUNS_ROOT) -> str:
    """A run's id: its path under ``root`` (``cmp/event``), or its folder's name when elsewhere."""
    return _id_under(path, root) or Path(os.path.abspath(path)).name


def run_ref(path: Path, root: Path = RUNS_ROOT) -> str:
    """What names ``path`` to ``ncs show``, ``ncs plot`` and ``ncs sweep --resume``: its id when it is
    under ``root``, else its path (a folder's name alone would be looked up under ``root``)."""
    return _id_under(path, root) or str(path)


def resolve_run(text: str | Path, root: Path = RUNS_ROOT, option: str = "RUN") -> Path:
    """The directory a run id or path names: the path itself if it exists, else ``root/text``."""
    if isinstance(text, str) and not text.strip():  # (Path("") is the working folder)
        raise RunDirError(f"{option}: expected a run directory or an id listed by ncs ls, got {text!r}")
    path = Path(text)
    if path.is_dir():
        return path
    under = root / path
    if not path.is_absolute() and under.is_dir():
        return under
    if path.exists():  # (a file: "no directory" read as if it were not there)
        raise RunDirError(f"{option}: expected a run directory or an id listed by ncs ls, got {str(text)!r}, "
                          "a file, not a directory")
    raise RunDirError(f"{option}: expected a run directory or an id listed by ncs ls, got {str(text)!r} "
                      f"(no directory {path}" + ("" if path.is_absolute() else f", nor {under}") + ")")


def new_run_dir(kind: str, root: Path = RUNS_ROOT) -> Path:
    """``runs/<date>-<time>-<kind>``, with ``-2``, ``-3``, … if a run of that second exists already."""
    stem = f"{time.strftime('%Y%m%d-%H%M%S')}-{kind}"
    path, n = root / stem, 1
    while path.exists():
        n += 1
        path = root / f"{stem}-{n}"
    return path


# -- before a run: where it goes ---------------------------------------------------------------
def holds_run(path: Path) -> bool:
    """Whether ``path`` holds (part of) a run already: a summary, a status, a trace or compare sides."""
    return path.is_dir() and (any((path / name).is_file() for name in RUN_MARKS)
                              or all((path / side).is_dir() for side in COMPARE_SIDES))


def a_runs_name(name: str) -> bool:
    """Whether a file or folder of this name is one a run writes in its directory."""
    return name in (*RUN_FILES, *RUN_SUBDIRS, "config.toml") or _a_runs_leftover(name)


def _a_runs_leftover(name: str) -> bool:
    """A fleet's workers' reports (plant-w0_report.json, …), and what an interrupted trace join left."""
    return name.endswith(".partial") or (name.endswith("_report.json") and "-w" in name)


def prepare_run_dir(path: Path, force: bool, option: str = "--out") -> None:
    """Check that a run may go to ``path``: writable, and not over an earlier run unless ``force``.

    With ``force`` the earlier run's files are removed (so that two runs' files never mix);
    nothing else in the directory is touched, and nothing is created yet.
    """
    check_writable_dir(path, option)
    if not holds_run(path):
        if path.is_dir() and any(not a_runs_name(entry.name) for entry in path.iterdir()):
            # The user's own files, never mixed with a run's (what a run left, e.g. logs/, may stay).
            raise RunDirError(f"{option}: expected a new or empty directory, or an earlier run's, got "
                              f"{str(path)!r}, which holds files that are not a run's (choose another {option})")
        return
    if not force:
        raise RunDirError(f"{option}: expected a new or empty run directory, got {str(path)!r}, which holds "
                          f"the run {run_id_of_dir(path)!r} already (--force replaces it, or choose another --out)")
    for name in RUN_FILES:
        if (path / name).is_file():
            (path / name).unlink()
    for name in RUN_SUBDIRS:
        if (path / name).is_dir():
            shutil.rmtree(path / name)
    for leftover in path.iterdir():
        if leftover.is_file() and _a_runs_leftover(leftover.name):
            leftover.unlink()


# -- while it runs: its status ------------------------------------------------------------------
def write_status(path: Path, state: str, detail: str = "", **about: Any) -> None:
    """``status.json``: ``running``, ``finished``, ``failed`` or ``interrupted``, with what happened.

    ``about``: what the run is (``kind``, ``clock``, ``seed``), for a run that ends without a summary.
    """
    path.mkdir(parents=True, exist_ok=True)
    write_json_atomic(path / STATUS, {**about, "state": state, "detail": detail, "updated": now().isoformat()})


def read_status(path: Path) -> dict[str, Any] | None:
    """``status.json`` of a run directory, or None (a run made before statuses, or none at all)."""
    try:
        status = json.loads((path / STATUS).read_text())
    except (OSError, ValueError):
        return None
    return status if isinstance(status, dict) else None


def _interrupt_on_sigterm() -> Callable[[], None]:
    """SIGTERM ends the block as Ctrl-C does (recorded as interrupted), where nothing else handles it: by
    default it would kill the process and leave the status saying running. Returns what restores it."""
    if threading.current_thread() is not threading.main_thread() or \
            signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL:
        return lambda: None  # (a distributed run, a sweep's worker: they handle it themselves)

    def interrupt(signum: int, _frame: Any) -> None:
        raise Interrupted(signum)
    signal.signal(signal.SIGTERM, interrupt)
    return lambda: signal.signal(signal.SIGTERM, signal.SIG_DFL)


@contextlib.contextmanager
def recording_status(path: Path, **about: Any) -> Iterator[None]:
    """Mark ``path`` running, then finished, failed or interrupted, whatever ends the block.

    Ctrl-C (KeyboardInterrupt) leaves the block as :class:`~ncs.core.errors.Interrupted`, so that
    the command exits with 130 and says so. ``about`` goes into every status (:func:`write_status`).
    """
    restore = _interrupt_on_sigterm()
    try:
        # In the block: a signal that comes while "running" is written still ends as "interrupted".
        write_status(path, "running", **about)
        yield
    except (Interrupted, KeyboardInterrupt) as exc:
        signum = exc.signum if isinstance(exc, Interrupted) else 2
        if isinstance(exc, Interrupted) and exc.detail and about.get("kind") != "compare":
            where = None  # said already (e.g. the sweep's own words)
        else:
            where = _where_unfinished(path, about)
        kind = type(exc) if isinstance(exc, Interrupted) else Interrupted  # kept: who ends it may ask
        interrupted = exc if where is None else kind(
            signum, f"{where}; what it wrote is in {path} (ncs show {run_ref(path)})")
        write_status(path, "interrupted", str(interrupted), **about)
        raise interrupted from None
    except (ProcessFailure, DivergenceError) as exc:  # not the input's fault: say where the run got to
        # After the first line: what follows it is the failed process's last log lines.
        first, _, log = str(exc).partition("\n")
        failure = type(exc)(f"{first}; {_where_unfinished(path, about)}; what it wrote is in {path} "
                            f"(ncs show {run_ref(path)})" + (f"\n{log}" if log else ""))
        write_status(path, "failed", str(failure), **about)
        raise failure from exc
    except BaseException as exc:
        detail = str(exc) if isinstance(exc, TestbedError) else f"{type(exc).__name__}: {exc}"
        write_status(path, "failed", detail, **about)
        raise
    finally:
        restore()
    write_status(path, "finished", **about)


#: What ``ncs start`` itself writes in its run directory (the processes it collects write the rest).
_START_FILES = ("config.toml", "failure.json", STATUS, SUMMARY, "trace.csv")


@contextlib.contextmanager
def kept_only_if_started(path: Path, run_id: str) -> Iterator[None]:
    """Around a run of hand-started processes (``ncs start``): if it never started (they were not all
    ready in time, or a signal came first), take back what the attempt wrote in ``path`` and put back
    what it replaced (``--force``), so that the same command can be given again once they are up.

    Only ``ncs start``'s own files are touched (:data:`_START_FILES`); ``path`` goes too if the attempt
    made it and nothing else is in it. The files it replaces wait beside it meanwhile (``.NAME.kept.partial``).
    """
    made = not path.exists()
    aside = {name: path / f".{name}.kept.partial" for name in _START_FILES if (path / name).is_file()}
    for name, kept in aside.items():
        os.replace(path / name, kept)
    started = True
    try:
        yield
    except (NeverStarted, InterruptedBeforeStart) as exc:
        started = False
        with contextlib.suppress(OSError):
            for name in _START_FILES:
                (path / name).unlink(missing_ok=True)
            for name, kept in aside.items():
                os.replace(kept, path / name)
            if made:
                path.rmdir()  # only if nothing else came into it
        said = f"ncs start took back what it wrote in {path}"
        if isinstance(exc, InterruptedBeforeStart):
            raise Interrupted(exc.signum, f"before the run started; {said}") from None
        first = str(exc.__cause__ or exc).partition("\n")[0]
        raise NeverStarted(f"{first}; the run never started, so {said} (start every process with "
                           f"--run-id {run_id}, then give the same command again)") from None
    finally:
        if started:
            for kept in aside.values():
                kept.unlink(missing_ok=True)


def _where_unfinished(path: Path, about: dict[str, Any]) -> str:
    """Where an unfinished run got to, in words; for a compare, its side under way."""
    if about.get("kind") == "compare":
        side = next((side for side in reversed(COMPARE_SIDES) if (path / side).is_dir()), None)
        return f"in its {side} run, {where_it_stopped(path / side)}" if side else "it had run no side yet"
    return where_it_stopped(path)


def last_row(path: Path) -> dict[str, str] | None:
    """The last complete row of a CSV (by its header), read from the end; None if it has none."""
    try:
        with open(path, "rb") as handle:
            header = handle.readline().decode().rstrip("\r\n").split(",")
            size = handle.seek(0, os.SEEK_END)
            tail = b""
            for back in (4096, 65536, size):
                handle.seek(max(0, size - back))
                tail = handle.read()
                lines = tail.split(b"\n")[:-1]  # a last line without its newline is torn
                if len(lines) >= 2 or back >= size:
                    break
    except OSError:
        return None
    for line in reversed(lines):
        cells = line.decode(errors="replace").split(",")
        if len(cells) == len(header) and cells != header:
            return dict(zip(header, cells, strict=True))
    return None


def trace_ends(path: Path) -> dict[str, Any]:
    """Where each trace file of a run directory ends: ``{file: {"t": last t (s), "k": last sample}}``."""
    ends: dict[str, Any] = {}
    for name, t_column in (("trace.csv", "t"), ("plant_trace.csv", "t"), ("controller_log.csv", "t_sim")):
        if not (path / name).is_file():
            continue
        row = last_row(path / name)
        try:
            ends[name] = None if row is None else {"t": float(row[t_column]),
                                                    "k": int(float(row["k"])) if "k" in row else None}
        except (KeyError, ValueError, OverflowError):  # not a trace of ours (another header, a torn number)
            ends[name] = None
    return ends


def where_it_stopped(path: Path) -> str:
    """Where an unfinished run's trace ends, in words (its plant's trace, or its first robot's)."""
    for folder in (path, path / "robots" / "r0"):
        ends = trace_ends(folder)
        end = ends.get("plant_trace.csv") or ends.get("trace.csv")
        if end is not None:
            return f"its trace ends at t = {end['t']:.2f} s" + (" (robot 0's)" if folder != path else "")
    return "it had written no trace yet"


def unfinished_payload(path: Path) -> dict[str, Any]:
    """What is known of a run without a summary: its status, and where each trace file ends."""
    status = read_status(path) or {"state": "unknown", "detail": "no status.json (a run from before statuses, "
                                                                 "or one killed before it wrote any)"}
    expected = None
    if (path / "config.toml").is_file():
        try:
            expected = load_config_of(path).n_samples
        except ConfigError:
            expected = None
    return {"path": str(path), "kind": status.get("kind", "run"), "id": run_id_of_dir(path),
            "state": status.get("state"), "detail": status.get("detail", ""), "updated": status.get("updated"),
            "clock": status.get("clock"), "seed": status.get("seed"), "n_samples": expected,
            "trace_ends": trace_ends(path) or _first_robots_trace_ends(path)}


def _first_robots_trace_ends(path: Path) -> dict[str, Any]:
    """A fleet's: where robot 0's traces end (``robots/r0/plant_trace.csv``: …), the other robots' beside them."""
    robots = path / "robots"
    if not robots.is_dir():
        return {}
    return {f"robots/r0/{name}": end for name, end in trace_ends(robots / "r0").items()}


def unfinished_text(path: Path, sep: str = "; ") -> str:
    """What happened to a run without a summary and where its traces end, its facts joined by ``sep``."""
    p = unfinished_payload(path)
    state = {"running": "is running (or was killed: its status still says running)", "failed": "failed",
             "interrupted": "was interrupted", "finished": "finished, but its summary is missing"}.get(
        p["state"], "ended without a summary")
    lines = [f"run {p['id']} {state}" + (f" ({p['updated']})" if p.get("updated") else "")
             + (f": {p['detail']}" if p["detail"] else "")]
    for name, end in p["trace_ends"].items():
        if end is None:
            lines.append(f"{name}: no complete row")
        else:
            samples = f" (its last row: sample k = {end['k']} of 0 … {p['n_samples'] - 1})" \
                if end.get("k") is not None and p["n_samples"] else ""
            lines.append(f"{name} ends at t = {end['t']:g} s{samples}")
    if not p["trace_ends"]:
        lines.append("no trace file was written")
    return sep.join(lines)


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
    if out is None:
        return _simulate(config, seed, None, progress)
    write_config(out, config)
    with recording_status(out, kind="simulate", clock="in-process", seed=seed):
        return _simulate(config, seed, out, progress)


def _simulate(config: ScenarioConfig, seed: int, out: Path | None,
              progress: ProgressCallback | None) -> tuple[Trace, dict[str, Any]]:
    writer: IncrementalCsv | None = None
    if out is not None:
        # A stale summary would make a half-rewritten directory look finished.
        (out / SUMMARY).unlink(missing_ok=True)
        writer = IncrementalCsv(out / "trace.csv", TRACE_COLUMNS)
    events = 0

    write_row = rows_to(writer, config) if writer is not None else None

    def observe(k: int, buffers: Trace) -> None:
        nonlocal events
        events += bool(buffers.transmit[k])
        if write_row is not None:
            write_row(k, buffers)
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
        run_id=run_id_of_dir(out) if out is not None else "in-process",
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


def rows_to(writer: IncrementalCsv, config: ScenarioConfig) -> Callable[[int, Trace], None]:
    """A sample observer that writes each row of the trace to ``writer`` as it is made."""
    def write_row(k: int, buffers: Trace) -> None:
        # s is computed for the whole trace at the end; the same formula row by row gives the same bits.
        writer.write(trace_row(buffers, k, sliding_variable(buffers.e[k], buffers.v_r[k], config.surface)))
    return write_row


class TraceBlocks:
    """Writes a trace to ``path`` ``every`` samples at a time as the run goes (an observer of its
    samples), then completes it: a fleet's robots, for which a row at a time cost as much as the run.

    The rows written early may miss what is known only later (‖Ŵ‖ and ϱ̂ behind a delayed link,
    a diverged robot's NaN rows): :meth:`finish` appends the rest if they match the result, or
    rewrites the file whole.
    """

    def __init__(self, path: Path, config: ScenarioConfig, every: int = 100) -> None:
        self.path = path
        self.surface = config.surface
        self.every = every
        self.written = 0
        self._early: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []  # (s, ‖Ŵ‖, ϱ̂) as written
        self._writer = IncrementalCsv(path, TRACE_COLUMNS)

    def __call__(self, k: int, buffers: Trace) -> None:
        start = self.written
        if k + 1 - start >= self.every:
            rows = slice(start, k + 1)
            s = sliding_variable(buffers.e[rows], buffers.v_r[rows], self.surface)
            self._early.append((s, buffers.w_norm[rows].copy(), buffers.rho[rows].copy()))
            self._writer.write_lines(trace_lines(buffers, start, k + 1, s))
            self.written = k + 1

    def close(self) -> None:
        self._writer.close()

    def _early_rows_hold(self, trace: Trace) -> bool:
        if not self._early:
            return True
        early = slice(0, self.written)
        s, w_norm, rho = (np.concatenate(parts) for parts in zip(*self._early, strict=True))
        return (np.array_equal(s, trace.s[early], equal_nan=True)
                and np.array_equal(w_norm, trace.w_norm[early], equal_nan=True)
                and np.array_equal(rho, trace.rho[early], equal_nan=True))

    def finish(self, trace: Trace) -> None:
        """The file as :func:`write_trace` of ``trace`` would make it."""
        if self._early_rows_hold(trace):
            self._writer.write_lines(trace_lines(trace, self.written, trace.t.size, trace.s[self.written:]))
            self._writer.close()
        else:
            self._writer.close()
            write_trace(self.path, trace)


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
    # Either side, or the compare's own record: a compare with a side gone is still a compare (it was
    # taken for a run, which ncs show then failed on with "unexpected KeyError").
    if any((path / side).is_dir() for side in COMPARE_SIDES) or (path / "compare.json").is_file():
        return "compare"
    if any((path / name).is_file() for name in (SUMMARY, STATUS, "trace.csv", "plant_trace.csv")):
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
        """The figures ``ncs ls`` shows (a fleet's: the means over its ``robots``)."""
        s = self.summary
        fleet = self.kind == "fleet"
        metrics = s["fleet"]["mean"] if fleet else s
        return {"id": str(self.path), "kind": self.kind, "robots": s["fleet"]["robots"] if fleet else 1,
                "trigger": s.get("trigger"), "clock": s.get("clock"),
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
    try:
        columns = read_csv(file)
    except (UnicodeDecodeError, ValueError, csv.Error) as exc:  # (a torn last line is dropped, not refused)
        raise RunDirError(f"{file}: expected a trace as a run writes it (a header, then rows of numbers), "
                          f"got unreadable text ({exc})") from None
    missing = [name for name in TRACE_COLUMNS if name not in columns]
    if missing:
        raise RunDirError(f"{file}: expected the columns {', '.join(TRACE_COLUMNS)}, got none named "
                          f"{', '.join(missing)}")
    if columns["t"].size == 0:
        raise RunDirError(f"{file}: expected at least one row of numbers, got none")
    return columns
