"""``ncs show`` and ``ncs ls``: what a run, compare or sweep directory holds, without rerunning it."""

from __future__ import annotations

import contextlib
import shlex
import time
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.markup import escape
from rich.table import Table

from ncs.cli.fleet_output import print_fleet_run
from ncs.cli.output import (
    METRIC_UNITS_NOTE,
    UNITS,
    add_columns,
    console,
    network_name,
    new_table,
    print_grid,
    print_json,
)
from ncs.cli.scenario_options import JsonOption, RunArgument
from ncs.cli.sweep_commands import points_title, print_points
from ncs.cli.values import path_argument
from ncs.core.errors import ConfigError
from ncs.experiments.fleet import headline
from ncs.experiments.records import format_cell
from ncs.experiments.rundir import (
    COMPARE_SIDES,
    RUNS_ROOT,
    SUMMARY,
    SWEEP_SPEC,
    SWEEP_SUMMARY,
    RunDirError,
    directory_kind,
    is_complete_run,
    load_config_of,
    load_run,
    read_json,
    read_status,
    resolve_run,
    run_id_of_dir,
    run_ref,
    unfinished_payload,
    unfinished_text,
)
from ncs.experiments.sweep import finished_part

LS_COLUMNS = {"id": "id", "kind": "kind", "trigger": "trigger", "clock": "clock", "duration_s": "T [s]",
              "network": "network", "n_updates": "N_up", "iae_ss": "IAE_ss [‖e‖·s]", "iac_ss": "IAC_ss [‖u‖·s]",
              "wall_s": "wall [s]",
              "date": "date"}
LS_NUMERIC = {"duration_s", "n_updates", "iae_ss", "iac_ss", "wall_s"}
#: Summary keys that ``ncs show`` leaves to ``--json``: nested detail (docs/summary.md).
NESTED_KEYS = ("processes", "links", "latency_ms", "tick_lateness_ms", "messages", "receivers")


def summary_rows(summary: dict[str, Any]) -> dict[str, Any]:
    """The scalar fields of a summary, as ``ncs show`` lists them, with the total of ``messages``."""
    rows = {k: v for k, v in summary.items() if k not in NESTED_KEYS and not isinstance(v, dict | list)}
    messages = summary.get("messages")
    if isinstance(messages, dict) and "total" in messages:
        rows["messages"] = messages["total"]
    return rows


def compare_payload(path: Path) -> dict[str, Any]:
    """Both sides of a compare directory and the reduction of control updates (and of messages if counted)."""
    if not all((path / side / SUMMARY).is_file() for side in COMPARE_SIDES):
        # Interrupted or failed: what its status says, and each side's summary or where it stopped.
        status = read_status(path) or {}
        state, detail = status.get("state", "unknown"), status.get("detail", "")
        if state == "finished":  # it did finish: a side's files went since
            gone = [f"{side}/{SUMMARY}" for side in COMPARE_SIDES if not (path / side / SUMMARY).is_file()]
            state, detail = "damaged", f"it finished, but {' and '.join(gone)} is gone"
        return {"path": str(path), "kind": "compare", "finished": False, "state": state, "detail": detail,
                **{side: load_run(path / side).summary if (path / side / SUMMARY).is_file()
                   else unfinished_payload(path / side) for side in COMPARE_SIDES}}
    sides = {side: load_run(path / side).summary for side in COMPARE_SIDES}
    payload: dict[str, Any] = {"path": str(path), "kind": "compare", **sides}
    # headline: a fleet's N_up is per robot on average (the same robots on both sides).
    n_event, n_time = (headline(sides[side])["n_updates"] for side in ("event", "time"))
    payload["update_reduction"] = 1.0 - n_event / n_time if n_time else None
    if (path / "compare.json").is_file():
        payload["reduction"] = read_json(path / "compare.json").get("reduction")
    return payload


def sweep_payload(path: Path) -> dict[str, Any]:
    """``sweep.json``, or only the specification of a sweep that has not finished."""
    if (path / SWEEP_SUMMARY).is_file():
        return {"path": str(path), "kind": "sweep", **read_json(path / SWEEP_SUMMARY)}
    payload = {"path": str(path), "kind": "sweep", "finished": False, **read_json(path / SWEEP_SPEC)}
    try:  # the points that did finish (ncs show listed none of an interrupted sweep's)
        part, total = finished_part(path)
    except (ConfigError, RunDirError):
        return payload
    return {**payload, "runs_total": total, "runs": part.run_rows(), "points": part.point_rows()}


FAILURE = "failure.json"


