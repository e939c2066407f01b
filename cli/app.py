"""The ``ncs`` Typer application."""

from __future__ import annotations

import sys

if __name__ == "__main__":  # python -m ncs.cli.app run …: BLAS on one thread, so that this can fork
    from ncs.cli.launching import prepare_children

    prepare_children(sys.argv[1:])

import functools
from collections.abc import Callable
from importlib.metadata import version as package_version
from pathlib import Path
from typing import Annotated, Any, NamedTuple

import typer
import typer.main
from rich.markup import escape
from rich.table import Table

from ncs.cli import (
    config_commands,
    fleet_commands,
    inspect_commands,
    plot_commands,
    process_commands,
    secure_commands,
    sweep_commands,
    values,
)
from ncs.cli.errors import OneLineErrors, error_line, print_error
from ncs.cli.fleet_output import print_fleet_run, simulate_fleet_command, simulated_payload
from ncs.cli.inspect_commands import summary_rows
from ncs.cli.output import (
    METRIC_UNITS_NOTE,
    UNITS,
    add_columns,
    console,
    header,
    network_name,
    new_table,
    notes,
    print_json,
    scenario_heading,
    warn_if_behind,
)
from ncs.cli.process_commands import NO_FAULTS, fault_options
from ncs.cli.progress import loop_progress
from ncs.cli.scenario_options import FLAGS, NETWORK_FLAGS, JsonOption, SeedOption, scenario_options, takes_options
from ncs.cli.values import folder, input_file, integer, path_argument
from ncs.cli.zenoh_options import (
    ClockOption,
    NoPinLoopOption,
    PinLoopOption,
    RunIdOption,
    pin_loop_choice,
    zenoh_command,
)
from ncs.config.scenario import ScenarioConfig
from ncs.experiments.fleet_run import FleetOrchestrator, fleet_request_ok, run_attached_fleet
from ncs.experiments.records import format_cell
from ncs.experiments.rundir import (
    RUNS_ROOT,
    STATUS,
    SUMMARY,
    RunDirError,
    check_writable_dir,
    kept_only_if_started,
    new_run_dir,
    prepare_run_dir,
    recording_status,
    run_id_of_dir,
    run_ref,
    simulate_to_dir,
)
from ncs.experiments.sweep import MAX_SEEDS
from ncs.experiments.table import (
    LAW_LABELS,
    PAPER_TABLE_I,
    TABLE_LAWS,
    TABLE_METRICS,
    check_table_law,
    improvement_verdicts,
    paired_differences,
    table_one,
)
from ncs.experiments.table_export import write_table_files
from ncs.loop.summary import SCHEMA_VERSION, CompareSummary, now
from ncs.loop.tracefile import read_fates, write_json_atomic
from ncs.network.auth import RunSecret
from ncs.network.keys import ROLES
from ncs.runtime.attach import ATTACH_READY_TIMEOUT_S, run_attached
from ncs.runtime.fleet import robot_groups
from ncs.runtime.plant import FaultPolicy
from ncs.runtime.session import ZenohOptions
from ncs.runtime.supervisor import RunRequest, run_distributed

#: The distribution that installs the ncs command (pyproject.toml).
DISTRIBUTION = "zenoh-ncs-testbed"

app = typer.Typer(cls=OneLineErrors, no_args_is_help=True, rich_markup_mode="rich",
                  help="Networked-control testbed over Eclipse Zenoh. Errors end as one line; --debug "
                       "(anywhere) or NCS_DEBUG=1 shows the traceback.")


def _version(value: bool) -> None:
    if value:
        typer.echo(f"ncs {package_version(DISTRIBUTION)}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[bool, typer.Option("--version", callback=_version, is_eager=True,
                                          help="Print the version and exit.")] = False,
    debug: Annotated[bool, typer.Option("--debug", help="Show the traceback of an error (also NCS_DEBUG=1; "
                                                         "accepted anywhere on the line).")] = False,
) -> None:
    """Networked-control testbed over Eclipse Zenoh."""


ForceOption = Annotated[bool, typer.Option(
    "--force", help="Replace the run already in --out (its files are removed first).")]
