"""The ``ncs`` Typer application."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from ncs.cli import config_commands, inspect_commands, plot_commands, sweep_commands
from ncs.cli.fleet_output import simulate_fleet_command
from ncs.cli.inspect_commands import summary_rows
from ncs.cli.output import console, print_json
from ncs.cli.progress import loop_progress, simulation_progress
from ncs.cli.scenario_options import FLAGS, NETWORK_FLAGS, JsonOption, SeedOption, scenario_options
from ncs.cli.zenoh_options import (
    ClockOption,
    CpusOption,
    PinLoopOption,
    RunIdOption,
    check_clock,
    pin_cpus,
    zenoh_command,
)
from ncs.config.scenario import ScenarioConfig
from ncs.core.errors import TestbedError
from ncs.experiments.records import format_cell
from ncs.experiments.rundir import simulate_to_dir
from ncs.experiments.table import LAW_LABELS, PAPER_TABLE_I, TABLE_METRICS, improvement_verdicts, table_one
from ncs.experiments.table_export import write_table_files
from ncs.loop.summary import SCHEMA_VERSION, CompareSummary, now
from ncs.loop.tracefile import read_fates, write_json_atomic
from ncs.runtime.controller import run_controller
from ncs.runtime.monitor import run_monitor
from ncs.runtime.plant import run_plant
from ncs.runtime.relay import describe_links, run_relay
from ncs.runtime.session import ZenohOptions
from ncs.runtime.supervisor import RunRequest, run_distributed

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="Networked-control testbed over Eclipse Zenoh.")


@app.command()
@scenario_options(*FLAGS, *NETWORK_FLAGS)
def simulate(
    scenario: ScenarioConfig,
    seed: SeedOption = 0,
    as_json: JsonOption = False,
    out: Annotated[Path | None, typer.Option(
        "--out", help="Write a run directory (config.toml, trace.csv, summary.json).")] = None,
    robots: Annotated[int | None, typer.Option(
        "--robots", help="Run a fleet of N robots over one network (overrides fleet.robots; 1 is the single "
                         "robot's run).")] = None,
) -> None:
    """Run the closed loop in one process over the in-memory network (the reference run)."""
    if robots is not None:
        scenario = scenario.replace(fleet=scenario.fleet.replace(robots=robots))
    if scenario.fleet.robots > 1:
        simulate_fleet_command(scenario, seed, as_json, out)
        return
    with simulation_progress(scenario, console, enabled=not as_json) as progress:
        _, payload = simulate_to_dir(scenario, seed, out, progress)
    if out is not None:
        payload["out"] = str(out)
    if as_json:
        print_json(payload)
        return
    table = Table(title=f"ncs simulate ({scenario.controller.law}, {scenario.trigger.kind} trigger, seed {seed})")
    table.add_column("metric")
    table.add_column("value", justify="right")
    for key, value in summary_rows(payload).items():
        table.add_row(key, format_cell(value))
    console.print(table)
    links = Table(title="Links (in-process network emulator)")
    for col in ("direction", "sent", "delivered", "dropped", "duplicated", "bytes"):
        links.add_column(col, justify="left" if col == "direction" else "right")
    for direction, sides in payload["links"].items():
        c = sides["emulator"]
        links.add_row(direction, *(str(c[k]) for k in ("sent", "delivered", "dropped", "duplicated", "bytes")))
    console.print(links)


@app.command("table")
@scenario_options("duration", "allow_violations")
def table_command(
    scenario: ScenarioConfig,
    seeds: Annotated[int, typer.Option("--seeds", help="Number of disturbance seeds (0 … N−1).")] = 10,
    as_json: JsonOption = False,
    out: Annotated[Path | None, typer.Option(
        "--out", help="Also write table.csv, table.md and table_runs.csv (per seed) here.")] = None,
) -> None:
    """Reproduce Table I in simulation: N_up, IAE_ss, IAC_ss with and without concurrent learning."""
    # Table I is the paper's event-triggered loop, whatever the file says.
    scenario = scenario.replace(trigger=scenario.trigger.replace(kind="event"))
    rows = table_one(scenario, list(range(seeds)))
    verdicts = improvement_verdicts(rows)
    if out is not None:
        write_table_files(out, rows)
    if as_json:
        print_json({
            "seeds": seeds,
            "rows": {row.law: {m: {"mean": row.mean(m), "std": row.std(m), "paper": PAPER_TABLE_I[row.law][m]}
                               for m in TABLE_METRICS} for row in rows},
            "concurrent_learning_improves": verdicts,
        })
        return
    table = Table(title=f"Table I in simulation ({seeds} seeds, {scenario.duration:g} s, mean ± std; "
                        "the paper's 50-s hardware value in brackets)")
    table.add_column("RBFNN weight update")
    for name in ("N_up", "IAE_ss", "IAC_ss"):
        table.add_column(name, justify="right")
    for row in rows:
        cells = [f"{row.mean(m):.4g} ± {row.std(m):.2g} [{PAPER_TABLE_I[row.law][m]}]" for m in TABLE_METRICS]
        table.add_row(LAW_LABELS[row.law], *cells)
    console.print(table)
    for metric, better in verdicts.items():
        console.print(f"concurrent learning {'lowers' if better else 'does not lower'} {metric}")


# -- processes ------------------------------------------------------------------------------
OutOption = Annotated[Path, typer.Option("--out", help="Directory for traces and logs.")]
RunOutOption = Annotated[Path | None, typer.Option("--out", help="Results directory.")]


def _process(cpus: str | None, clock: str, out: Path, as_json: bool, serve: Callable[[], dict]) -> None:
    """Pin the process, make its folder, serve, and print its report with --json."""
    pin_cpus(cpus, lockstep=clock == "lockstep")
    out.mkdir(parents=True, exist_ok=True)
    report = serve()
    if as_json:
        print_json(report)


@app.command()
@zenoh_command
@scenario_options()
def plant(
    scenario: ScenarioConfig,
    zenoh: ZenohOptions,
    run_id: RunIdOption,
    seed: SeedOption = 0,
    clock: ClockOption = "lockstep",
    out: OutOption = Path("."),
    cpus: CpusOption = None,
    as_json: JsonOption = False,
) -> None:
    """Run the plant process (robot and sensor side) of run RUN_ID."""
    _process(cpus, clock, out, as_json, lambda: run_plant(scenario, seed, run_id, zenoh, out, check_clock(clock)))


@app.command()
@zenoh_command
@scenario_options()
def controller(
    scenario: ScenarioConfig,
    zenoh: ZenohOptions,
    run_id: RunIdOption,
    clock: ClockOption = "lockstep",
    out: OutOption = Path("."),
    cpus: CpusOption = None,
    as_json: JsonOption = False,
) -> None:
    """Run the controller process of run RUN_ID."""
    _process(cpus, clock, out, as_json, lambda: run_controller(scenario, run_id, zenoh, out, check_clock(clock)))


@app.command()
@zenoh_command
@scenario_options(*NETWORK_FLAGS)
def relay(
    scenario: ScenarioConfig,
    zenoh: ZenohOptions,
    run_id: Annotated[str | None, typer.Option("--run-id", help="The run's id (its key prefix ncs/<id>/).")] = None,
    seed: SeedOption = 0,
    clock: ClockOption = "lockstep",
    describe: Annotated[bool, typer.Option("--describe", help="Print the effective model of every link and exit.")]
    = False,
    record_fates: Annotated[Path | None, typer.Option("--record-fates", help="Write every message's fate here (JSON).")]
    = None,
    replay_fates: Annotated[Path | None, typer.Option(
        "--replay-fates", help="Replay a fate log written by --record-fates instead of drawing fates.")] = None,
    out: OutOption = Path("."),
    as_json: JsonOption = False,
    cpus: CpusOption = None,
) -> None:
    """Run the relay (network emulator) of run RUN_ID, or --describe its links."""
    pin_cpus(cpus, lockstep=clock == "lockstep")
    if describe:
        models = describe_links(scenario, seed)
        if as_json:
            print_json({"profile": scenario.network.profile, "links": models})
            return
        table = Table(title=f"Links (network profile {scenario.network.profile or 'custom'}, seed {seed})")
        table.add_column("link")
        table.add_column("effective model")
        for direction, text in models.items():
            table.add_row(f"r0/{direction}", text)
        console.print(table)
        return
    if run_id is None:
        raise typer.BadParameter("expected --run-id (or --describe)", param_hint="--run-id")
    replay = None
    if replay_fates is not None:
        replay = read_fates(replay_fates)
    out.mkdir(parents=True, exist_ok=True)

    def save(report: dict, fates: dict) -> None:
        if record_fates is not None:
            write_json_atomic(record_fates, {"seed": seed, "links": report["models"], **fates})
        write_json_atomic(out / "relay_report.json", report)

    report, _ = run_relay(run_id, zenoh, check_clock(clock), scenario, seed, replay=replay, save=save)
    if as_json:
        print_json(report)


@app.command()
@zenoh_command
def monitor(
    zenoh: ZenohOptions,
    run_id: RunIdOption,
    out: OutOption = Path("."),
    cpus: CpusOption = None,
    as_json: JsonOption = False,
) -> None:
    """Run the passive monitor of run RUN_ID: count data-plane messages and bytes per key."""
    pin_cpus(cpus)
    out.mkdir(parents=True, exist_ok=True)
    report = run_monitor(run_id, zenoh,
                         save=lambda report: write_json_atomic(out / "monitor_report.json", report))
    if as_json:
        print_json(report)


def _run_once(scenario: ScenarioConfig, seed: int, clock: str, out: Path, zopts: ZenohOptions, quiet: bool,
              replay_fates: Path | None = None, pin_loop: bool | None = None) -> dict:
    request = RunRequest(scenario, seed, check_clock(clock), out, zopts, replay_fates=replay_fates,
                         pin_loop=pin_loop)
    if quiet or not console.is_terminal:
        return run_distributed(request)
    with loop_progress(f"{scenario.trigger.kind} / {clock}", scenario.n_samples, console) as bar:

        def progress(report: dict) -> None:
            k, sent = report.get("k", 0), report.get("sent", 0)
            # Measurements sent and commands come back, as the plant sees them on the wire.
            bar(k, k * scenario.dt, sent, sent + report.get("received", 0))

        return run_distributed(request, progress)


def _default_out(kind: str) -> Path:
    return Path("runs") / f"{time.strftime('%Y%m%d-%H%M%S')}-{kind}"


def _links_table(title: str, runs: dict[str, dict]) -> Table:
    table = Table(title=title, caption="monitor: dropped = sent − delivered, so it includes messages still "
                                       "in flight at the end (the relay's in_flight)")
    for col in ("run", "direction", "counter", "sent", "delivered", "dropped", "bytes"):
        table.add_column(col, justify="right" if col in ("sent", "delivered", "dropped", "bytes") else "left")
    for name, summary in runs.items():
        for direction, sides in summary["links"].items():
            for who in ("relay", "monitor"):
                c = sides[who]
                table.add_row(name, direction, who, str(c["sent"]), str(c["delivered"]), str(c["dropped"]),
                              str(c["bytes"]))
    return table


@app.command()
@zenoh_command
@scenario_options(*FLAGS, *NETWORK_FLAGS)
def run(
    scenario: ScenarioConfig,
    zenoh: ZenohOptions,
    seed: SeedOption = 0,
    clock: ClockOption = "lockstep",
    out: RunOutOption = None,
    pin_loop: PinLoopOption = None,
    replay_fates: Annotated[Path | None, typer.Option(
        "--replay-fates", help="Replay a fates.json of an earlier run instead of drawing fates.")] = None,
    as_json: JsonOption = False,
) -> None:
    """Run plant, controller, relay and monitor as separate processes over Zenoh."""
    if replay_fates is not None:
        read_fates(replay_fates)  # refuse a bad log before any process starts
    out = out or _default_out(scenario.trigger.kind)
    summary = _run_once(scenario, seed, clock, out, zenoh, as_json, replay_fates, pin_loop)
    payload = {**summary, "out": str(out)}
    if as_json:
        print_json(payload)
        return
    console.print(_links_table(f"ncs run: {summary['run_id']} ({clock})", {scenario.trigger.kind: summary}))
    console.print(f"N_up {summary['n_updates']} of {summary['n_samples']}, IAE_ss {summary['iae_ss']:.4g}, "
                  f"IAC_ss {summary['iac_ss']:.4g}, wall {summary['wall_s']:.2f} s; results in {out}")


@app.command()
@zenoh_command
@scenario_options("law", "duration", "allow_violations", *NETWORK_FLAGS)
def compare(
    scenario: ScenarioConfig,
    zenoh: ZenohOptions,
    seed: SeedOption = 0,
    clock: ClockOption = "lockstep",
    out: RunOutOption = None,
    pin_loop: PinLoopOption = None,
    as_json: JsonOption = False,
) -> None:
    """Event- vs time-triggered, back to back, same seed and network: messages counted on the wire."""
    out = out or _default_out("compare")
    runs = {}
    for kind in ("event", "time"):
        side = scenario.replace(trigger=scenario.trigger.replace(kind=kind))
        runs[kind] = _run_once(side, seed, clock, out / kind, zenoh, as_json, pin_loop=pin_loop)
    sent = {k: runs[k]["messages"]["total"] for k in runs}
    reduction = 1.0 - sent["event"] / sent["time"] if sent["time"] else None
    sides = {k: {**runs[k], "out": str(out / k)} for k in runs}
    payload = CompareSummary(schema_version=SCHEMA_VERSION, kind="compare", created=now(), reduction=reduction,
                             **sides, out=str(out)).model_dump(mode="json")
    write_json_atomic(out / "compare.json", payload)
    if as_json:
        print_json(payload)
        return
    console.print(_links_table("Messages on the wire (relay's and monitor's counts)", runs))
    table = Table(title=f"Event- vs time-triggered ({clock}, seed {seed})")
    for col in ("trigger", "N_up", "messages", "IAE_ss", "IAC_ss", "wall s"):
        table.add_column(col, justify="right")
    for kind, summary in runs.items():
        table.add_row(kind, str(summary["n_updates"]), str(sent[kind]), f"{summary['iae_ss']:.4g}",
                      f"{summary['iac_ss']:.4g}", f"{summary['wall_s']:.2f}")
    console.print(table)
    if reduction is None:
        console.print(f"The time-triggered run sent no message: no reduction to report. Results in {out}")
        return
    console.print(f"[bold]Event-triggered puts {100 * reduction:.2f} % fewer messages on the wire[/] "
                  f"(the paper: 94.54 %). Results in {out}")


# Results, figures, experiments and the configuration: their commands live in their own modules
# (registered last, for --help's order).
for _module in (inspect_commands, plot_commands, sweep_commands, config_commands):
    _module.register(app)


def main() -> None:
    """Console entry point: report testbed errors as one line and a non-zero exit."""
    try:
        app()
    except TestbedError as exc:
        # The message is data, not markup: "[abc]" in it must print as typed.
        Console(stderr=True, soft_wrap=True).print(f"[bold red]error:[/] {escape(str(exc))}")
        sys.exit(2)


if __name__ == "__main__":
    main()