def failure_text(payload: dict[str, Any]) -> str:
    """A failed run in words: what ended it, which process died, where each trace ends."""
    lines = [f"run {payload.get('run_id')} ({payload.get('clock')}) failed: {payload.get('error')}"]
    process = payload.get("process")
    if process:
        lines.append(f"  {process['role']} (pid {process['pid']}) {process['what']}: {process['how']}")
    for name, extent in (payload.get("traces") or {}).items():
        if extent is None:
            lines.append(f"  {name}: none")
        else:
            where = f"t = {extent['t_last']:g} s" if extent.get("t_last") is not None else "no row"
            lines.append(f"  {name}: {extent['rows']} rows, ends at {where}")
    return escape("\n".join(lines))


def show_payload(path: Path) -> dict[str, Any]:
    """What ``ncs show --json`` prints for any kind of directory."""
    fleet = path.parent.parent
    if path.parent.name == "robots" and (fleet / SUMMARY).is_file() and not (path / SUMMARY).is_file():
        raise RunDirError(f"RUN: expected a run, compare or sweep directory, got {path}, one robot of the fleet "
                          f"run {fleet} (ncs show {fleet} shows every robot; ncs plot {path} plots this one)")
    kind = directory_kind(path)
    if kind == "compare":
        return compare_payload(path)
    if kind == "sweep":
        return sweep_payload(path)
    if kind == "run":
        if not (path / SUMMARY).is_file():
            return unfinished_payload(path)
        record = load_run(path)
        status = read_status(path)
        return {"path": str(path), **record.summary, "kind": record.kind, "date": record.created,
                "state": status.get("state") if status else "finished"}
    if (path / FAILURE).is_file():
        return {"path": str(path), "kind": "failed", **read_json(path / FAILURE)}
    raise RunDirError(f"RUN: expected a run, compare or sweep directory, got {path}")


def _metric_table(title: str, columns: list[str], rows: dict[str, list[Any]],
                  caption: str | None = METRIC_UNITS_NOTE) -> Table:
    table = new_table(title, caption)
    add_columns(table, ["field", "unit", *columns], set(columns))
    for key, values in rows.items():
        table.add_row(key, UNITS.get(key, ""), *(format_cell(v) for v in values))
    return table


def show(run: RunArgument, as_json: JsonOption = False) -> None:
    """Summarise a run, compare or sweep directory; for a failed or interrupted run, what happened."""
    path = resolve_run(run)
    payload = show_payload(path)
    if as_json:
        print_json(payload)
        return
    if payload["kind"] == "compare" and payload.get("finished") is False:
        console.print(escape(f"compare {run_id_of_dir(path)} {payload['state']}, unfinished"
                             + (f": {payload['detail']}" if payload["detail"] else "")))
        for side in COMPARE_SIDES:
            if not (path / side).is_dir():
                console.print(escape(f"  {side}: no folder {path / side}"))
            elif "trace_ends" in payload[side]:
                console.print(escape(f"  {side}: " + unfinished_text(path / side, "\n    ")))
            else:
                figures = headline(payload[side])
                console.print(escape(f"  {side}: finished, N_up {figures['n_updates']:g}, IAE_ss "
                                     + (f"{figures['iae_ss']:.4g} ‖e‖·s" if figures["iae_ss"] is not None else "–")))
    elif payload["kind"] == "compare":
        sides = [_with_network(summary_rows(payload[s]), _network_of(path / s, payload[s])) for s in COMPARE_SIDES]
        rows = {k: [side.get(k) for side in sides] for k in sides[0]}
        console.print(_metric_table(f"compare {run_id_of_dir(path)}", list(COMPARE_SIDES), rows))
        console.print(f"event triggering: {100 * payload['update_reduction']:.2f} % fewer control updates"
                      + (f", {100 * payload['reduction']:.2f} % fewer messages on the wire"
                         if payload.get("reduction") is not None else ""))
    elif payload["kind"] == "failed":
        console.print(failure_text(payload))
    elif payload["kind"] == "sweep":
        finished_runs = f", {len(payload['runs'])} of {payload['runs_total']} runs finished" \
            if "runs_total" in payload else ""
        print_points(payload.get("points", []),
                     points_title(f"sweep {run_id_of_dir(path)}{finished_runs}", len(payload.get("seeds", [])) or 1),
                     [axis["key"] for axis in payload.get("axes", [])])
        if payload.get("finished") is False:
            # Its path where it is not under runs/ (its id alone was then no --resume could find).
            resume = f"ncs sweep --resume {shlex.quote(run_ref(path))}"
            if "runs_total" in payload and len(payload["runs"]) == payload["runs_total"]:
                # Every run is there, the tables are not (sweep.json deleted, or the sweep stopped as it wrote them).
                console.print(escape(f"every run of this sweep finished but its tables ({SWEEP_SUMMARY}) are missing; "
                                     f"{resume} writes them, running nothing"))
            else:
                console.print(escape(f"this sweep has not finished; {resume} runs what is missing"))
    elif "trace_ends" in payload:
        console.print(unfinished_text(path, "\n  "))
    else:
        network = _network_of(path, payload)
        rows = {k: [v] for k, v in _with_network(summary_rows(payload), network).items()}
        fleet = payload.get("fleet") is not None and payload.get("robots") is not None
        console.print(_metric_table(f"{payload['kind']} {run_id_of_dir(path)}", ["value"], rows,
                                    None if fleet else METRIC_UNITS_NOTE))
        if fleet:  # its results are per robot: the tables ncs run and ncs simulate print
            print_fleet_run(payload, f"ncs show {run_id_of_dir(path)}", network or "custom", show_hint=False)
            console.print(METRIC_UNITS_NOTE, style="dim")