PerProcessOption = Annotated[int | None, typer.Option(
    "--robots-per-process", metavar="K", parser=integer(1), show_default="about one worker per core on each side",
    help="A fleet: robots whose plants (and whose controllers) share one worker process; 1: a process per robot.")]


class RunChoices(NamedTuple):
    """How ``ncs run`` and ``ncs compare`` run their scenario: the options both take."""

    seed: int
    clock: str
    pin_loop: bool | None  # None: by the clock (see pin_loop_choice)
    per_process: int | None  # a fleet's robots per worker; None: the orchestrator's default


def _run_choices(seed: int = 0, clock: str = "lockstep", pin_loop: bool = False, no_pin_loop: bool = False,
                 per_process: int | None = None) -> RunChoices:
    return RunChoices(seed, clock, pin_loop_choice(pin_loop, no_pin_loop), per_process)


RUN_CHOICE_OPTIONS = {"seed": (SeedOption, 0), "clock": (ClockOption, "lockstep"), "pin_loop": (PinLoopOption, False),
                      "no_pin_loop": (NoPinLoopOption, False), "per_process": (PerProcessOption, None)}
#: A command taking ``choices: RunChoices`` gets --seed, --clock, --pin-loop, --no-pin-loop and
#: --robots-per-process there.
run_choice_options = takes_options(RUN_CHOICE_OPTIONS, _run_choices, "choices", tuple(RUN_CHOICE_OPTIONS),
                                   in_place=True)


def wire_messages(summary: dict) -> int:
    """Messages the monitor counted on a run's tx keys, both directions (every robot's, for a fleet)."""
    if summary["kind"] == "fleet":
        return sum(r["monitor"][d]["sent"] for r in summary["robots"] for d in ("uplink", "downlink"))
    return summary["messages"]["total"]


@app.command()
@scenario_options(*FLAGS, *NETWORK_FLAGS, "robots")
def simulate(
    scenario: ScenarioConfig,
    seed: SeedOption = 0,
    as_json: JsonOption = False,
    out: Annotated[Path | None, typer.Option(
        "--out", metavar="DIR", parser=folder, show_default="none: no files",
        help="Write a run directory (config.toml, trace.csv, summary.json, status.json).")] = None,
    force: ForceOption = False,
) -> None:
    """Run the closed loop in one process over the in-memory network (the reference run)."""
    if out is not None:
        prepare_run_dir(out, force)
    if scenario.fleet.robots > 1:
        simulate_fleet_command(scenario, seed, as_json, out)
        return
    payload = simulated_payload(simulate_to_dir, scenario, seed, out, as_json)
    if payload is None:
        return
    table = new_table(f"ncs simulate: {scenario_heading(scenario, seed, 'in-process')}", METRIC_UNITS_NOTE)
    add_columns(table, ["field", "unit", "value"], {"value"})
    for key, value in summary_rows(payload).items():
        table.add_row(key, UNITS.get(key, ""), format_cell(value))
    console.print(table)
    links = new_table("Links (in-process network emulator)", "bytes: frame sizes offered to the link")
    add_columns(links, ["direction", "sent", "delivered", "dropped", "duplicated", "bytes [B]"],
                {"sent", "delivered", "dropped", "duplicated", "bytes [B]"})
    for direction, sides in payload["links"].items():
        c = sides["emulator"]
        links.add_row(direction, *(str(c[k]) for k in ("sent", "delivered", "dropped", "duplicated", "bytes")))
    console.print(links)
    if out is not None:
        console.print(f"run {run_id_of_dir(out)} in {out}")


