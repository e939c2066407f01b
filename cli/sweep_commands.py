"""``ncs sweep`` (any parameters, in parallel, resumable) and ``ncs baseline`` (equal-performance period)."""

from __future__ import annotations

import contextlib
import os
import shlex
from pathlib import Path
from typing import Annotated, Any

import typer

from ncs.cli.output import METRIC_UNITS_NOTE, add_columns, console, new_table, print_grid, print_json, scenario_heading
from ncs.cli.plot_commands import plot_directory
from ncs.cli.progress import count_progress
from ncs.cli.scenario_options import (
    DurationOption,
    JsonOption,
    LawOption,
    ScenarioRecipe,
    SeedOption,
    scenario_recipe,
)
from ncs.cli.values import choice, folder, integer
from ncs.experiments.baseline import find_baseline
from ncs.experiments.cluster import SCHEDULER_FORM, connect, parse_scheduler
from ncs.experiments.plots import parse_formats
from ncs.experiments.records import format_cell, records_markdown, write_records_csv
from ncs.experiments.rundir import (
    SWEEP_SPEC,
    SWEEP_SUMMARY,
    check_writable_dir,
    directory_kind,
    read_json,
    resolve_run,
    run_id_of_dir,
    run_ref,
)
from ncs.experiments.sweep import (
    ALIASES,
    BACKENDS,
    SWEEP_TRIGGERS,
    SweepError,
    SweepResult,
    SweepSpec,
    check_sweep_dir,
    clear_entries,
    parse_axis,
    parse_seeds,
    run_sweep,
)
from ncs.loop.limits import check_run_size
from ncs.loop.tracefile import write_json_atomic, write_text_atomic

POINT_METRICS = ("n_seeds", "n_updates", "iae_ss", "iac_ss", "pareto")
POINT_HEADERS = {"n_seeds": "seeds", "n_updates": "N_up", "iae_ss": "IAE_ss [‖e‖·s]", "iac_ss": "IAC_ss [‖u‖·s]",
                 "pareto": "Pareto"}
RUN_COLUMNS_TAIL = ("trigger", "seed", "n_updates", "iae_ss", "iac_ss", "wall_s", "status")
JobsOption = Annotated[int, typer.Option("--jobs", metavar="N", parser=integer(0), show_default="0: one per core",
                                         help="Worker processes.")]


def point_columns(points: list[dict[str, Any]], keys: list[str] | None = None) -> list[str]:
    """Parameter columns (in the order swept: ``keys``, the axes' keys, where the points' own order
    is lost, as in a sweep.json written with sorted keys), then trigger and the metrics."""
    fixed = {"label", "trigger", *POINT_METRICS}
    params = [k for k in (points[0] if points else {}) if k not in fixed]
    if keys is not None:
        params = [k for k in keys if k in params] + [k for k in params if k not in keys]
    return [*params, "trigger", *POINT_METRICS]


def points_title(name: str, seeds: int) -> str:
    """The heading of a sweep's table of points."""
    return f"{name} (means over {seeds} seed(s); bold: Pareto front of N_up and IAE_ss)"


def print_points(points: list[dict[str, Any]], title: str, keys: list[str] | None = None) -> None:
    """The sweep's points as a table (parameters in the order of ``keys``), Pareto-optimal ones in bold."""
    columns = point_columns(points, keys)
    headers = [POINT_HEADERS.get(c, c) for c in columns]
    rows = [[format_cell(point.get(c)) for c in columns] for point in points]
    print_grid(title, headers, rows, {POINT_HEADERS.get(c, c) for c in POINT_METRICS},
               "N_up: control updates, means over the seeds; Pareto: no point of the same network, fleet and plant "
               "does as well in N_up and IAE_ss and better in one",
               ["bold" if point.get("pareto") else None for point in points])


def write_sweep_outputs(result: SweepResult, plot: bool, formats: tuple[str, ...]) -> list[Path]:
    """``sweep.csv`` and ``sweep.md`` (one row per point), ``sweep_runs.csv`` (per run), ``sweep.json`` last."""
    directory = result.directory
    points = result.point_rows()
    columns = point_columns(points)
    runs = result.run_rows()
    run_columns = [*[c for c in columns if c not in ("trigger", *POINT_METRICS)], "run_id", *RUN_COLUMNS_TAIL]
    write_records_csv(directory / "sweep.csv", columns, points)
    write_text_atomic(directory / "sweep.md", records_markdown(columns, points, numeric=POINT_METRICS))
    write_records_csv(directory / "sweep_runs.csv", run_columns, runs)
    write_json_atomic(directory / SWEEP_SUMMARY, result.as_dict())
    files = [directory / n for n in ("sweep.csv", "sweep.md", "sweep_runs.csv", SWEEP_SUMMARY)]
    if plot:
        files += plot_directory(directory, directory, formats)[1]
    return files


