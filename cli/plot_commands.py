"""``ncs plot`` (Fig. 4 of a run or compare directory, Pareto figure of a sweep) and ``ncs plot-fig5``."""

from __future__ import annotations

import dataclasses
import shlex
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import numpy as np
import typer

from ncs.cli.output import console, network_name, print_json
from ncs.cli.scenario_options import (
    DurationOption,
    JsonOption,
    RunArgument,
    ScenarioRecipe,
    SeedOption,
    scenario_recipe,
)
from ncs.cli.values import folder
from ncs.experiments.figure_data import (
    Panel,
    RunData,
    fig4_panels,
    fig5_panels,
    grid_maps,
    pareto_panel,
    update_reduction,
)
from ncs.experiments.plots import draw_grid_maps, draw_panels, parse_formats, save_figure
from ncs.experiments.rundir import (
    COMPARE_SIDES,
    SUMMARY,
    SWEEP_SUMMARY,
    RunDirError,
    check_writable_dir,
    directory_kind,
    load_config_of,
    load_trace_columns,
    read_json,
    resolve_run,
    run_id_of_dir,
    run_ref,
    unfinished_text,
)
from ncs.experiments.sweep import condition_of
from ncs.loop.simulation import simulate

if TYPE_CHECKING:
    from matplotlib.figure import Figure

FormatOption = Annotated[str, typer.Option("--format", metavar="LIST", help="Comma-separated: png, svg.")]
FigOutOption = Annotated[Path | None, typer.Option("--out", metavar="DIR", parser=folder,
                                                   show_default="the run's directory",
                                                   help="Directory for the figure files.")]
TRIGGER_NAMES = {"event": "event-triggered", "time": "time-triggered", "periodic": "periodic",
                 "relative": "relative threshold"}


def run_data(path: Path, name: str | None = None) -> RunData:
    """A run directory's trace and α (from its ``config.toml``)."""
    if not (path / "trace.csv").is_file():
        if (path / "robots" / "r0").is_dir():  # a fleet: each robot is a run of its own
            raise RunDirError(f"RUN: expected a run to plot, got the fleet {run_ref(path)}; plot one robot: "
                              f"ncs plot {run_ref(path)}/robots/rI, I = 0 … {_robots(path) - 1}")
        if (path / SUMMARY).is_file():  # finished, and its trace taken away since: say so, not "unfinished"
            raise RunDirError(f"RUN: expected a run with its trace to plot, got {run_id_of_dir(path)}, whose "
                              f"{SUMMARY} is there but not its trace.csv")
        raise RunDirError(f"RUN: expected a finished run to plot, got {run_id_of_dir(path)}, which has no "
                          f"trace.csv ({unfinished_text(path)})")
    config = load_config_of(path)
    return RunData(name or TRIGGER_NAMES.get(config.trigger.kind, config.trigger.kind), load_trace_columns(path),
                   config.trigger.alpha)


def _robots(fleet: Path) -> int:
    return sum(1 for folder in (fleet / "robots").iterdir() if folder.is_dir() and folder.name[:1] == "r")


def _scenario_of(path: Path) -> str:
    """``50 s, seed 0, lockstep, network ideal``: what a Fig. 4 title says of the run(s) in ``path``."""
    run = path / COMPARE_SIDES[0] if directory_kind(path) == "compare" else path
    config = load_config_of(run)
    summary = read_json(run / SUMMARY) if (run / SUMMARY).is_file() else {}
    fleet = path.parent.parent
    robot = ""
    if not summary and path.parent.name == "robots" and (fleet / SUMMARY).is_file():
        # One robot of a fleet (robots/r2): its fleet's summary says the seed, the clock and the size.
        summary = read_json(fleet / SUMMARY)
        robot = f"robot {path.name} of {summary.get('fleet', {}).get('robots', '?')}, "
    seed = f", seed {summary['seed']}" if "seed" in summary else ""
    clock = f", {summary['clock']}" if "clock" in summary else ""
    return f"{robot}{config.duration:g} s{seed}{clock}, network {network_name(config)}"


def fig4_for(path: Path) -> tuple[list[Panel], str]:
    """Panels and title of Fig. 4 for a run directory, or the overlay of a compare directory's two runs."""
    kind = directory_kind(path)
    if kind == "compare":
        runs = [run_data(path / side, name) for side, name in zip(COMPARE_SIDES, ("event", "time"), strict=True)]
        reduction = update_reduction(runs[0].columns, runs[1].columns)
        title = (f"Fig. 4: event- vs time-triggered ({_scenario_of(path)}): "
                 f"{100 * reduction:.2f} % fewer control updates with event triggering")
        panels = fig4_panels(runs)
        h = panels[-1]
        panels[-1] = dataclasses.replace(h, note=f"{h.note}\nreduction {100 * reduction:.2f} %")
        return panels, title
    if kind == "run":
        run = run_data(path)
        n_up = int(np.count_nonzero(run.columns["transmit"]))
        return fig4_panels([run]), f"Fig. 4: {run.name} ({_scenario_of(path)}): N_up = {n_up}"
    raise RunDirError(f"RUN: expected a run or compare directory, got {path}")


def short_label(point: dict[str, Any], with_trigger: bool = True) -> str:
    """``alpha=0.1 event`` for a point of ``trigger.alpha=0.1``: the last part of each key is enough on a plot.

    ``with_trigger=False`` leaves the trigger out (the figure's colours say it).
    """
    fixed = {"label", "trigger", "n_seeds", "n_updates", "iae_ss", "iac_ss", "pareto"}
    params = [f"{key.rsplit('.', 1)[-1]}={value}" for key, value in point.items() if key not in fixed]
    return " ".join([*params, point["trigger"]] if with_trigger else params)