@app.command("table")
@scenario_options("duration", "allow_violations")
def table_command(
    scenario: ScenarioConfig,
    seeds: Annotated[int, typer.Option("--seeds", metavar="N", parser=integer(1, maximum=MAX_SEEDS),
                                       help="Number of disturbance seeds (0 … N−1), at least 1.")] = 10,
    as_json: JsonOption = False,
    out: Annotated[Path | None, typer.Option(
        "--out", metavar="DIR", parser=folder, show_default="none: no files",
        help="Also write table.csv, table.md and table_runs.csv (per seed) here.")] = None,
) -> None:
    """Reproduce Table I in simulation: N_up, IAE_ss, IAC_ss with and without concurrent learning."""
    check_table_law(scenario)
    if out is not None:
        check_writable_dir(out)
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
            "difference_with_minus_without": {m: d._asdict() for m, d in paired_differences(rows).items()},
        })
        return
    spread = "mean ± sample std" if seeds > 1 else "one seed, no spread"
    # Its rows are both laws, whatever the scenario's own (it said "kanayama" over smc and cl_smc figures).
    heading = scenario_heading(scenario, 0, "in-process", law=" and ".join(TABLE_LAWS))
    table = new_table(f"Table I in simulation: {heading} "
                      f"(seeds 0–{seeds - 1}), {spread}; the paper's 50-s hardware value in brackets",
                      METRIC_UNITS_NOTE)
    add_columns(table, ["RBFNN weight update", "N_up", header("IAE_ss", UNITS["iae_ss"]),
                        header("IAC_ss", UNITS["iac_ss"])], {"N_up", "IAE_ss [‖e‖·s]", "IAC_ss [‖u‖·s]"})
    for row in rows:
        cells = [f"{row.mean(m):.4g}" + (f" ± {row.std(m):.2g}" if seeds > 1 else "")
                 + f" [{PAPER_TABLE_I[row.law][m]}]" for m in TABLE_METRICS]
        table.add_row(LAW_LABELS[row.law], *cells)
    console.print(table)
    names = {"n_updates": "N_up", "iae_ss": "IAE_ss", "iac_ss": "IAC_ss"}
    differences = paired_differences(rows)
    for metric, better in verdicts.items():
        d = differences[metric]
        spread = f" ± {d.std:.2g}" if d.seeds > 1 else ""
        console.print(f"concurrent learning {'lowers' if better else 'does not lower'} {names.get(metric, metric)}: "
                      f"with − without {d.mean:+.4g}{spread} (paired over seeds; lower in {d.lower} of {d.seeds})")


@app.command()
def keygen(
    path: Annotated[Path, typer.Argument(metavar="FILE", parser=path_argument("FILE", "a file's path"),
                                         help="Where to write the key (a new file, mode 600).")],
    as_json: JsonOption = False,
) -> None:
    """Make a run key for processes started by hand (pass it to each with --key-file FILE)."""
    try:
        RunSecret.generate().save(path)
    except FileExistsError:
        raise typer.BadParameter(f"expected a new file, got an existing '{path}'", param_hint="FILE") from None
    except OSError as exc:
        raise typer.BadParameter(f"expected a new file in a folder that can be written, got '{path}' "
                                 f"({exc.strerror or exc})", param_hint="FILE") from None
    if as_json:
        print_json({"key_file": str(path.resolve()), "mode": f"{path.stat().st_mode & 0o777:o}"})
        return
    console.print(f"wrote a run key to {escape(str(path))} (mode 600); copy it to each host over a secure channel")


process_commands.register(app)


def _run_timeout(scenario: ScenarioConfig, clock: str) -> float:
    """How long the plant may take: the duration in realtime, a few ms per sample in lockstep, and a margin."""
    return 60.0 + (1.5 * scenario.duration if clock == "realtime" else 0.005 * scenario.n_samples)


def check_per_process(scenario: ScenarioConfig, per_process: int | None) -> None:
    """Refuse a --robots-per-process that does not fit the fleet, before anything is written."""
    if per_process is not None:  # a single robot takes 1 (it is a fleet of one), nothing more
        robot_groups(scenario.fleet.robots, per_process)