@scenario_recipe("duration", "allow_violations")
def sweep(
    params: Annotated[list[str] | None, typer.Argument(
        metavar="KEY=V1,V2,…",
        help="Per swept parameter: a dotted scenario key (trigger.alpha=0.05,0.1) or an alias "
             f"({', '.join(ALIASES)}).", show_default=False)] = None,
    trigger: Annotated[str, typer.Option("--trigger", metavar="KIND", parser=choice(tuple(SWEEP_TRIGGERS)),
                                         help="event, time or both.")] = "event",
    seeds: Annotated[str, typer.Option("--seeds", metavar="SEEDS",
                                       help="N (seeds 0 … N−1), A-B or a,b,c.")] = "1",
    jobs: JobsOption = 0,
    out: Annotated[Path | None, typer.Option(
        "--out", metavar="DIR", parser=folder,
        show_default="runs/sweep-<hash of the arguments>, so that a rerun resumes",
        help="Sweep directory.")] = None,
    resume: Annotated[str | None, typer.Option(
        "--resume", metavar="SWEEP", show_default="none",
        help="Run what is missing of an earlier sweep, by its id as ncs ls lists it (or its path), with the "
             "arguments it was started with.")] = None,
    backend: Annotated[str, typer.Option("--backend", metavar="BACKEND", parser=choice(BACKENDS),
                                         help="simulate (in-process) or distributed (ncs run).")] = "simulate",
    scheduler: Annotated[str | None, typer.Option(
        "--scheduler", metavar=SCHEDULER_FORM, show_default="none: worker processes here",
        help="Run the points on the Dask cluster of this scheduler (needs the dask extra); results are "
             "written here.")] = None,
    force: Annotated[bool, typer.Option(
        "--force", help="Replace what --out holds: an earlier run, or a sweep of other arguments (its tables and "
                        "the runs this sweep does not share are removed first). A rerun of the same sweep needs "
                        "none: it runs what is missing.")]
    = False,
    plot: Annotated[bool, typer.Option("--plot", help="Also draw the Pareto figure (pareto.png, .svg).")] = False,
    formats: Annotated[str, typer.Option("--format", metavar="LIST", help="Figure formats with --plot: png, svg.")]
    = "png,svg",
    *,
    recipe: ScenarioRecipe,
    as_json: JsonOption = False,
) -> None:
    """Run the Cartesian product of parameter values (× triggers × seeds) in parallel; finished runs are kept."""
    figure_formats = parse_formats(formats)
    if formats != "png,svg" and not plot:  # else ignored: the figures it names are drawn with --plot only
        raise typer.BadParameter(f"expected it with --plot, which draws the figures it names, got {formats!r} "
                                 "without --plot", param_hint="--format")
    address = None if scheduler is None else parse_scheduler(scheduler)
    if address is not None and jobs != 0:
        raise SweepError(f"--jobs: expected none with --scheduler (the cluster's workers run the points), got {jobs}")
    if resume is not None:
        if params:
            raise SweepError(f"--resume: expected no parameters besides it (the sweep's are in its "
                             f"{SWEEP_SPEC}), got {' '.join(params)}")
        # What the sweep is, is its spec's: these were ignored in silence (how it runs may change).
        given = [name for name, changed in (
            ("--trigger", trigger != "event"), ("--seeds", seeds != "1"), ("--out", out is not None),
            ("--backend", backend != "simulate"), ("--force", force), ("--config", recipe.config is not None),
            ("--set", bool(recipe.sets)), ("--duration", recipe.duration is not None),
            ("--allow-violations", recipe.allow_violations)) if changed]
        if given:
            raise SweepError(f"--resume: expected no scenario options besides it (the sweep's are in its "
                             f"{SWEEP_SPEC}; --jobs, --scheduler, --plot and --format may change), got "
                             f"{', '.join(given)}")
        directory = resolve_run(resume, option="--resume")
        kind = directory_kind(directory)
        if kind == "sweep" and not (directory / SWEEP_SPEC).is_file():
            where = shlex.quote(run_ref(directory))
            raise SweepError(f"--resume: expected a sweep directory with its {SWEEP_SPEC}, got {str(directory)!r}, "
                             f"whose {SWEEP_SPEC} is gone (what it ran: ncs show {where}; the same ncs sweep with "
                             f"--out {where} --force keeps the runs it shares)")
        if kind != "sweep":  # else "expected a file …/sweep_spec.json (is the run finished?)" of a finished run
            raise SweepError(f"--resume: expected a sweep directory (one with {SWEEP_SPEC}), got {str(directory)!r}"
                             + (f", a {kind} directory" if kind else ""))
        spec = SweepSpec.from_dict(read_json(directory / SWEEP_SPEC))
    else:
        if not params:
            raise typer.BadParameter("expected at least one KEY=V1,V2,… (or --resume SWEEP), got none",
                                     param_hint="KEY=V1,V2,…")
        spec = SweepSpec(tuple(parse_axis(p) for p in params), SWEEP_TRIGGERS[trigger], parse_seeds(seeds), backend,
                         recipe.config, tuple(recipe.sets or ()), recipe.duration, recipe.allow_violations)
        directory = out or spec.default_dir()
    check_writable_dir(directory)
    points = spec.points()
    for point in points:
        check_run_size(point.config)
    replaced = check_sweep_dir(directory, spec, force)
    total = len(points)
    # Connected before anything is written, so that a scheduler that does not answer leaves nothing.
    with connect(address) if address is not None else contextlib.nullcontext() as client, \
            count_progress(f"sweep {directory.name}", total, console, enabled=not as_json) as progress:
        clear_entries(replaced)
        result = run_sweep(spec, directory, jobs if jobs > 0 else (os.cpu_count() or 1), progress, client)
    files = write_sweep_outputs(result, plot, figure_formats)
    if as_json:
        print_json({**result.as_dict(), "files": [str(f) for f in files]})
        return
    print_points(result.point_rows(), points_title(f"sweep {run_id_of_dir(directory)}", len(spec.seeds)))
    console.print(f"ran {len(result.ran)}, kept {len(result.skipped)} finished run(s); results in {directory} "
                  f"(ncs show {shlex.quote(run_ref(directory))})")


