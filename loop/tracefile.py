"""Run directories: traces written incrementally, summaries written atomically.

A run directory holds ``config.toml`` (the resolved scenario), ``logs/<role>.log``,
``plant_trace.csv`` and ``controller_log.csv`` (written while the run goes, handed to the OS
at least every 0.5 s of wall time and 1 s of simulated time, so that a killed process loses
no more than that and, in lockstep, the plant's rows of the step under way), ``trace.csv`` (the
merged trace) and ``summary.json``; a run that failed has
``failure.json`` in place of the summary (:func:`trace_extent` says where each trace ends).
"""

from __future__ import annotations

import contextlib
import csv
import json
import math
import os
import re
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ncs.config.scenario import ScenarioConfig
from ncs.controller.sliding import sliding_variable
from ncs.core.errors import ConfigError
from ncs.core.filemode import umask
from ncs.loop.trace import Trace, forward_fill
from ncs.network.links import FateLog

#: ``fault`` is 1 for a sample whose interval ended with the plant's fault watch seeing its loop silent
#: (realtime; its input v, ω is then the failsafe's), else 0.
PLANT_COLUMNS = ("k", "t", "x", "y", "theta", "x_r", "y_r", "theta_r", "x_e", "y_e", "theta_e",
                 "v", "omega", "lam", "transmit", "v_r", "omega_r", "fault")
CONTROLLER_COLUMNS = ("meas_seq", "k", "t_sim", "t_deliver", "v", "omega", "w_norm", "rho")
TRACE_COLUMNS = ("t", "x", "y", "theta", "x_r", "y_r", "theta_r", "x_e", "y_e", "theta_e", "s1", "s2",
                 "v", "omega", "lam", "transmit", "w_norm", "rho", "v_r", "omega_r")


class IncrementalCsv:
    """A CSV file written row by row, handed to the OS often enough that a killed process loses
    at most ``flush_s`` seconds of wall time and ``flush_sim_s`` seconds of simulated time.

    A row written with its simulated instant ``t`` is flushed once ``t`` is ``flush_sim_s``
    past the last flush (a lockstep run covers many simulated seconds per wall second);
    :meth:`flush_if_due`, called by the process's main loop, flushes rows older than
    ``flush_s`` of wall time when no row came since. A flush hands the rows to the OS (what
    survives SIGKILL); they are also fsynced to disk at most every ``fsync_s`` seconds and at
    close. A row holds numbers and flags only (int, float, bool, numpy's scalars): no field that
    csv would quote. It is written as :class:`csv.writer` writes it, floats as ``str`` gives them,
    which is ``repr``: it round-trips every bit.
    """

    def __init__(self, path: Path, columns: Sequence[str], flush_s: float = 0.5, flush_sim_s: float = 1.0,
                 fsync_s: float = 2.0) -> None:
        self._file = open(path, "w", newline="")  # noqa: SIM115 - closed in close()
        csv.writer(self._file).writerow(columns)
        self._flush_s = flush_s
        self._flush_sim_s = flush_sim_s
        self._fsync_s = fsync_s
        self._last = self._last_sync = time.monotonic()
        self._last_t = -math.inf
        self._dirty = False

    def write(self, row: Sequence[Any], t: float | None = None) -> None:
        """One row, of simulated instant ``t`` (None: flushed by wall time only)."""
        self.write_rows((row,), t)

    def write_rows(self, rows: Sequence[Sequence[Any]], t: float | None = None) -> None:
        """Rows in one write, ``t`` the last one's simulated instant.

        Joined here, not by csv's writer: the same text (no field needs quoting, ``str`` of each
        field, ``\r\n``) at about half its cost a row, which was 40 % of an event-triggered
        plant's time and is 250,000 rows of a 50-robot fleet's 50-s run.
        """
        self._file.write("".join([",".join(map(str, row)) + "\r\n" for row in rows]))
        self._dirty = True
        if t is not None and t - self._last_t >= self._flush_sim_s:
            self._last_t = t
            self._flush_to_os(time.monotonic())
        else:
            self.flush_if_due()

    def write_lines(self, text: str) -> None:
        """Rows already made into CSV lines (``\\r\\n``-ended, as the writer's), handed to the OS with them."""
        self._file.write(text)
        self._dirty = True
        self._flush_to_os(time.monotonic())

    def flush_if_due(self) -> None:
        """Flush if rows have waited ``flush_s`` of wall time (cheap when nothing is due)."""
        now = time.monotonic()
        if self._dirty and now - self._last >= self._flush_s:
            self._flush_to_os(now)

    def _flush_to_os(self, now: float) -> None:
        self._file.flush()
        self._last = now
        self._dirty = False
        if now - self._last_sync >= self._fsync_s:
            os.fsync(self._file.fileno())
            self._last_sync = now

    def flush(self) -> None:
        self._file.flush()
        os.fsync(self._file.fileno())
        self._last = self._last_sync = time.monotonic()
        self._dirty = False

    def close(self) -> None:
        if not self._file.closed:
            self.flush()
            self._file.close()

    def __enter__(self) -> IncrementalCsv:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_csv(path: Path) -> dict[str, np.ndarray]:
    """Columns of a CSV written by :class:`IncrementalCsv`; a torn last line is dropped.

    A process killed mid-write can leave a last line cut anywhere, even inside its last
    number (which would still parse), so a last line without its newline is never trusted.
    """
    with open(path, newline="") as handle:
        text = handle.read()
    lines = text.split("\n")
    complete = lines[:-1]  # whatever follows the last newline is torn or empty
    rows = list(csv.reader(complete))
    header, body = rows[0], rows[1:]
    body = [r for r in body if len(r) == len(header)]
    out: dict[str, np.ndarray] = {}
    columns = zip(*body, strict=True) if body else ([] for _ in header)
    for name, column in zip(header, columns, strict=True):
        if name == "transmit":
            out[name] = np.array([c == "True" for c in column], dtype=bool)
        else:
            out[name] = np.array(list(map(float, column)), dtype=float)
    return out