def _run_once(scenario: ScenarioConfig, choices: RunChoices, out: Path, zopts: ZenohOptions, quiet: bool,
              replay_fates: Path | None = None, faults: FaultPolicy | None = None) -> dict:
    seed, clock = choices.seed, choices.clock
    fleet = scenario.fleet.robots > 1
    if fleet:
        fleet_request_ok(scenario, clock, replay_fates)
    timeout = _run_timeout(scenario, clock) * (scenario.fleet.robots if fleet else 1)
    request = RunRequest(scenario, seed, clock, out, zopts, replay_fates=replay_fates, pin_loop=choices.pin_loop,
                         timeout_s=timeout, run_id=run_id_of_dir(out), faults=faults)
    if fleet:
        with recording_status(out, kind="fleet", clock=clock, seed=seed):
            return run_distributed(request, orchestrator=FleetOrchestrator(request, choices.per_process))
    with recording_status(out, kind="run", clock=clock, seed=seed):
        return _with_progress(request, quiet, f"{scenario.trigger.kind} / {clock}",
                              lambda progress: run_distributed(request, progress))


def _with_progress(request: RunRequest, quiet: bool, label: str,
                   run: Callable[[Callable[[dict], None] | None], dict]) -> dict:
    scenario = request.config
    if quiet or not console.is_terminal:
        return run(None)
    with loop_progress(label, scenario.n_samples, console) as bar:

        def progress(report: dict) -> None:
            k, sent = report.get("k", 0), report.get("sent", 0)
            # Measurements sent and commands come back, as the plant sees them on the wire.
            bar(k, k * scenario.dt, sent, sent + report.get("received", 0))

        return run(progress)


def _links_table(title: str, runs: dict[str, dict]) -> Table:
    table = new_table(title, "monitor: dropped = sent − delivered, so it includes messages still in flight at "
                             "the end (the relay's in_flight); bytes: frame sizes on the tx key")
    numeric = {"sent", "delivered", "dropped", "bytes [B]"}
    add_columns(table, ["run", "direction", "counted by", "sent", "delivered", "dropped", "bytes [B]"], numeric)
    for name, summary in runs.items():
        for direction, sides in summary["links"].items():
            for who in ("relay", "monitor"):
                c = sides[who]
                table.add_row(name, direction, who, str(c["sent"]), str(c["delivered"]), str(c["dropped"]),
                              str(c["bytes"]))
    return table


def _timing_table(runs: dict[str, dict]) -> Table | None:
    """Tick lateness (realtime) and measurement-to-command latency, per run, in ms."""
    rows = []
    for name, summary in runs.items():
        for label, key in (("tick lateness", "tick_lateness_ms"), ("measurement → command latency", "latency_ms")):
            stats = summary.get(key)
            if stats and stats.get("n"):
                rows.append((name, label, stats))
    if not rows:
        return None
    notes = []
    if any(label == "tick lateness" for _, label, _ in rows):  # realtime only
        notes.append("tick lateness: how late each sample's deadline t0 + k·dt was met")
    if any(runs[name].get("clock") == "lockstep" for name, _, _ in rows):
        notes.append("lockstep latency: the wall-clock time a measurement's command took through the relay and "
                     "the controller, the testbed's own cost per update (the loop's simulated delays are the link "
                     "model's, not these)")
    table = new_table("Timing (wall clock, at the plant)", "; ".join(notes) or None)
    add_columns(table, ["run", "what", "n", "p50 [ms]", "p99 [ms]", "max [ms]"], {"n", "p50 [ms]", "p99 [ms]",
                                                                                 "max [ms]"})
    for name, label, stats in rows:
        table.add_row(name, label, str(stats["n"]), *(format_cell(stats.get(k)) for k in ("p50", "p99", "max")))
    return table


def _run_line(summary: dict) -> str:
    return (f"N_up {summary['n_updates']} of {summary['n_samples']} samples, "
            f"IAE_ss {summary['iae_ss']:.4g} ‖e‖·s, IAC_ss {summary['iac_ss']:.4g} ‖u‖·s, "
            f"wall {summary['wall_s']:.2f} s")