@scenario_recipe("allow_violations")
def baseline(
    seed: SeedOption = 0,
    duration: DurationOption = None,
    law: LawOption = None,
    max_period: Annotated[int, typer.Option("--max-period", metavar="SAMPLES", parser=integer(1),
                                            help="Longest period scanned, in samples.")] = 500,
    patience: Annotated[int, typer.Option(
        "--patience", metavar="N", parser=integer(1),
        help="Stop after this many consecutive periods worse than event triggering.")] = 10,
    jobs: JobsOption = 0,
    out: Annotated[Path | None, typer.Option("--out", metavar="DIR", parser=folder, show_default="none: no files",
                                             help="Write baseline.json and baseline.csv here.")] = None,
    *,
    recipe: ScenarioRecipe,
    as_json: JsonOption = False,
) -> None:
    """Find the longest periodic sampling that tracks as well as event triggering (IAE_ss no worse)."""
    if out is not None:
        check_writable_dir(out)
    scenario = recipe.build(trigger="event", law=law, duration=duration)
    with count_progress("periods scanned", max_period, console, enabled=not as_json) as progress:
        result = find_baseline(scenario, seed, jobs if jobs > 0 else (os.cpu_count() or 1), max_period, patience,
                               progress)
    payload = result.as_dict()
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        write_records_csv(out / "baseline.csv", ("period", "n_updates", "iae_ss", "iac_ss", "no_worse"),
                          payload["curve"])
        write_json_atomic(out / "baseline.json", payload)
        payload["out"] = str(out)
    if as_json:
        print_json(payload)
        return
    table = new_table(f"Periodic sampling against event triggering: {scenario_heading(scenario, seed, 'in-process')}"
                      f" (event-triggered: IAE_ss {result.event['iae_ss']:.4g} ‖e‖·s, N_up "
                      f"{result.event['n_updates']})", METRIC_UNITS_NOTE)
    headers = ["period [samples]", "period [s]", "N_up", "IAE_ss [‖e‖·s]", "IAC_ss [‖u‖·s]", "no worse"]
    add_columns(table, headers, set(headers))
    for p in result.curve:
        table.add_row(str(p.period), f"{p.period * result.dt:.3g}", str(p.n_updates), f"{p.iae_ss:.4g}",
                      f"{p.iac_ss:.4g}", "yes" if p.no_worse else "no", style="bold" if p == result.best else None)
    console.print(table)
    best = result.best
    console.print(f"event triggering: {100 * result.reduction_vs_dt:.2f} % fewer updates than sampling every dt")
    if best is None:
        console.print("no scanned period tracks as well as event triggering")
    else:
        saving = result.reduction_vs_baseline
        verdict = (f"event triggering saves {100 * saving:.2f} % against it" if saving >= 0
                   else f"event triggering uses {-100 * saving:.2f} % more updates than it")
        console.print(f"longest period no worse: {best.period} samples ({best.period * result.dt:.3g} s, "
                      f"N_up {best.n_updates}); {verdict}")
    if result.stopped_by == "max_period":
        console.print(f"the scan stopped at --max-period {max_period}: a longer period may still qualify")


def register(app: typer.Typer) -> None:
    """Add ``sweep`` and ``baseline`` to ``app``."""
    app.command("sweep")(sweep)
    app.command("baseline")(baseline)