def _with_network(rows: dict[str, Any], network: str | None) -> dict[str, Any]:
    """A summary's rows with its ``network_profile`` row as ``network``: the profile, else ideal or custom."""
    return {("network" if k == "network_profile" else k): (network if k == "network_profile" else v)
            for k, v in rows.items()}


def _network_of(path: Path, summary: dict[str, Any]) -> str | None:
    """The profile a run named, else ideal or custom from its config.toml; a replayed log's fates say more."""
    if summary.get("replayed_fates"):
        return f"fates replayed from {Path(summary['replayed_fates']).name}"
    if summary.get("network_profile"):
        return str(summary["network_profile"])
    try:
        return network_name(load_config_of(path))
    except ConfigError:
        return None


def _entry(path: Path, kind: str | None = None) -> dict[str, Any]:
    """One run's row: its key figures and status (a run without a summary: its status only)."""
    status = read_status(path)
    damage = None
    if (path / SUMMARY).is_file():
        try:
            record = load_run(path)
            entry = {**record.key_figures(), "duration_s": record.summary.get("duration_s"),
                     "network": _network_of(path, record.summary), "state": status["state"] if status else "finished"}
        except (RunDirError, KeyError, TypeError, AttributeError) as exc:  # one damaged run must not end the list
            damage = str(exc) if isinstance(exc, RunDirError) else \
                f"{path / SUMMARY}: expected a run's summary, got one it cannot list ({type(exc).__name__}: {exc})"
    if not (path / SUMMARY).is_file() or damage is not None:
        unfinished = unfinished_payload(path)
        entry = {"id": str(path), "kind": unfinished["kind"], "trigger": None, "clock": unfinished["clock"],
                 "duration_s": None,
                 "network": None, "n_updates": None, "iae_ss": None, "iac_ss": None, "wall_s": None,
                 "date": unfinished.get("updated"), "state": "damaged" if damage else unfinished["state"],
                 "detail": damage or unfinished["detail"]}
        with contextlib.suppress(ConfigError):
            config = load_config_of(path)
            entry.update(trigger=config.trigger.kind, duration_s=config.duration, network=network_name(config))
    if kind is not None:
        entry["kind"] = kind
    return entry