def _print_run(summary: dict, scenario: ScenarioConfig, seed: int, clock: str, out: Path,
               command: str = "ncs run") -> None:
    run_id = run_id_of_dir(out)
    replayed = summary.get("replayed_fates")  # the log's fates, not the network the scenario names
    heading = scenario_heading(scenario, seed, clock,
                               network=f"fates replayed from {Path(replayed).name}" if replayed else None)
    console.print(_links_table(f"{command} {run_id}: {heading}",
                               {scenario.trigger.kind: summary}))
    timing = _timing_table({scenario.trigger.kind: summary})
    if timing is not None:
        console.print(timing)
    console.print(f"{_run_line(summary)}; run {run_id} in {out} (ncs show {run_ref(out)})", soft_wrap=True)


RunOutOption = Annotated[Path | None, typer.Option(
    "--out", metavar="DIR", parser=folder, show_default="a new folder in runs/ named by date, time and trigger",
    help="Results directory; its path under runs/ is the run's id.")]


@app.command()
@zenoh_command
@scenario_options(*FLAGS, *NETWORK_FLAGS, "robots")
@run_choice_options
@fault_options
def run(
    scenario: ScenarioConfig,
    zenoh: ZenohOptions,
    choices: RunChoices,
    out: RunOutOption = None,
    force: ForceOption = False,
    replay_fates: Annotated[Path | None, typer.Option(
        "--replay-fates", metavar="FILE", show_default="none", parser=input_file,
        help="Replay a fates.json of an earlier run instead of drawing fates.")] = None,
    faults: FaultPolicy = NO_FAULTS,
    as_json: JsonOption = False,
) -> None:
    """Run plant, controller, relay and monitor as separate processes over Zenoh (a fleet: worker processes)."""
    if replay_fates is not None:
        read_fates(replay_fates, choices.seed)  # refuse a bad log before any process starts
    zenoh.check(ROLES)
    check_per_process(scenario, choices.per_process)
    out = out or new_run_dir(scenario.trigger.kind)
    prepare_run_dir(out, force)
    summary = _run_once(scenario, choices, out, zenoh, as_json, replay_fates,
                        faults=faults if faults != NO_FAULTS else None)
    payload = {**summary, "out": str(out)}
    if as_json:
        print_json(payload)
    elif summary["kind"] == "fleet":
        print_fleet_run(payload, f"ncs run {run_id_of_dir(out)}", network_name(scenario))
    else:
        _print_run(summary, scenario, choices.seed, choices.clock, out)
    warn_if_behind(summary)


START_HELP = (
    "Start, stop and collect run ID, whose plant, controller, relay and monitor were started by hand.\n\n"
    "Give it the same --config, --seed and --clock as the processes, and an endpoint to reach them (--connect to "
    "the relay's --listen). It waits for all four (saying which it misses), sends start, waits for the plant, "
    "sends stop, collects every report and writes a complete run directory that ncs show and ncs plot read.\n\n"
    "A fleet (--robots N, or fleet.robots in --config): its relay, monitor and workers (ncs fleet-relay, "
    "fleet-monitor, fleet-plant, fleet-controller) were started by hand, each with --serve-files or with this "
    "--out; give it the relay's --robots-per-process.")
StartPerProcessOption = Annotated[int, typer.Option(
    "--robots-per-process", metavar="K", parser=integer(1),
    help="A fleet: the robots per worker, as given to ncs fleet-relay (its default is 1 too).")]