def write_bytes_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to a temporary file in the same folder, then rename it over ``path``.

    The file gets the mode any other file gets (0666 less the umask), not the temporary file's 0600.
    """
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
        os.chmod(tmp, 0o666 & ~umask())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def write_text_atomic(path: Path, text: str) -> None:
    """``path.write_text(text)``, replacing the file whole (see :func:`write_bytes_atomic`)."""
    write_bytes_atomic(Path(path), text.encode())


def write_json_atomic(path: Path, payload: dict[str, Any], indent: int | None = 2) -> None:
    """Write JSON atomically (see :func:`write_bytes_atomic`); ``indent`` None writes it on one line,
    for a large file (json's indenting encoder is pure Python, four times slower than its compact one)."""
    text = json.dumps(payload, indent=indent, sort_keys=True, default=_json_default)
    write_bytes_atomic(Path(path), text.encode())


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"not JSON-serialisable: {type(value).__name__}")


def pad_rows(columns: dict[str, np.ndarray], n: int) -> dict[str, np.ndarray]:
    """``columns`` extended to ``n`` rows as the in-process fleet leaves a stopped robot's: NaN, and no
    transmission."""
    def padded(column: np.ndarray) -> np.ndarray:
        if column.size >= n:
            return column
        fill = np.zeros(n - column.size, dtype=bool) if column.dtype == bool else np.full(n - column.size, np.nan)
        return np.concatenate([column, fill])

    return {name: padded(column) for name, column in columns.items()}


def merge_trace(plant: dict[str, np.ndarray], controller: dict[str, np.ndarray],
                config: ScenarioConfig, initial_w_norm: float = 0.0,
                initial_rho: float | None = None) -> Trace:
    """Join the plant's per-sample trace with the controller's per-event log.

    ‖Ŵ‖ and ϱ̂ hold from the sample of the measurement that produced them (forward fill).
    """
    n = plant["t"].size
    w_norm = forward_fill(n, controller["k"], controller["w_norm"], initial_w_norm)
    rho = forward_fill(n, controller["k"], controller["rho"],
                       config.controller.initial_rho if initial_rho is None else initial_rho)
    e = np.column_stack([plant["x_e"], plant["y_e"], plant["theta_e"]])
    return Trace(
        t=plant["t"],
        q=np.column_stack([plant["x"], plant["y"], plant["theta"]]),
        q_r=np.column_stack([plant["x_r"], plant["y_r"], plant["theta_r"]]),
        e=e,
        s=sliding_variable(e, plant["v_r"], config.surface),
        u=np.column_stack([plant["v"], plant["omega"]]),
        lam=plant["lam"],
        transmit=plant["transmit"],
        w_norm=w_norm,
        rho=rho,
        v_r=plant["v_r"],
        omega_r=plant["omega_r"],
    )