def list_entries(root: Path, include_unfinished: bool = False) -> list[dict[str, Any]]:
    """Key figures of every run, compare side and sweep directly under ``root`` (and ``root`` itself).

    Runs without a summary (failed, interrupted, running) only with ``include_unfinished``.
    """
    candidates = [root, *sorted(p for p in root.iterdir() if p.is_dir())] if root.is_dir() else []
    entries: list[dict[str, Any]] = []
    sides: set[Path] = set()  # listed as a compare's sides already (ncs ls COMPARE listed them twice)
    for path in candidates:
        if path in sides:
            continue
        kind = directory_kind(path)
        if kind == "run" and (include_unfinished or is_complete_run(path)):
            entries.append(_entry(path))
        elif kind == "compare":
            sides.update(path / side for side in COMPARE_SIDES)
            for side in COMPARE_SIDES:
                if is_complete_run(path / side) or (include_unfinished and directory_kind(path / side)):
                    entries.append(_entry(path / side, f"compare/{side}"))
        elif kind == "sweep":
            try:
                payload = sweep_payload(path)
            except RunDirError as exc:  # listed with --all, as a damaged run is; the others still are
                if include_unfinished:
                    entries.append({**dict.fromkeys(LS_COLUMNS), "id": str(path), "kind": "sweep",
                                    "state": "damaged", "detail": str(exc)})
                continue
            runs = payload.get("runs", [])
            finished = payload.get("finished") is not False
            date = (path / SWEEP_SUMMARY) if (path / SWEEP_SUMMARY).is_file() else (path / SWEEP_SPEC)
            backend = payload.get("backend")
            # As a run's entry: its kind, the clock its runs ran on (the backend is a field of its own),
            # the date in UTC; how many of its runs finished in runs and runs_total.
            entries.append({"id": str(path), "kind": "sweep", "robots": None,
                            "runs": len(runs), "runs_total": len(runs) if finished else payload.get("runs_total"),
                            "trigger": ",".join(payload.get("triggers", [])), "backend": backend,
                            "clock": SWEEP_CLOCKS.get(backend, backend),
                            "duration_s": payload.get("duration"), "network": None,
                            "n_updates": None, "iae_ss": None, "iac_ss": None,
                            "wall_s": sum(r.get("wall_s") or 0.0 for r in runs) if runs else None,
                            "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(date.stat().st_mtime)),
                            "state": "finished" if finished else "unfinished"})
    for entry in entries:
        # Ids relative to the listed directory: what ncs show, ncs plot and ncs sweep --resume accept.
        entry["id"] = str(Path(entry["id"]).relative_to(root)) if Path(entry["id"]) != root else "."
    return entries


#: The clock of a sweep's runs, by its backend.
SWEEP_CLOCKS = {"simulate": "in-process", "distributed": "lockstep"}


def _ls_cell(entry: dict[str, Any], column: str) -> Any:
    """What ``ncs ls`` shows of ``entry`` in ``column``: a short date, a fleet's kind with its size, a
    sweep's with how many of its runs finished."""
    value = entry.get(column)
    if column == "date":
        return _short_date(value)
    if column == "kind" and (entry.get("robots") or 1) > 1:
        return f"{value} ({entry['robots']} robots)"
    if column == "kind" and value == "sweep":
        runs, total = entry.get("runs"), entry.get("runs_total")
        if entry.get("state") == "damaged" or runs is None:
            return f"sweep ({entry.get('state') or 'unfinished'})"
        return f"sweep ({runs} runs)" if runs == total else f"sweep ({runs} of {total if total else '?'} runs)"
    return value


def ls(
    directory: Annotated[Path, typer.Argument(metavar="DIR", parser=path_argument("DIR", "a folder's path"),
                                              help="Where the run directories are.")] = RUNS_ROOT,
    show_all: Annotated[bool, typer.Option(
        "--all", help="Also list runs without a summary (failed, interrupted, running), with their status.")]
    = False,
    as_json: JsonOption = False,
) -> None:
    """List runs, compare sides and sweeps with their key figures; their ids are what ncs show and ncs plot take."""
    if not directory.is_dir():
        if directory == RUNS_ROOT:
            if as_json:
                print_json({"directory": str(directory), "runs": []})
            else:
                console.print(f"no runs yet: {directory}/ does not exist (ncs run, ncs compare and "
                              "ncs simulate --out make runs)")
            return
        raise RunDirError(f"DIR: expected a directory, got {str(directory)!r}")
    entries = list_entries(directory, show_all)
    if as_json:
        print_json({"directory": str(directory), "runs": entries})
        return
    columns = dict(LS_COLUMNS)
    if show_all:
        columns["state"] = "status"
    rows = [[format_cell(_ls_cell(entry, k)) for k in columns] for entry in entries]
    fleets = any((entry.get("robots") or 1) > 1 for entry in entries)
    print_grid(f"runs in {directory}/ (ncs show ID)", list(columns.values()), rows,
               {columns[k] for k in LS_NUMERIC}, "N_up: control updates; T: simulated duration; wall: wall-clock "
               "time of the loop" + ("; a fleet's N_up, IAE_ss and IAC_ss: means over its robots" if fleets else ""))
    if not show_all:
        hidden = len(list_entries(directory, True)) - len(entries)
        if hidden:
            console.print(f"{hidden} run(s) without a summary (failed, interrupted, running or damaged) not shown: "
                          "ncs ls --all")


def _short_date(value: Any) -> Any:
    """``2026-12-15 15:36`` from an ISO date with seconds and offset."""
    if isinstance(value, str) and "T" in value:
        return value.replace("T", " ")[:16]
    return value


def register(app: typer.Typer) -> None:
    """Add ``show`` and ``ls`` to ``app``."""
    app.command("show")(show)
    app.command("ls")(ls)