@app.command(help=START_HELP)
@zenoh_command
@scenario_options(*FLAGS, *NETWORK_FLAGS, "robots")
def start(
    scenario: ScenarioConfig,
    zenoh: ZenohOptions,
    run_id: RunIdOption,
    seed: SeedOption = 0,
    clock: ClockOption = "lockstep",
    out: Annotated[Path | None, typer.Option(
        "--out", metavar="DIR", parser=folder, show_default="runs/<ID>",
        help="The run directory; the hand-started plant and controller write into it too unless they run "
             "elsewhere with --serve-files.")] = None,
    force: Annotated[bool, typer.Option(
        "--force", help="Collect into a run directory that holds a collected run already (replacing it).")]
    = False,
    wait: Annotated[float, typer.Option(
        "--wait", metavar="SECONDS", parser=values.wait_seconds,
        help="How long to wait for the processes (the four, or a fleet's) to be ready.")] = ATTACH_READY_TIMEOUT_S,
    per_process: StartPerProcessOption = 1,
    as_json: JsonOption = False,
) -> None:
    """Start, stop and collect a run of hand-started processes (see START_HELP)."""
    if not (zenoh.connect or zenoh.listen or zenoh.config_file):
        raise typer.BadParameter("expected an endpoint to reach the processes, e.g. --connect tcp/HOST:7447 "
                                 "(the relay's --listen), got none", param_hint="--connect")
    out = out or RUNS_ROOT / run_id
    check_writable_dir(out)
    if ((out / SUMMARY).exists() or (out / STATUS).exists()) and not force:
        # With --force, ncs start sets them aside, and puts them back if the run never starts.
        raise RunDirError(f"--out: expected a run directory not collected yet, got {str(out)!r}, which holds "
                          f"the run {run_id_of_dir(out)!r} already (--force replaces its summary)")
    fleet = scenario.fleet.robots > 1
    check_per_process(scenario, per_process)  # before status.json: a refusal left a "failed" run here
    if fleet:
        fleet_request_ok(scenario, clock)
    # Before anything is written: a bad key file or Zenoh configuration would leave a failed run here,
    # which the corrected command would then refuse to collect into. (The processes need the run's key
    # file: a key of ncs start's own, as ncs run makes, would never let them in.)
    zenoh.secret()
    zenoh.build("orchestrator")
    timeout = _run_timeout(scenario, clock) * scenario.fleet.robots + wait
    request = RunRequest(scenario, seed, clock, out, zenoh, timeout_s=timeout, run_id=run_id_of_dir(out),
                         ready_timeout_s=wait)
    if fleet:
        with kept_only_if_started(out, run_id), recording_status(out, kind="fleet", clock=clock, seed=seed):
            summary = run_attached_fleet(request, run_id, per_process,
                                         say=lambda text: notes.print(text, style="dim"))
        payload = {**summary, "out": str(out)}
        if as_json:
            print_json(payload)
        else:
            print_fleet_run(payload, f"ncs start {run_id}", network_name(scenario))
        warn_if_behind(summary)
        return
    with kept_only_if_started(out, run_id), recording_status(out, kind="run", clock=clock, seed=seed):
        summary = _with_progress(request, as_json, f"{run_id} / {clock}",
                                 lambda progress: run_attached(request, run_id, progress,
                                                               say=lambda text: notes.print(text, style="dim")))
    if as_json:
        print_json({**summary, "out": str(out)})
    else:
        _print_run(summary, scenario, seed, clock, out, "ncs start")
    warn_if_behind(summary)


@app.command()
@zenoh_command
@scenario_options("law", "duration", "allow_violations", *NETWORK_FLAGS, "robots")
@run_choice_options
def compare(
    scenario: ScenarioConfig,
    zenoh: ZenohOptions,
    choices: RunChoices,
    out: Annotated[Path | None, typer.Option(
        "--out", metavar="DIR", parser=folder, show_default="a new folder in runs/ named by date, time and compare",
        help="Compare directory (its event/ and time/ runs, compare.json); its path under runs/ is its id.")]
    = None,
    force: ForceOption = False,
    as_json: JsonOption = False,
) -> None:
    """Event- vs time-triggered, back to back, same seed and network: messages counted on the wire."""
    zenoh.check(ROLES)
    check_per_process(scenario, choices.per_process)
    out = out or new_run_dir("compare")
    prepare_run_dir(out, force)
    seed, clock = choices.seed, choices.clock
    runs = {}
    with recording_status(out, kind="compare", clock=clock, seed=seed):
        for kind in ("event", "time"):
            side = scenario.replace(trigger=scenario.trigger.replace(kind=kind))
            runs[kind] = _run_once(side, choices, out / kind, zenoh, as_json)
        sent = {k: wire_messages(runs[k]) for k in runs}
        reduction = 1.0 - sent["event"] / sent["time"] if sent["time"] else None
        sides = {k: {**runs[k], "out": str(out / k)} for k in runs}
        payload = CompareSummary(schema_version=SCHEMA_VERSION, kind="compare", created=now(), reduction=reduction,
                                 **sides, out=str(out)).model_dump(mode="json")
        write_json_atomic(out / "compare.json", payload)
    _print_compare(payload, runs, sent, reduction, scenario, seed, clock, out, as_json)
    for kind, summary in runs.items():
        warn_if_behind(summary, f"the {kind}-triggered run")