def trace_row(trace: Trace, k: int, s_k: np.ndarray | None = None) -> list[Any]:
    """Row ``k`` of ``trace`` in :data:`TRACE_COLUMNS` order; ``s_k`` replaces ``trace.s[k]`` when given."""
    s_row = trace.s[k] if s_k is None else s_k
    return [float(trace.t[k]), *map(float, trace.q[k]), *map(float, trace.q_r[k]),
            *map(float, trace.e[k]), *map(float, s_row), *map(float, trace.u[k]),
            float(trace.lam[k]), bool(trace.transmit[k]), float(trace.w_norm[k]),
            float(trace.rho[k]), float(trace.v_r[k]), float(trace.omega_r[k])]


def trace_lines(trace: Trace, start: int, stop: int, s: np.ndarray) -> str:
    """Rows ``start`` … ``stop − 1`` of ``trace`` as the CSV lines of :func:`trace_row`, with ``s``
    (shape (stop − start, 2)) for their sliding variable, made a column block at a time."""
    rows = slice(start, stop)
    head = np.column_stack([trace.t[rows], trace.q[rows], trace.q_r[rows], trace.e[rows], s, trace.u[rows],
                            trace.lam[rows]]).tolist()
    tail = np.column_stack([trace.w_norm[rows], trace.rho[rows], trace.v_r[rows], trace.omega_r[rows]]).tolist()
    transmit = trace.transmit[rows].astype(bool).tolist()
    # The lines csv.writer would make (floats by repr, no field needs quoting, \r\n), a third faster
    # joined here: a 50-robot fleet writes 50 of these.
    return "".join([",".join(map(repr, [*first, sent, *last])) + "\r\n"
                    for first, sent, last in zip(head, transmit, tail, strict=True)])


def write_trace(path: Path, trace: Trace) -> None:
    """The merged trace as CSV (the rows of :func:`trace_row`, made a column block at a time)."""
    _write_whole(path, ",".join(TRACE_COLUMNS) + "\r\n" + trace_lines(trace, 0, trace.t.size, trace.s))


def _write_whole(path: Path, text: str) -> None:
    # Written whole or not at all: an interrupted join must not leave a trace that reads as a shorter run.
    partial = path.with_name(f".{path.name}.partial")
    with open(partial, "w", newline="") as out:
        out.write(text)
        out.flush()
        os.fsync(out.fileno())
    os.replace(partial, path)


#: A field of a bare integer among a plant row's float fields (a float's repr always has '.', 'e', 'inf'
#: or 'nan'): such a row's text would not be what the merged trace writes for it.
_BARE_INTEGER_FIELD = re.compile(r",-?[0-9]+,")
_PLANT_FLOAT_COLUMNS = tuple(i for i, name in enumerate(PLANT_COLUMNS) if name != "transmit")


def join_traces(plant_path: Path, controller: dict[str, np.ndarray], config: ScenarioConfig, out_path: Path,
                n_samples: int | None = None) -> Trace:
    """Write the merged trace of the plant's trace file and the controller's updates to ``out_path``; return it.

    The same bytes and arrays as ``write_trace(out_path, merge_trace(pad_rows(read_csv(plant_path), n),
    controller, config))`` (``n`` = ``n_samples``, default no padding), in about half the time: the
    plant's numbers go into the merged lines as the plant wrote them (a float's repr read back is
    its own repr, so formatting them again would give the same text), only s, ‖Ŵ‖ and ϱ̂ are
    formatted, and the numbers are parsed by numpy's reader (Python's own string-to-double, so
    every bit is float()'s). A file not as the plant's :class:`IncrementalCsv` writes it (another
    header, a bare integer where a float goes, a flag not True or False, a field numpy cannot
    read, a line break inside a row, no rows) is joined the plain way; a number the plant's writer
    never makes (``0.50`` for 0.5) would be kept as it is, where the plain way writes ``0.5``.

    Parameters
    ----------
    controller
        The controller's updates: ``k``, ``w_norm`` and ``rho``, shape (M,) each.
    """
    rows = _plant_rows(plant_path)
    if rows is None:
        trace = merge_trace(pad_rows(read_csv(plant_path), n_samples or 0), controller, config)
        write_trace(out_path, trace)
        return trace
    numbers, heads, middles, tails, sent = rows
    columns = {name: np.ascontiguousarray(numbers[:, j]) for j, name in
               enumerate(PLANT_COLUMNS[i] for i in _PLANT_FLOAT_COLUMNS)}
    columns["transmit"] = np.array(sent, dtype=bool)
    trace = merge_trace(pad_rows(columns, n_samples or 0), controller, config)
    n_rows = len(heads)
    added = zip(trace.s[:n_rows].tolist(), trace.w_norm[:n_rows].tolist(), trace.rho[:n_rows].tolist(), strict=True)
    joined = "".join([f"{head},{s1!r},{s2!r},{middle},{w_norm!r},{rho!r},{tail}\r\n"
                      for head, middle, tail, ((s1, s2), w_norm, rho) in zip(heads, middles, tails, added,
                                                                            strict=True)])
    padded = trace_lines(trace, n_rows, trace.t.size, trace.s[n_rows:]) if trace.t.size > n_rows else ""
    _write_whole(out_path, ",".join(TRACE_COLUMNS) + "\r\n" + joined + padded)
    return trace