def sweep_figure_panel(path: Path) -> Panel:
    """The Pareto panel of a finished sweep directory (means over seeds per point)."""
    sweep = read_json(path / SWEEP_SUMMARY)
    points, keys = sweep["points"], [axis["key"] for axis in sweep.get("axes", [])]
    # The trigger is the point's colour, not part of its label; a front is one condition's.
    return pareto_panel([short_label(p, with_trigger=False) for p in points],
                        np.array([p["n_updates"] for p in points], dtype=float),
                        np.array([p["iae_ss"] for p in points], dtype=float), [p["trigger"] for p in points],
                        [condition_of({key: p.get(key) for key in keys}) for p in points])


def sweep_title(sweep: dict[str, Any], path: Path) -> str:
    """``Sweep of trigger.alpha (3 seeds, means, 50 s)``: the duration as the runs' config.toml says."""
    keys = " × ".join(axis["key"] for axis in sweep.get("axes", []))
    seeds = len(sweep.get("seeds", [])) or 1
    runs = sweep.get("runs", [])
    seconds = sweep.get("duration") or (load_config_of(path / runs[0]["run_id"]).duration if runs else None)
    duration = f", {seconds:g} s" if seconds else ""
    return f"Sweep of {keys} ({seeds} seed{'s' if seeds > 1 else ''}, means{duration})"


def plot_directory(path: Path, out: Path, formats: tuple[str, ...]) -> tuple[Figure, list[Path]]:
    """Draw and save the figure a directory calls for; return the (closed) figure and the files."""
    if directory_kind(path) == "sweep":
        if not (path / SWEEP_SUMMARY).is_file():
            raise RunDirError(f"RUN: expected a finished sweep, got {path}, which has no {SWEEP_SUMMARY} "
                              f"(ncs show {shlex.quote(run_ref(path))} says what it holds; ncs sweep --resume "
                              f"{shlex.quote(run_ref(path))} finishes it)")
        sweep = read_json(path / SWEEP_SUMMARY)
        fig = draw_panels([sweep_figure_panel(path)], f"{sweep_title(sweep, path)}: N_up against IAE_ss", ncols=1,
                          panel_size=(7.5, 5.0))
        files = save_figure(fig, out, "pareto", formats)
        if len(sweep["axes"]) == 2:
            # Two swept parameters also read well as heat maps, one per metric and trigger.
            grid = draw_grid_maps(grid_maps(sweep["points"], sweep["axes"]), sweep_title(sweep, path))
            files += save_figure(grid, out, "grid", formats)
        return fig, files
    panels, title = fig4_for(path)
    fig = draw_panels(panels, title)
    return fig, save_figure(fig, out, "fig4", formats)


def plot(
    run: RunArgument,
    out: FigOutOption = None,
    formats: FormatOption = "png,svg",
    as_json: JsonOption = False,
) -> None:
    """Fig. 4 (eight panels) of a run, event vs time overlaid for a compare run, or a sweep's Pareto front."""
    path = resolve_run(run)
    figure_formats = parse_formats(formats)
    check_writable_dir(out or path)
    _, files = plot_directory(path, out or path, figure_formats)
    if as_json:
        print_json({"run": str(run), "files": [str(f) for f in files]})
        return
    for file in files:
        console.print(f"wrote {file}")


def fig5_runs(recipe: ScenarioRecipe, seed: int) -> tuple[list[RunData], float]:
    """Simulate with concurrent learning (cl_smc) and without (smc), event-triggered unless the recipe's
    trigger says otherwise; return both runs and dt."""
    runs = []
    dt = 0.0
    for law, name in (("cl_smc", "with CL"), ("smc", "without CL")):
        config = recipe.build(trigger=recipe.trigger or "event", law=law)
        trace = simulate(config, seed).trace
        columns = {"t": trace.t, "rho": trace.rho, "v": trace.u[:, 0], "omega": trace.u[:, 1],
                   "transmit": trace.transmit}
        runs.append(RunData(name, columns, config.trigger.alpha))
        dt = config.dt
    return runs, dt


@scenario_recipe("trigger", "allow_violations")
def plot_fig5(
    seed: SeedOption = 0,
    duration: DurationOption = None,
    out: Annotated[Path, typer.Option("--out", metavar="DIR", parser=folder,
                                      help="Directory for fig5.png / fig5.svg.")]
    = Path("."),
    formats: FormatOption = "png,svg",
    *,
    recipe: ScenarioRecipe,
    as_json: JsonOption = False,
) -> None:
    """Fig. 5: ϱ̂ with and without concurrent learning, and the amplitude spectra of v and ω."""
    figure_formats = parse_formats(formats)
    check_writable_dir(out)
    runs, dt = fig5_runs(recipe._replace(duration=duration), seed)
    fig = draw_panels(fig5_panels(runs, dt), f"Fig. 5: concurrent learning against plain gradient (seed {seed})",
                      ncols=1, panel_size=(8.0, 2.8))
    files = save_figure(fig, out, "fig5", figure_formats)
    if as_json:
        print_json({"files": [str(f) for f in files], "seed": seed,
                     "final_rho": {r.name: float(r.columns["rho"][-1]) for r in runs}})
        return
    for file in files:
        console.print(f"wrote {file}")


def register(app: typer.Typer) -> None:
    """Add ``plot`` and ``plot-fig5`` to ``app``."""
    app.command("plot")(plot)
    app.command("plot-fig5")(plot_fig5)