def _print_compare(payload: dict, runs: dict[str, dict], sent: dict[str, int], reduction: float | None,
                   scenario: ScenarioConfig, seed: int, clock: str, out: Path, as_json: bool) -> None:
    if as_json:
        print_json(payload)
        return
    heading = (f"{clock} clock, {scenario.controller.law}, {scenario.duration:g} s, seed {seed}, "
               f"network {network_name(scenario)}")
    if scenario.fleet.robots > 1:
        for kind, summary in runs.items():
            print_fleet_run({**summary, "out": str(out / kind)}, f"ncs compare ({kind})", network_name(scenario))
        console.print("[bold]The event-triggered fleet puts "
                      + (f"{100 * reduction:.2f} % fewer" if reduction is not None else "no fewer")
                      + f" messages on the wire[/] ({sent['event']} against {sent['time']}, as the monitor "
                        f"counted). Compare {escape(run_id_of_dir(out))} in {escape(str(out))}", markup=True)
        return
    console.print(_links_table(f"Messages on the wire (relay's and monitor's counts): {heading}", runs))
    timing = _timing_table(runs)
    if timing is not None:
        console.print(timing)
    table = new_table(f"Event- vs time-triggered: {heading}", METRIC_UNITS_NOTE)
    numeric = {"N_up", "messages", "IAE_ss [‖e‖·s]", "IAC_ss [‖u‖·s]", "wall [s]"}
    add_columns(table, ["trigger", "N_up", "messages", "IAE_ss [‖e‖·s]", "IAC_ss [‖u‖·s]", "wall [s]"], numeric)
    for kind, summary in runs.items():
        table.add_row(kind, str(summary["n_updates"]), str(sent[kind]), f"{summary['iae_ss']:.4g}",
                      f"{summary['iac_ss']:.4g}", f"{summary['wall_s']:.2f}")
    console.print(table)
    compare_id = run_id_of_dir(out)
    if reduction is None:
        console.print(f"The time-triggered run sent no message: no reduction to report. "
                      f"Compare {compare_id} in {out}")
        return
    papers = scenario.duration == 50.0 and scenario.controller.law == "cl_smc" and network_name(scenario) == "ideal"
    paper = "the paper: 94.54 %" if papers else "the paper's 94.54 % is for its 50-s cl_smc run on an ideal network"
    console.print(f"[bold]Event-triggered puts {100 * reduction:.2f} % fewer messages on the wire[/] "
                  f"({sent['event']} against {sent['time']}; {paper}). Saved as compare {escape(compare_id)} in "
                  f"{escape(str(out))} (ncs show {escape(run_ref(out))})", markup=True,
                  soft_wrap=True)  # a command to copy: never folded into two lines


# Results, figures, experiments and the configuration: their commands live in their own modules
# (registered last, for --help's order).
for _module in (inspect_commands, plot_commands, sweep_commands, config_commands, fleet_commands, secure_commands):
    _module.register(app)


@functools.cache
def click_command() -> Any:
    """The click command tree of ``app``, built once per process: typer builds it from the commands'
    signatures on every call (0.1 s for these 28 commands), which the in-process CLI tests paid each time."""
    return typer.main.get_command(app)


def main(argv: list[str] | None = None) -> None:
    """Console entry point: every error ends as one line and an exit code (see :mod:`ncs.cli.errors`)."""
    try:
        command = click_command()
    except KeyboardInterrupt as exc:  # before the command's own handling of it: the same line
        message, status = error_line(exc)
        print_error(message)
        sys.exit(status)
    command(args=argv, prog_name="ncs", one_line_errors=True)


if __name__ == "__main__":
    from ncs.cli.launching import prestart_children
    from ncs.runtime.launch import end_as_main

    prestart_children(sys.argv[1:])
    end_as_main(main)