def _plant_rows(path: Path) -> tuple[np.ndarray, list[str], list[str], list[str], list[bool]] | None:
    """A plant trace's complete rows as :func:`join_traces` reuses them, None if the file is not as the
    plant writes it: the float columns, shape (rows, 17), and each row's text cut where the merged line
    adds its fields (t … θ_e; v, ω, λ, transmit; v_r, ω_r) and its transmit flag."""
    with open(path, newline="") as handle:
        text = handle.read()
    lines = text.split("\n")[:-1]  # whatever follows the last newline is torn or empty (as read_csv)
    body = [line for line in lines[1:] if line.count(",") == len(PLANT_COLUMNS) - 1]
    if not body or lines[0] != ",".join(PLANT_COLUMNS) + "\r" or _BARE_INTEGER_FIELD.search(text) is not None \
            or any("\r" in line[:-1] for line in lines):  # a break inside a row: csv's reader refuses it
        return None
    heads, middles, tails, sent = [], [], [], []
    for line in body:
        fields = line.split(",", 11)
        middle, v_r, omega_r, _fault = fields[11].rsplit(",", 3)
        flag = middle.rpartition(",")[2]
        if flag not in ("True", "False"):
            return None
        heads.append(",".join(fields[1:11]))
        middles.append(middle)
        tails.append(f"{v_r},{omega_r}")
        sent.append(flag == "True")
    try:
        numbers = np.loadtxt(body, delimiter=",", usecols=_PLANT_FLOAT_COLUMNS, dtype=float, comments=None, ndmin=2)
    except ValueError:
        return None
    return numbers, heads, middles, tails, sent


def read_fates(path: Path, seed: int | None = None) -> dict[str, list[dict[str, Any]]]:
    """The per-link fate records of a ``fates.json`` written by ``ncs relay --record-fates``.

    With ``seed``, the log must have been recorded with it: a replay needs the recorded run's
    messages, byte for byte, and another seed sends others.
    """
    try:
        payload = json.loads(Path(path).read_text())
    except (OSError, ValueError) as exc:
        why = exc.strerror if isinstance(exc, OSError) and exc.strerror else "not JSON"
        raise ConfigError(f"--replay-fates: expected a fates.json file, got {path} ({why})") from exc
    if not isinstance(payload, dict) or not all(isinstance(payload.get(d), list) for d in ("uplink", "downlink")):
        raise ConfigError(f"--replay-fates: expected uplink and downlink fate lists in {path}")
    recorded = payload.get("seed")
    if seed is not None and type(recorded) is int and recorded != seed:
        raise ConfigError(f"--replay-fates: expected a log recorded with this run's seed {seed}, got one of seed "
                          f"{recorded} ({path}; --seed {recorded} replays it)")
    for direction in ("uplink", "downlink"):
        last = -1
        for n, record in enumerate(payload[direction]):
            problem = FateLog.record_problem(record, last)
            if problem is not None:  # else the relay met it mid-run: an IndexError, a NaN delay, a stall
                raise ConfigError(f"--replay-fates: expected fate records as ncs relay --record-fates writes them "
                                  f"({problem}), got {direction} record {n} of {path}: {json.dumps(record)[:200]}")
            last = record["index"]
    return {d: payload[d] for d in ("uplink", "downlink")}


def trace_extent(path: Path) -> dict[str, Any] | None:
    """Where a trace written by :class:`IncrementalCsv` ends: its complete rows and the last row's
    ``t`` (or ``t_sim``), None if there is no such file."""
    if not Path(path).is_file():
        return None
    try:
        columns = read_csv(path)
    except (OSError, ValueError, IndexError):
        return {"rows": 0, "t_last": None}
    times = columns.get("t", columns.get("t_sim"))
    rows = 0 if times is None else int(times.size)
    return {"rows": rows, "t_last": float(times[-1]) if rows else None}
