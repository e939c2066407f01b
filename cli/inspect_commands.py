"""``ncs show`` and ``ncs ls``: what a run, compare or sweep directory holds, without rerunning it."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.markup import escape
from rich.table import Table

from ncs.cli.output import console, print_json
from ncs.cli.scenario_options import JsonOption
from ncs.cli.sweep_commands import points_table
from ncs.experiments.records import format_cell
from ncs.experiments.rundir import (
    COMPARE_SIDES,
    SWEEP_SPEC,
    SWEEP_SUMMARY,
    RunDirError,
    directory_kind,
    load_run,
    read_json,
)

LS_COLUMNS = {"id": "id", "kind": "kind", "trigger": "trigger", "clock": "clock", "n_updates": "N_up",
              "iae_ss": "IAE_ss", "iac_ss": "IAC_ss", "wall_s": "wall s", "date": "date"}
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
    sides = {side: load_run(path / side).summary for side in COMPARE_SIDES}
    payload: dict[str, Any] = {"path": str(path), "kind": "compare", **sides}
    n_time = sides["time"]["n_updates"]
    payload["update_reduction"] = 1.0 - sides["event"]["n_updates"] / n_time if n_time else None
    if (path / "compare.json").is_file():
        payload["reduction"] = read_json(path / "compare.json").get("reduction")
    return payload


def sweep_payload(path: Path) -> dict[str, Any]:
    """``sweep.json``, or only the specification of a sweep that has not finished."""
    if (path / SWEEP_SUMMARY).is_file():
        return {"path": str(path), "kind": "sweep", **read_json(path / SWEEP_SUMMARY)}
    return {"path": str(path), "kind": "sweep", "finished": False, **read_json(path / SWEEP_SPEC)}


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
    kind = directory_kind(path)
    if kind == "compare":
        return compare_payload(path)
    if kind == "sweep":
        return sweep_payload(path)
    if kind == "run":
        record = load_run(path)
        return {"path": str(path), **record.summary, "kind": record.kind, "date": record.created}
    if (path / FAILURE).is_file():
        return {"path": str(path), "kind": "failed", **read_json(path / FAILURE)}
    raise RunDirError(f"expected a run, compare or sweep directory, got {path}")


def _metric_table(title: str, columns: list[str], rows: dict[str, list[Any]]) -> Table:
    table = Table(title=title)
    table.add_column("metric")
    for col in columns:
        table.add_column(col, justify="right")
    for key, values in rows.items():
        table.add_row(key, *(format_cell(v) for v in values))
    return table


def show(
    run: Annotated[Path, typer.Argument(help="A run, compare or sweep directory.")],
    as_json: JsonOption = False,
) -> None:
    """Summarise a finished run directory (also compare and sweep directories)."""
    payload = show_payload(run)
    if as_json:
        print_json(payload)
        return
    if payload["kind"] == "compare":
        sides = [summary_rows(payload[s]) for s in COMPARE_SIDES]
        rows = {k: [side.get(k) for side in sides] for k in sides[0]}
        console.print(_metric_table(f"compare {run}", list(COMPARE_SIDES), rows))
        console.print(f"event triggering: {100 * payload['update_reduction']:.2f} % fewer control updates"
                      + (f", {100 * payload['reduction']:.2f} % fewer messages on the wire"
                         if payload.get("reduction") is not None else ""))
    elif payload["kind"] == "failed":
        console.print(failure_text(payload))
    elif payload["kind"] == "sweep":
        console.print(points_table(payload.get("points", []), f"sweep {run}"))
        if payload.get("finished") is False:
            console.print("this sweep has not finished; rerun the same ncs sweep command to resume it")
    else:
        rows = {k: [v] for k, v in summary_rows(payload).items()}
        console.print(_metric_table(f"{payload['kind']} {run}", ["value"], rows))


def list_entries(root: Path) -> list[dict[str, Any]]:
    """Key figures of every run, compare side and sweep directly under ``root`` (and ``root`` itself)."""
    candidates = [root, *sorted(p for p in root.iterdir() if p.is_dir())] if root.is_dir() else []
    entries: list[dict[str, Any]] = []
    for path in candidates:
        kind = directory_kind(path)
        if kind == "run" and (path / "summary.json").is_file():
            entries.append(load_run(path).key_figures())
        elif kind == "compare":
            for side in COMPARE_SIDES:
                if (path / side / "summary.json").is_file():
                    entries.append({**load_run(path / side).key_figures(), "kind": f"compare/{side}"})
        elif kind == "sweep":
            payload = sweep_payload(path)
            runs = payload.get("runs", [])
            date = (path / SWEEP_SUMMARY) if (path / SWEEP_SUMMARY).is_file() else (path / SWEEP_SPEC)
            entries.append({"id": str(path), "kind": f"sweep ({len(runs)} runs)" if runs else "sweep (unfinished)",
                            "trigger": ",".join(payload.get("triggers", [])), "clock": payload.get("backend"),
                            "n_updates": None, "iae_ss": None, "iac_ss": None,
                            "wall_s": sum(r.get("wall_s") or 0.0 for r in runs) if runs else None,
                            "date": time.strftime("%Y-%m-%dT%H:%M:%S", time.localtime(date.stat().st_mtime))})
    for entry in entries:
        # Relative ids keep the listing narrow; the JSON carries them the same way.
        entry["id"] = str(Path(entry["id"]).relative_to(root)) if Path(entry["id"]) != root else "."
    return entries


def ls(
    directory: Annotated[Path, typer.Argument(help="Where the run directories are.")] = Path("runs"),
    as_json: JsonOption = False,
) -> None:
    """List run, compare and sweep directories with their key figures."""
    if not directory.is_dir():
        raise RunDirError(f"expected a directory, got {directory}")
    entries = list_entries(directory)
    if as_json:
        print_json({"directory": str(directory), "runs": entries})
        return
    table = Table(title=f"runs in {directory}")
    for key, header in LS_COLUMNS.items():
        # Fold rather than cut: an id or date cut to "…" is useless.
        table.add_column(header, justify="right" if key in ("n_updates", "iae_ss", "iac_ss", "wall_s") else "left",
                         overflow="fold")
    for entry in entries:
        table.add_row(*(format_cell(entry.get(k)) for k in LS_COLUMNS))
    if not console.is_terminal:
        # A pipe or file has no width to respect; 80 columns would fold every id.
        console.width = max(console.width, 160)
    console.print(table)


def register(app: typer.Typer) -> None:
    """Add ``show`` and ``ls`` to ``app``."""
    app.command("show")(show)
    app.command("ls")(ls)
