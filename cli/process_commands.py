"""The processes of a run as commands: ``ncs plant``, ``controller``, ``relay`` and ``monitor``.

Kept apart from the rest of the command line (:mod:`ncs.cli.app`), and light: a run's children
run these (:mod:`ncs.cli.process_app`), and their fork server imports no more than they need.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Annotated, Any, NamedTuple

import typer

from ncs.cli import values
from ncs.cli.output import add_columns, console, network_name, new_table, print_json
from ncs.cli.scenario_options import NETWORK_FLAGS, JsonOption, SeedOption, scenario_options, takes_options
from ncs.cli.zenoh_options import (
    ClockOption,
    CpusOption,
    RunIdOption,
    TxCpusOption,
    WaitOption,
    parse_cpus,
    pin_cpus,
    zenoh_command,
)
from ncs.config.scenario import ScenarioConfig
from ncs.core.paths import check_writable_dir
from ncs.loop.tracefile import read_fates, write_json_atomic
from ncs.network.keys import RunKeys
from ncs.runtime.controller import run_controller
from ncs.runtime.files import serving
from ncs.runtime.monitor import run_monitor
from ncs.runtime.plant import FaultPolicy, run_plant
from ncs.runtime.process import CONNECT_TIMEOUT_S, ProcessRuntime
from ncs.runtime.relay import describe_links, run_relay
from ncs.runtime.session import ZenohOptions

OutOption = Annotated[Path, typer.Option("--out", metavar="DIR", parser=values.folder,
                                         help="Directory for this process's files.")]
ServeFilesOption = Annotated[bool, typer.Option(
    "--serve-files", help="After the run, serve this process's trace file to ncs start over Zenoh (for an "
                          "ncs start on another host; it lingers until fetched, at most 30 s).")]


class ProcessOptions(NamedTuple):
    """How one process of a run runs: its folder, how long it waits for the others, its CPUs, its
    clock (None: outside the loop, as the monitor is) and whether it serves its files to ncs start."""

    out: Path
    wait: float
    cpus: str | None
    clock: str | None = None
    serve_files: bool = False
    tx_cpus: str | None = None

    def run(self, role: str, run_id: str, zenoh: ZenohOptions, as_json: bool, work: Callable[[], dict],
            files: Sequence[str] | None = None, name: str | None = None) -> None:
        """Pin the process, make its folder, do ``work`` (with --serve-files, then serve its files to
        ncs start: ``files``, by default its role's, as process ``name``), and print its report with --json."""
        check_writable_dir(self.out)
        tx_cpus = parse_cpus(self.tx_cpus, "--tx-cpus")
        pin_cpus(self.cpus, lockstep=self.clock == "lockstep")
        # What the session would refuse as it opens (the key file, the Zenoh configuration), before the folder.
        zenoh.secret()
        zenoh.build(role)
        made = not self.out.exists()
        self.out.mkdir(parents=True, exist_ok=True)
        if self.serve_files:
            work = serving(work, RunKeys(run_id), role, zenoh, self.out, files, name)
        # The process's settings, for this command only (a test may run several in one interpreter).
        previous = ProcessRuntime.connect_timeout_s, ProcessRuntime.tx_cpus
        ProcessRuntime.connect_timeout_s, ProcessRuntime.tx_cpus = self.wait, tx_cpus
        try:
            report = work()
        except BaseException:
            if made:
                _remove_empty(self.out)  # a process that never started left its folders (files stay)
            raise
        finally:
            ProcessRuntime.connect_timeout_s, ProcessRuntime.tx_cpus = previous
        if as_json:
            print_json(report)


def _remove_empty(folder: Path) -> None:
    """Remove ``folder`` and the folders under it that hold nothing (what holds a file stays)."""
    for path in sorted((p for p in folder.rglob("*") if p.is_dir() and not p.is_symlink()), reverse=True):
        with contextlib.suppress(OSError):  # not empty
            path.rmdir()
    with contextlib.suppress(OSError):
        folder.rmdir()


PROCESS_OPTIONS = {"clock": (ClockOption, "lockstep"), "out": (OutOption, Path(".")),
                   "wait": (WaitOption, CONNECT_TIMEOUT_S), "serve_files": (ServeFilesOption, False),
                   "cpus": (CpusOption, None), "tx_cpus": (TxCpusOption, None)}


def process_options(*names: str) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """A command taking ``process: ProcessOptions`` gets the options ``names`` of it there."""
    return takes_options(PROCESS_OPTIONS, ProcessOptions, "process", names, in_place=True)


FaultDeadlineOption = Annotated[float, typer.Option(
    "--fault-deadline", metavar="SECONDS", parser=values.seconds,
    help="Realtime: seconds a measurement may wait for its command before the loop is called silent.")]
FailsafeOption = Annotated[str, typer.Option(
    "--failsafe", metavar="ACTION", parser=values.choice(("hold", "zero", "stop")),
    help="Realtime: what the plant does on a fault: hold the input, zero it, or stop (zero it and "
         "obey no command again).")]
OnFaultOption = Annotated[str, typer.Option(
    "--on-fault", metavar="POLICY", parser=values.choice(("continue", "fail")),
    help="Realtime: continue (failsafe, then recover at the next command) or fail the run, naming the silent peer.")]
NO_FAULTS = FaultPolicy()
FAULT_OPTIONS = {"fault_deadline": (FaultDeadlineOption, NO_FAULTS.deadline_s),
                 "failsafe": (FailsafeOption, NO_FAULTS.failsafe), "on_fault": (OnFaultOption, NO_FAULTS.on_fault)}


def _fault_policy(fault_deadline: float, failsafe: str, on_fault: str) -> FaultPolicy:
    return FaultPolicy(fault_deadline, failsafe, on_fault)


#: A command taking ``faults: FaultPolicy`` gets the realtime plant's fault options there.
fault_options = takes_options(FAULT_OPTIONS, _fault_policy, "faults", tuple(FAULT_OPTIONS), in_place=True)


@zenoh_command
@scenario_options()
@process_options("clock", "out", "wait", "serve_files", "cpus", "tx_cpus")
@fault_options
def plant(
    scenario: ScenarioConfig,
    zenoh: ZenohOptions,
    run_id: RunIdOption,
    seed: SeedOption = 0,
    *,
    process: ProcessOptions,
    faults: FaultPolicy,
    as_json: JsonOption = False,
) -> None:
    """Run the plant process (robot and sensor side) of run ID; writes plant_trace.csv into --out."""
    process.run("plant", run_id, zenoh, as_json,
                lambda: run_plant(scenario, seed, run_id, zenoh, process.out, process.clock, faults=faults))


def process_command(app: typer.Typer, role: str, options: tuple[str, ...], summary: str,
                    work: Callable[[ScenarioConfig, str, ZenohOptions, ProcessOptions], dict]) -> None:
    """Declare ``ncs ROLE`` in ``app``: a process of run ID with the ``options`` of :class:`ProcessOptions`,
    doing ``work(scenario, run_id, zenoh, process)``."""

    @app.command(role, help=summary)
    @zenoh_command
    @scenario_options()
    @process_options(*options)
    def command(
        scenario: ScenarioConfig,
        zenoh: ZenohOptions,
        run_id: RunIdOption,
        *,
        process: ProcessOptions,
        as_json: JsonOption = False,
    ) -> None:
        process.run(role, run_id, zenoh, as_json, lambda: work(scenario, run_id, zenoh, process))


@zenoh_command
@scenario_options(*NETWORK_FLAGS)
def relay(
    scenario: ScenarioConfig,
    zenoh: ZenohOptions,
    run_id: Annotated[str | None, typer.Option(
        "--run-id", metavar="ID", parser=values.run_key, show_default="none (required unless --describe)",
        help="Run id: the key prefix is ncs/<ID>/ (letters, digits, '-' and '_').")] = None,
    seed: SeedOption = 0,
    clock: ClockOption = "lockstep",
    describe: Annotated[bool, typer.Option("--describe", help="Print the effective model of every link and exit.")]
    = False,
    record_fates: Annotated[Path | None, typer.Option(
        "--record-fates", metavar="FILE", show_default="none", help="Write every message's fate here (JSON).")]
    = None,
    replay_fates: Annotated[Path | None, typer.Option(
        "--replay-fates", metavar="FILE", show_default="none", parser=values.input_file,
        help="Replay a fate log written by --record-fates instead of drawing fates.")] = None,
    out: OutOption = Path("."),
    wait: WaitOption = CONNECT_TIMEOUT_S,
    as_json: JsonOption = False,
    cpus: CpusOption = None,
    tx_cpus: TxCpusOption = None,
) -> None:
    """Run the relay (network emulator) of run ID, or --describe its links; writes relay_report.json."""
    if describe:
        models = describe_links(scenario, seed)
        if as_json:
            print_json({"profile": scenario.network.profile, "network": network_name(scenario), "links": models})
            return
        table = new_table(f"Links (network {network_name(scenario)}, seed {seed})")
        add_columns(table, ["link", "effective model"])
        for direction, text in models.items():
            table.add_row(f"r0/{direction}", text)
        console.print(table)
        return
    if run_id is None:
        raise typer.BadParameter("expected an id (or --describe), got none", param_hint="--run-id")
    replay = None
    if replay_fates is not None:
        replay = read_fates(replay_fates, seed)
    if record_fates is not None:
        check_writable_dir(record_fates.parent, "--record-fates")

    def save(report: dict, fates: dict) -> None:
        if record_fates is not None:
            # One line: a time-triggered run's 10,000 records took 0.2 s to indent, before the relay said done.
            write_json_atomic(record_fates, {"seed": seed, "links": report["models"], **fates}, indent=None)
        write_json_atomic(out / "relay_report.json", report)

    ProcessOptions(out, wait, cpus, clock, tx_cpus=tx_cpus).run(
        "relay", run_id, zenoh, as_json, lambda: run_relay(run_id, zenoh, clock, scenario, seed, replay=replay,
                                                           save=save)[0])


def register(app: typer.Typer) -> None:
    """Add ``ncs plant``, ``controller``, ``relay`` and ``monitor`` to ``app``, in that order."""
    app.command()(plant)
    process_command(
        app, "controller", ("clock", "out", "wait", "serve_files", "cpus", "tx_cpus"),
        "Run the controller process of run ID; writes controller_log.csv into --out.",
        lambda scenario, run_id, zenoh, process: run_controller(scenario, run_id, zenoh, process.out, process.clock))
    app.command()(relay)
    # The monitor takes --config like the others (and checks it), but needs nothing from it: a bad
    # shared scenario file fails here too.
    process_command(
        app, "monitor", ("out", "wait", "cpus"),
        "Run the passive monitor of run ID: count data-plane messages and bytes per key (monitor_report.json).\n\n"
        "It takes --config like the others (and checks it), but needs nothing from it.",
        lambda scenario, run_id, zenoh, process: run_monitor(
            run_id, zenoh, save=lambda report: write_json_atomic(process.out / "monitor_report.json", report)))
