"""Parameter sweeps: the Cartesian product of scenario parameters, run in parallel, resumable.

Each run's id is a content hash of what it runs (the fully resolved configuration, the
seed and the backend), so the same point always lands in the same directory under the
sweep directory. A run whose directory already holds a complete ``summary.json`` (written
last, atomically) is not run again: an interrupted sweep restarted with the same
arguments runs only what is missing.

Worker processes are started with the ``spawn`` context, never forked: a forked child
would inherit Zenoh's threads and locks in whatever state they were. With a Dask client
(``ncs sweep --scheduler``) the points run on the cluster's workers instead, with the same
:func:`execute_point`; their run directories come back to this process, which writes them
(:mod:`experiments.cluster`), so ids, layout and resuming are the same.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import difflib
import hashlib
import itertools
import json
import multiprocessing
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
from pydantic import BaseModel

from ncs.config.loading import config_to_dict, load_config, parse_value, scenario_overrides
from ncs.config.scenario import ScenarioConfig
from ncs.core.errors import ConfigError, Interrupted, ProcessFailure
from ncs.experiments.cluster import cluster_map, pack_dir, unpack_dir
from ncs.experiments.figure_data import pareto_front
from ncs.experiments.fleet import headline, simulate_fleet_to_dir
from ncs.experiments.rundir import (
    SUMMARY,
    SWEEP_SPEC,
    SWEEP_SUMMARY,
    RunDirError,
    a_runs_name,
    directory_kind,
    is_complete_run,
    read_json,
    run_id_of_dir,
    run_ref,
    simulate_to_dir,
    write_config,
)
from ncs.loop.tracefile import write_json_atomic
from ncs.plant.triggers import TRIGGER_ALIASES, TRIGGER_KINDS

#: Short names for the parameters swept most. The ``network.*`` keys belong to the link models.
ALIASES = {
    "alpha": "trigger.alpha",
    "epsilon": "controller.epsilon",
    "K": "controller.K",
    "period": "trigger.period",
    "law": "controller.law",
    "gamma": "controller.gamma",
    "loss": "network.loss",
    "delay": "network.delay",
    "jitter": "network.jitter",
    "robots": "fleet.robots",
}
#: The scenario's keys that take a value without a section (``duration=10,20``).
_UNDOTTED_KEYS = tuple(name for name, field in ScenarioConfig.model_fields.items()
                       if not (isinstance(field.annotation, type) and issubclass(field.annotation, BaseModel)))
BACKENDS = ("simulate", "distributed")
SWEEP_TRIGGERS = {"event": ("event",), "time": ("time",), "both": ("event", "time")}
RUN_METRICS = ("n_updates", "iae_ss", "iac_ss", "wall_s")
#: What a sweep with fleets (or shared channels) adds per point (:func:`experiments.fleet.headline`).
FLEET_METRICS = ("robots", "worst_iae_ss", "in_ultimate_set", "diverged", "messages", "dropped", "utilization")

R = TypeVar("R")


#: The scenario's sections (and top-level keys) that are the conditions a design is tried under, not
#: the design: a sweep's Pareto front is one per combination of their swept values.
CONDITION_SECTIONS = ("duration", "reference", "disturbance", "plant", "network", "fleet")
#: Keys of those sections that are the design's all the same: how the controller estimates ė.
DESIGN_KEYS = frozenset({"plant.derivative_estimator", "plant.levant_lipschitz"})


def is_condition(key: str) -> bool:
    """Whether a swept dotted key is a condition (``network.delay``, ``fleet.robots``), not a design choice."""
    return key.split(".", 1)[0] in CONDITION_SECTIONS and key not in DESIGN_KEYS


def condition_of(point: dict[str, Any]) -> str:
    """``delay=25ms loss=0``: the conditions among a point's swept ``{key: value}`` (the keys' last parts),
    "" for none."""
    return " ".join(f"{key.rsplit('.', 1)[-1]}={value}" for key, value in point.items() if is_condition(key))


class SweepError(ConfigError):
    """A sweep specification is malformed."""


@dataclass(frozen=True)
class SweepAxis:
    """One swept parameter: its dotted key and the values as typed (``texts``) and as read (``values``).

    Each text is read once, as a TOML value or else a string (``0.1`` is a float, ``20ms`` a
    string that the duration field parses); the points set the values themselves, never text.
    """

    key: str
    texts: tuple[str, ...]

    def __post_init__(self) -> None:
        if not self.key or not self.texts:
            raise SweepError(f"sweep axis: expected KEY=v1,v2,…, got key {self.key!r} and values {self.texts!r}")

    @property
    def values(self) -> tuple[Any, ...]:
        return tuple(parse_value(text, f"sweep parameter {self.key}") for text in self.texts)


def parse_axis(text: str) -> SweepAxis:
    """``alpha=0.05,0.1`` → the axis ``trigger.alpha`` with values 0.05 and 0.1."""
    if "=" not in text:
        raise SweepError(f"sweep parameter: expected KEY=v1,v2,…, got {text!r}")
    name, raw = (part.strip() for part in text.split("=", 1))
    texts = tuple(v.strip() for v in raw.split(","))
    if not any(texts):
        raise SweepError(f"sweep parameter {name}: expected at least one value, got {raw!r}")
    if not all(texts):  # (it was dropped, and the sweep ran one point fewer than typed)
        raise SweepError(f"sweep parameter {name}: expected values separated by single commas, got an empty one "
                         f"in {raw!r}")
    if "." not in name and name not in ALIASES and name not in _UNDOTTED_KEYS:
        # Else the scenario's check would name its sections, not the aliases a sweep takes.
        close = difflib.get_close_matches(name, [*ALIASES, *_UNDOTTED_KEYS], n=1)
        raise SweepError(f"sweep parameter {name}: expected an alias ({', '.join(ALIASES)}), a top-level key "
                         f"({', '.join(_UNDOTTED_KEYS)}) or a dotted key such as trigger.alpha, got {name!r}"
                         + (f"; did you mean {close[0]}?" if close else ""))
    axis = SweepAxis(ALIASES.get(name, name), texts)
    axis.values  # noqa: B018 - read now: a value TOML cannot hold (1e400) is refused before anything runs
    return axis


def run_id_of(config: ScenarioConfig, seed: int, backend: str) -> str:
    """A short content hash of what a run runs: canonical JSON of the resolved config, seed and backend."""
    canonical = json.dumps({"config": config_to_dict(config), "seed": seed, "backend": backend},
                           sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(canonical.encode()).hexdigest()[:12]


@dataclass(frozen=True)
class SweepPoint:
    """One run of a sweep."""

    params: tuple[tuple[str, Any], ...]
    trigger: str
    seed: int
    backend: str
    config: ScenarioConfig
    run_id: str

    @property
    def label(self) -> str:
        """The parameters and trigger, e.g. ``trigger.alpha=0.1 event``."""
        return " ".join([*(f"{k}={v}" for k, v in self.params), self.trigger])


@dataclass(frozen=True)
class SweepSpec:
    """What a sweep runs: axes, triggers, seeds, backend and the base scenario."""

    axes: tuple[SweepAxis, ...]
    triggers: tuple[str, ...]
    seeds: tuple[int, ...]
    backend: str = "simulate"
    config_file: Path | None = None
    sets: tuple[str, ...] = ()
    duration: float | None = None
    allow_violations: bool = False

    def __post_init__(self) -> None:
        if self.backend not in BACKENDS:
            raise SweepError(f"--backend: expected one of {', '.join(BACKENDS)}, got {self.backend!r}")
        if not self.seeds:
            raise SweepError("--seeds: expected at least one seed, got none")
        bad = [t for t in self.triggers if t not in TRIGGER_KINDS and t not in TRIGGER_ALIASES]
        if bad or not self.triggers:
            raise SweepError(f"--trigger: expected event, time or both, got {self.triggers!r}")
        keys = [axis.key for axis in self.axes]
        twice = next((key for key in keys if keys.count(key) > 1), None)
        if twice is not None:
            # The later axis would overwrite the earlier one's value in every point: only one would run.
            alias = next((name for name, key in ALIASES.items() if key == twice), None)
            given = " and ".join(f"{twice}={','.join(axis.texts)}" for axis in self.axes if axis.key == twice)
            raise SweepError(f"sweep parameter {twice}{f' ({alias})' if alias else ''}: expected it once, all its "
                             f"values in one KEY=v1,v2,…, got it {keys.count(twice)} times: {given}")

    def points(self) -> list[SweepPoint]:
        """Every run: the Cartesian product of the axes, then triggers, then seeds."""
        out = []
        for combo in itertools.product(*(axis.values for axis in self.axes)):
            params = tuple((axis.key, value) for axis, value in zip(self.axes, combo, strict=True))
            for trigger in self.triggers:
                config = load_config(self.config_file, [*self.sets, *params, *scenario_overrides(
                    trigger, None, self.duration, self.allow_violations)])
                for seed in self.seeds:
                    out.append(SweepPoint(params, trigger, seed, self.backend, config,
                                          run_id_of(config, seed, self.backend)))
        return out

    def as_dict(self) -> dict[str, Any]:
        return {"axes": [{"key": a.key, "values": list(a.values)} for a in self.axes],
                "triggers": list(self.triggers), "seeds": list(self.seeds), "backend": self.backend,
                "config_file": str(self.config_file) if self.config_file else None, "sets": list(self.sets),
                "duration": self.duration, "allow_violations": self.allow_violations}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> SweepSpec:
        """The spec that :meth:`as_dict` wrote (a sweep directory's ``sweep_spec.json``), to resume it."""
        try:
            axes = tuple(SweepAxis(str(a["key"]), tuple(value_text(v) for v in a["values"])) for a in data["axes"])
            spec = cls(axes, tuple(data["triggers"]), tuple(int(s) for s in data["seeds"]), str(data["backend"]),
                       Path(data["config_file"]) if data.get("config_file") else None, tuple(data.get("sets", ())),
                       data.get("duration"), bool(data.get("allow_violations", False)))
        except (KeyError, TypeError, ValueError) as exc:
            raise SweepError(f"{SWEEP_SPEC}: expected a sweep specification, got {exc!r} missing or malformed") \
                from exc
        if spec.as_dict() != data:
            raise SweepError(f"{SWEEP_SPEC}: expected a specification this version can rerun exactly, got {data}")
        return spec

    def default_dir(self, root: Path = Path("runs")) -> Path:
        """``runs/sweep-<hash>``: the same command resumes in the same place."""
        digest = hashlib.sha256(json.dumps(self.as_dict(), sort_keys=True).encode()).hexdigest()[:10]
        return root / f"sweep-{digest}"


def value_text(value: Any) -> str:
    """A value as a sweep axis types it, so that reading it back gives ``value`` again."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, str) and parse_value(value) == value:
        return value
    return json.dumps(value)


#: The most seeds a sweep or a table takes (each is a run of every point).
MAX_SEEDS = 10_000


def parse_seeds(text: str) -> tuple[int, ...]:
    """``"0,1,2"``, ``"0-4"`` (inclusive) or ``"5"`` (seeds 0 … 4); at most :data:`MAX_SEEDS` of them."""
    expected = "N, A-B or a,b,c (N ≥ 1: seeds 0 … N−1; 0 ≤ A ≤ B; distinct seeds ≥ 0)"
    listed: list[int] | None = None
    try:
        if "-" in text.strip("-") and "," not in text:
            first, last = (int(p) for p in text.split("-", 1))
        elif "," in text:
            listed = [int(p) for p in text.split(",") if p.strip()]
        else:
            first, last = 0, int(text) - 1
    except ValueError as exc:
        raise SweepError(f"--seeds: expected {expected}, got {text!r}") from exc
    count = len(listed) if listed is not None else last + 1 - first
    if count > MAX_SEEDS:  # (before making them: "10000000000" would fill the memory)
        raise SweepError(f"--seeds: expected at most {MAX_SEEDS} seeds, got {count} from {text!r}")
    seeds = tuple(listed) if listed is not None else tuple(range(first, last + 1))
    if not seeds or min(seeds) < 0 or len(set(seeds)) != len(seeds):
        raise SweepError(f"--seeds: expected {expected}, got {text!r}")
    return seeds


#: What a sweep writes in its directory besides its runs (and what ``ncs sweep --force`` removes).
SWEEP_FILES = (SWEEP_SPEC, SWEEP_SUMMARY, "sweep.csv", "sweep.md", "sweep_runs.csv",
               *(f"{figure}.{ext}" for figure in ("pareto", "grid") for ext in ("png", "svg")))
RUN_ID_DIGITS = frozenset("0123456789abcdef")


def _a_sweeps(entry: Path) -> bool:
    """Whether ``entry`` is one a sweep writes: its tables, a run (its id: 12 hex digits), or a run's
    files gathered from a cluster's worker before their rename (``.<id>.incoming-…``)."""
    name = entry.name
    if entry.is_dir() and not entry.is_symlink():
        return (len(name) == 12 and set(name) <= RUN_ID_DIGITS) or (name.startswith(".") and ".incoming-" in name)
    return entry.is_file() and name in SWEEP_FILES


def check_sweep_dir(directory: Path, spec: SweepSpec, force: bool = False, option: str = "--out") -> list[Path]:
    """Refuse a sweep directory that holds anything but this sweep, before anything is written.

    New, empty, or this sweep's own (its ``sweep_spec.json`` is ``spec``: a rerun runs only what is
    missing): nothing to do. Another sweep's, or an earlier run's (or compare's), is refused unless
    ``force``; a folder of other files always is, as it is for ``ncs run``. Returns what ``force``
    is to remove (:func:`clear_entries`, once everything else is checked): that run's files, or
    that sweep's tables and those of its runs that ``spec`` does not run (a run of the same id is
    the same run, so a sweep extended with --force keeps what it shares).
    """
    if not directory.is_dir():
        return []
    entries = sorted(directory.iterdir())
    if not entries:
        return []
    kind = directory_kind(directory)
    expected = f"{option}: expected a new or empty directory, or this sweep's own, got {str(directory)!r}"
    if kind == "sweep":
        try:
            same = read_json(directory / SWEEP_SPEC) == json.loads(json.dumps(spec.as_dict()))
        except RunDirError:
            same = False
        if same:
            return []
        what, ours = "another sweep (of other arguments, or an unreadable sweep_spec.json)", _a_sweeps
    elif kind in ("run", "compare"):
        what, ours = f"the {kind} {run_id_of_dir(directory)!r}", lambda entry: a_runs_name(entry.name)
    else:
        raise RunDirError(f"{expected}, which holds files that are not a sweep's (choose another {option})")
    foreign = [entry.name for entry in entries if not ours(entry)]
    if foreign:
        raise RunDirError(f"{expected}, which holds {what} and files that are not its "
                          f"({', '.join(foreign[:3])}{', …' if len(foreign) > 3 else ''}; choose another {option})")
    if not force:
        raise RunDirError(f"{expected}, which holds {what} already (--force replaces it, or choose another {option})")
    if kind == "sweep":
        # A run of the same id is the same run (config, seed and backend): kept, as a rerun keeps it.
        shared = {point.run_id for point in spec.points()}
        return [entry for entry in entries if entry.name not in shared]
    return entries


def clear_entries(entries: Sequence[Path]) -> None:
    """Remove what :func:`check_sweep_dir` found to replace (a run's files, another sweep's tables and runs)."""
    for entry in entries:
        if entry.is_dir() and not entry.is_symlink():
            shutil.rmtree(entry)
        else:
            entry.unlink(missing_ok=True)


def execute_point(config: ScenarioConfig, seed: int, backend: str, run_dir: Path,
                  side_by_side: bool = False) -> dict[str, Any]:
    """Run one point into ``run_dir`` and return its summary (a top-level function, so spawn can pickle it).

    ``side_by_side``: other points run at the same time, so a distributed run must not pin
    its loop (runs started together would all pick the same idle CPU).
    """
    if backend == "simulate":
        if config.fleet.robots > 1:
            return simulate_fleet_to_dir(config, seed, run_dir)[1]
        return simulate_to_dir(config, seed, run_dir)[1]
    write_config(run_dir, config)
    root = Path(__file__).resolve().parent.parent
    env = {**os.environ, "PYTHONPATH": str(root) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    # --force: the point's directory is the sweep's, and a failed attempt may have left files in it.
    returncode, stderr = run_point_process(
        [sys.executable, "-m", "ncs.cli.app", "run", "--config", str(run_dir / "config.toml"), "--seed", str(seed),
         "--out", str(run_dir), "--json", "--force", *(["--no-pin-loop"] if side_by_side else [])], env)
    if returncode != 0:
        raise ProcessFailure(f"run {run_dir.name}: expected exit code 0, got {returncode}: {stderr.strip()[-500:]}")
    return read_json(run_dir / SUMMARY)


#: How long an interrupted point's ``ncs run`` has to stop its processes and record its run as interrupted.
POINT_STOP_S = 30.0


def run_point_process(command: list[str], env: dict[str, str]) -> tuple[int, str]:
    """Run a distributed point's ``ncs run``: its exit code and its stderr.

    It runs in a session of its own, so that a Ctrl-C at the terminal reaches the sweep and not it:
    whatever ends the wait here (Ctrl-C, SIGTERM, a worker told to stop) tells it with one SIGINT,
    and leaves it the time to stop its processes and record its run as interrupted. (Before, the
    wait's end killed it at once, and its status.json kept saying running.)
    """
    child = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL,
                             text=True, env=env, start_new_session=True)
    try:
        _, stderr = child.communicate()
    except BaseException:
        try:
            child.send_signal(signal.SIGINT)
            child.communicate(timeout=POINT_STOP_S)
        except subprocess.TimeoutExpired:
            pass
        finally:
            if child.poll() is None:  # too slow, or a second Ctrl-C here
                child.kill()
                child.wait()
        raise
    return child.returncode, stderr


def execute_point_packed(config: ScenarioConfig, seed: int, backend: str, run_id: str) -> dict[str, bytes]:
    """:func:`execute_point` on a cluster's worker, into a temporary directory: its files, by relative path."""
    with tempfile.TemporaryDirectory(prefix="ncs-point-") as tmp:
        run_dir = Path(tmp) / run_id
        try:
            execute_point(config, seed, backend, run_dir, side_by_side=True)
        except ProcessFailure as exc:
            # The run's words point at its directory, which is the worker's and goes with the point.
            where = re.compile(r"; what it wrote is in " + re.escape(str(run_dir)) + r" \(ncs show [^)\n]*\)")
            raise ProcessFailure(where.sub("; its files on the cluster's worker are removed", str(exc))) from None
        return pack_dir(run_dir)


def write_point(run_dir: Path, files: dict[str, bytes]) -> None:
    """Write a point's files from a worker as ``run_dir``, whole (:func:`experiments.cluster.unpack_dir`).

    The summary's ``run_id`` is its directory's id (:func:`experiments.rundir.run_id_of_dir`), which
    on the worker was the temporary directory's; a fleet's is its directory's name, the same on both.
    """
    try:
        summary = json.loads(files[SUMMARY])
    except (KeyError, ValueError) as exc:
        raise ProcessFailure(f"run {run_dir.name}: expected a {SUMMARY} from the worker, got "
                             f"{'none' if isinstance(exc, KeyError) else 'unreadable JSON'}") from None
    if isinstance(summary, dict) and summary.get("kind") != "fleet" and summary.get("run_id") != run_id_of_dir(run_dir):
        summary["run_id"] = run_id_of_dir(run_dir)
        files = {**files, SUMMARY: json.dumps(summary, indent=2, sort_keys=True).encode()}
    unpack_dir(files, run_dir)
    if not is_complete_run(run_dir):
        (run_dir / SUMMARY).unlink()  # the directory is then an unfinished run, which a resume runs again
        raise ProcessFailure(f"run {run_dir.name}: expected a {SUMMARY} with the metrics from the worker, got "
                             f"{sorted(summary) if isinstance(summary, dict) else type(summary).__name__}")


@contextlib.contextmanager
def worker_pool(jobs: int) -> Iterator[concurrent.futures.ProcessPoolExecutor | None]:
    """Spawned worker processes for up to ``jobs`` tasks at once; None (run here) for one job."""
    if jobs <= 1:
        yield None
        return
    context = multiprocessing.get_context("spawn")
    pool = concurrent.futures.ProcessPoolExecutor(max_workers=jobs, mp_context=context,
                                                  initializer=_ignore_ctrl_c)
    # SIGTERM ends the sweep as Ctrl-C does, workers included (by default it would leave them running).
    previous = signal.signal(signal.SIGTERM, _interrupt)
    try:
        yield pool
    except BaseException as exc:
        # Ctrl-C, or a point that failed: stop at once rather than let the running points finish
        # (a point's directory left unfinished is run again by a resume). The workers ignore
        # Ctrl-C, so that it ends the sweep here, as one line, and not as a traceback in each.
        workers = list((getattr(pool, "_processes", None) or {}).values())
        manager = getattr(pool, "_executor_manager_thread", None)
        pool.shutdown(wait=False, cancel_futures=True)
        for worker in workers:
            worker.join(timeout=0.2)  # an idle worker leaves on the pool's shutdown
        for worker in workers:
            if worker.is_alive():
                worker.terminate()  # a busy one is told by SIGTERM, and records its point as interrupted
        for worker in workers:
            worker.join(timeout=30.0)  # it records its point as interrupted first; a loaded machine is slow
        if manager is not None:
            # The pool's own thread closes its queues once its workers are gone: let it finish before
            # the sweep exits, not beside the exit. (Before this, once in about 24 signalled sweeps on
            # a loaded machine, multiprocessing's resource tracker warned of a leaked semaphore on
            # stderr after the sweep's last line; the exact race was not pinned down.)
            manager.join(timeout=10.0)
        if isinstance(exc, KeyboardInterrupt):
            raise Interrupted(signal.SIGINT, "the sweep was stopped") from None
        raise
    finally:
        signal.signal(signal.SIGTERM, previous)
    pool.shutdown(wait=True)


def _interrupt(signum: int, _frame: object) -> None:
    raise Interrupted(signum, "the sweep was stopped")


def _in_worker(fn: Callable[..., R], *args: Any) -> R:
    """``fn(*args)`` in a sweep worker; one that SIGTERM interrupted has recorded its point as
    interrupted by now, and leaves (the pool that would give it more work is shutting down)."""
    try:
        return fn(*args)
    except Interrupted as exc:
        sys.stderr.flush()
        os._exit(128 + exc.signum)


def _ignore_ctrl_c() -> None:
    """A sweep worker's initializer: Ctrl-C (sent to the whole process group) is the parent's to handle;
    the parent ends a busy worker with SIGTERM, which ends its point as interrupted."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _interrupt_once)


def _interrupt_once(signum: int, frame: object) -> None:
    """A worker's SIGTERM: the first interrupts its point; any later one is ignored. The pool, seeing
    another worker gone, terminates every worker again (``terminate_broken``), and a second
    interruption inside the first's handling would leave the point's status saying running."""
    signal.signal(signum, signal.SIG_IGN)
    _interrupt(signum, frame)


def parallel_map(fn: Callable[..., R], arg_tuples: Sequence[tuple[Any, ...]],
                 pool: concurrent.futures.Executor | None,
                 on_done: Callable[[int, R], None] | None = None) -> list[R]:
    """``fn(*args)`` for each tuple, in ``pool``, or in this process when ``pool`` is None.

    Without a pool errors surface with their own traceback, and nothing is started for a
    single task.
    """
    results: list[Any] = [None] * len(arg_tuples)
    if pool is None:
        for i, args in enumerate(arg_tuples):
            results[i] = fn(*args)
            if on_done is not None:
                on_done(i, results[i])
        return results
    futures = {pool.submit(_in_worker, fn, *args): i for i, args in enumerate(arg_tuples)}
    try:
        for future in concurrent.futures.as_completed(futures):
            i = futures[future]
            results[i] = future.result()
            if on_done is not None:
                on_done(i, results[i])
    except BaseException:
        for future in futures:
            future.cancel()
        raise
    return results


@dataclass(frozen=True)
class SweepResult:
    """What a sweep ran and found."""

    spec: SweepSpec
    directory: Path
    points: tuple[SweepPoint, ...]
    summaries: tuple[dict[str, Any], ...]
    ran: tuple[str, ...]
    skipped: tuple[str, ...]

    def run_rows(self) -> list[dict[str, Any]]:
        """One row per run."""
        rows = []
        for point, summary in zip(self.points, self.summaries, strict=True):
            figures = headline(summary)
            rows.append({"run_id": point.run_id, **dict(point.params), "trigger": point.trigger, "seed": point.seed,
                         **{m: figures[m] for m in RUN_METRICS},
                         "status": "ran" if point.run_id in self.ran else "skipped"})
        return rows

    @property
    def has_fleets(self) -> bool:
        """Whether any run is a fleet or ran on a shared channel (then :meth:`fleet_rows` says more)."""
        return any(s.get("kind") == "fleet" or s.get("channel") for s in self.summaries)

    def _seed_groups(self) -> Iterator[tuple[dict[str, Any], list[dict[str, Any]]]]:
        """Per point (its seeds together, in order of first appearance): the row's leading fields
        (label, parameters, trigger, n_seeds) and the :func:`headline` of each of its runs."""
        groups: dict[str, list[int]] = {}
        for i, point in enumerate(self.points):
            groups.setdefault(point.label, []).append(i)
        for label, members in groups.items():
            first = self.points[members[0]]
            yield ({"label": label, **dict(first.params), "trigger": first.trigger, "n_seeds": len(members)},
                   [headline(self.summaries[i]) for i in members])

    def fleet_rows(self) -> list[dict[str, Any]]:
        """One row per point: :data:`FLEET_METRICS` over its seeds (worst: the worst seed; means otherwise).

        ``worst_iae_ss`` is the largest over the seeds (inf when a robot diverged), ``in_ultimate_set``
        whether every robot of every seed stays in Proposition 1's set, ``diverged`` the most robots
        that diverged in one seed; the others are means over the seeds.
        """
        rows = []
        for row, figures in self._seed_groups():
            utilization = [f["utilization"] for f in figures if f["utilization"] is not None]
            rows.append({**row, "robots": figures[0]["robots"],
                         "worst_iae_ss": max(f["worst_iae_ss"] for f in figures),
                         "in_ultimate_set": all(f["in_ultimate_set"] for f in figures),
                         "diverged": max(f["diverged"] for f in figures),
                         "messages": float(np.mean([f["messages"] for f in figures])),
                         "dropped": float(np.mean([f["dropped"] for f in figures])),
                         "utilization": float(np.mean(utilization)) if utilization else None})
        return rows

    def point_rows(self) -> list[dict[str, Any]]:
        """One row per parameter combination and trigger: means over the seeds, and the Pareto flag
        (on the front of the points of its own conditions: :func:`condition_of`)."""
        rows = []
        for row, figures in self._seed_groups():
            for metric in ("n_updates", "iae_ss", "iac_ss"):
                values = [f[metric] for f in figures]
                # A fleet whose every robot diverged has no IAE_ss: NaN, off the Pareto front.
                row[metric] = float(np.mean([np.nan if v is None else v for v in values]))
            rows.append(row)
        if rows:
            iae = np.array([r["iae_ss"] for r in rows])
            conditions = [condition_of({axis.key: r[axis.key] for axis in self.spec.axes}) for r in rows]
            front = pareto_front(np.array([r["n_updates"] for r in rows]), iae, conditions) & np.isfinite(iae)
            for row, on in zip(rows, front, strict=True):
                row["pareto"] = bool(on)
        return rows

    def as_dict(self) -> dict[str, Any]:
        out = {**self.spec.as_dict(), "directory": str(self.directory), "runs": self.run_rows(),
               "points": self.point_rows(), "ran": list(self.ran), "skipped": list(self.skipped)}
        if self.has_fleets:
            out["fleet_points"] = self.fleet_rows()
        return out


def run_sweep(spec: SweepSpec, directory: Path, jobs: int,
              progress: Callable[[int], None] | None = None, client: Any = None) -> SweepResult:
    """Run every point of ``spec`` not already finished under ``directory``.

    Parameters
    ----------
    spec
        What to run.
    directory
        The sweep directory; each run goes into ``directory/<run id>``.
    jobs
        Worker processes at most.
    progress
        Optional; told the number of finished runs (skipped ones count as finished).
    client
        A ``distributed.Client`` (:func:`experiments.cluster.connect`): run the points on its
        cluster, and ignore ``jobs``; None: in worker processes here.
    """
    points = spec.points()
    first: dict[str, SweepPoint] = {}
    for point in points:
        twin = first.setdefault(point.run_id, point)
        if twin is not point:  # name both, as typed: the line named neither key nor value
            raise SweepError(f"sweep: expected distinct runs, got the same configuration twice: {twin.label} and "
                             f"{point.label}, seed {point.seed} (a repeated value, a parameter that changes "
                             "nothing, or an option that overrides an axis)")
    directory.mkdir(parents=True, exist_ok=True)
    write_json_atomic(directory / SWEEP_SPEC, spec.as_dict())
    pending = [p for p in points if not is_complete_run(directory / p.run_id)]
    pending_ids = {p.run_id for p in pending}
    skipped = tuple(p.run_id for p in points if p.run_id not in pending_ids)
    finished = len(skipped)
    if progress is not None:
        progress(finished)

    def done(_i: int, _summary: dict[str, Any]) -> None:
        nonlocal finished
        finished += 1
        if progress is not None:
            progress(finished)

    try:
        if client is not None:
            def arrived(i: int, files: dict[str, bytes]) -> None:
                write_point(directory / pending[i].run_id, files)
                done(i, {})

            cluster_map(client, execute_point_packed, [(p.config, p.seed, p.backend, p.run_id) for p in pending],
                        [p.run_id for p in pending], arrived)
        else:
            workers = min(jobs, len(pending))
            with worker_pool(workers) as pool:
                parallel_map(execute_point, [(p.config, p.seed, p.backend, directory / p.run_id, workers > 1)
                                             for p in pending], pool,
                             done)
    except (Interrupted, KeyboardInterrupt) as exc:
        # Said here, whatever ran the points (this process, the pool, a cluster), with where to go on from.
        signum = exc.signum if isinstance(exc, Interrupted) else signal.SIGINT
        raise Interrupted(signum, stopped_text(directory, finished, len(points))) from None
    return _result(spec, directory, points, pending, skipped)


def stopped_text(directory: Path, finished: int, total: int) -> str:
    """What an interrupted sweep says: how far it got, where its results are and how to go on."""
    return (f"the sweep was stopped with {finished} of {total} runs finished; what it wrote is in {directory} "
            f"(ncs sweep --resume {shlex.quote(run_ref(directory))} runs the rest)")


def finished_part(directory: Path) -> tuple[SweepResult, int]:
    """What an unfinished sweep under ``directory`` has finished (its complete points only), and
    how many points it has.

    Raises :class:`ConfigError` (or :class:`RunDirError`) when its spec no longer builds its points
    (a config file moved since) or a finished point's summary cannot be read."""
    spec = SweepSpec.from_dict(read_json(directory / SWEEP_SPEC))
    points = spec.points()
    done = [point for point in points if is_complete_run(directory / point.run_id)]
    return _result(spec, directory, done, [], tuple(point.run_id for point in done)), len(points)


def _result(spec: SweepSpec, directory: Path, points: list[SweepPoint], pending: list[SweepPoint],
            skipped: tuple[str, ...]) -> SweepResult:
    summaries = tuple(read_json(directory / p.run_id / SUMMARY) for p in points)
    return SweepResult(spec, directory, tuple(points), summaries, tuple(p.run_id for p in pending), skipped)

