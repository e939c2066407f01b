"""The processes of a distributed fleet: the commands ``ncs run --robots N`` starts, or a user on each host.

``ncs fleet-plant`` and ``ncs fleet-controller`` host the plants or controllers of the robots
``--robots`` (a worker, ``--worker``), ``ncs fleet-relay`` the whole fleet's network and
``ncs fleet-monitor`` its monitor (:mod:`runtime.fleet`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Annotated

import typer

from ncs.cli.process_commands import ProcessOptions
from ncs.cli.scenario_options import SeedOption, scenario_options
from ncs.cli.values import folder, integer
from ncs.cli.zenoh_options import ClockOption, RunIdOption, WaitOption, zenoh_command
from ncs.config.scenario import ScenarioConfig
from ncs.network.keys import is_worker_name, worker_name
from ncs.runtime.fleet import (
    check_worker,
    fleet_files,
    robot_group,
    run_controller_worker,
    run_fleet_relay,
    run_plant_worker,
    to_report_file,
)
from ncs.runtime.monitor import run_monitor
from ncs.runtime.plant import FaultPolicy
from ncs.runtime.process import CONNECT_TIMEOUT_S
from ncs.runtime.session import ZenohOptions

OutOption = Annotated[Path, typer.Option("--out", metavar="DIR", parser=folder, help="The fleet's run directory.")]
WorkerOption = Annotated[int, typer.Option("--worker", metavar="I", parser=integer(0), help="The worker's number.")]


def _robots(text: str, scenario: ScenarioConfig) -> tuple[int, ...]:
    """The worker's group from ``--robots`` (checked before anything is written)."""
    try:
        robots = [int(part) for part in str(text).split(",")]
    except ValueError:
        raise typer.BadParameter(f"expected robot numbers separated by commas (0,1,2), got {text!r}",
                                 param_hint="--robots") from None
    return robot_group(robots, scenario)


RobotsOption = Annotated[str, typer.Option("--robots", metavar="I,J,…", help="The robots this worker hosts.")]
ServeFilesOption = Annotated[bool, typer.Option(
    "--serve-files", help="After the run, serve this process's report (and its robots' traces) to ncs start over "
                          "Zenoh (for an ncs start on a host without this --out; it lingers until fetched, at most "
                          "30 s).")]


def _run(work: Callable[[], dict], serve_files: bool, run_id: str, role: str, zenoh: ZenohOptions, out: Path,
         wait: float, clock: str | None, name: str, robots: Sequence[int] = ()) -> None:
    """Do ``work`` as a single robot's process does its own (ProcessOptions.run); with --serve-files, serve
    process ``name``'s files once it is done."""
    ProcessOptions(out, wait, None, clock, serve_files).run(role, run_id, zenoh, False, work,
                                                            fleet_files(name, robots), name)


@zenoh_command
@scenario_options()
def fleet_plant(scenario: ScenarioConfig, zenoh: ZenohOptions, run_id: RunIdOption, robots: RobotsOption,
                worker: WorkerOption = 0, seed: SeedOption = 0, clock: ClockOption = "lockstep",
                out: OutOption = Path("."), wait: WaitOption = CONNECT_TIMEOUT_S,
                fault_deadline: Annotated[float, typer.Option("--fault-deadline")] = 0.5,
                failsafe: Annotated[str, typer.Option("--failsafe")] = "hold",
                on_fault: Annotated[str, typer.Option("--on-fault")] = "continue",
                serve_files: ServeFilesOption = False) -> None:
    """Run the plants of --robots of a fleet (writes robots/r<i>/plant_trace.csv into --out)."""
    faults = FaultPolicy(fault_deadline, failsafe, on_fault)
    group = _robots(robots, scenario)
    check_worker(group, worker, scenario.fleet.robots)
    _run(lambda: run_plant_worker(scenario, seed, run_id, zenoh, out, clock, group, worker, faults), serve_files,
         run_id, "plant", zenoh, out, wait, clock, worker_name("plant", worker), group)


@zenoh_command
@scenario_options()
def fleet_controller(scenario: ScenarioConfig, zenoh: ZenohOptions, run_id: RunIdOption, robots: RobotsOption,
                     worker: WorkerOption = 0, clock: ClockOption = "lockstep",
                     out: OutOption = Path("."), wait: WaitOption = CONNECT_TIMEOUT_S,
                     serve_files: ServeFilesOption = False) -> None:
    """Run the controllers of --robots of a fleet (writes robots/r<i>/controller_log.csv into --out)."""
    group = _robots(robots, scenario)
    check_worker(group, worker, scenario.fleet.robots)
    _run(lambda: run_controller_worker(scenario, run_id, zenoh, out, clock, group, worker), serve_files,
         run_id, "controller", zenoh, out, wait, clock, worker_name("controller", worker), group)


@zenoh_command
@scenario_options()
def fleet_relay(scenario: ScenarioConfig, zenoh: ZenohOptions, run_id: RunIdOption,
                robots_per_process: Annotated[int, typer.Option(
                    "--robots-per-process", metavar="K", parser=integer(1), help="Robots per worker.")] = 1,
                seed: SeedOption = 0, clock: ClockOption = "lockstep", out: OutOption = Path("."),
                wait: WaitOption = CONNECT_TIMEOUT_S, serve_files: ServeFilesOption = False) -> None:
    """Run the relay of a whole fleet (writes relay_report.json into --out)."""
    _run(lambda: run_fleet_relay(scenario, seed, run_id, zenoh, out, clock, robots_per_process), serve_files,
         run_id, "relay", zenoh, out, wait, clock, "relay")


@zenoh_command
@scenario_options()
def fleet_monitor(scenario: ScenarioConfig, zenoh: ZenohOptions, run_id: RunIdOption,
                  out: OutOption = Path("."), wait: WaitOption = CONNECT_TIMEOUT_S,
                  serve_files: ServeFilesOption = False) -> None:
    """Run the monitor of a fleet: count every robot's data-plane messages (monitor_report.json)."""
    del scenario  # validated like the others'; the monitor only counts
    save, brief = to_report_file(out, "monitor")
    # Its writers: the relay and every worker, found by their liveliness tokens (it is not told K).
    _run(lambda: run_monitor(run_id, zenoh, save=save, peers=("relay",), writers=("relay",), brief=brief,
                             discover=is_worker_name),
         serve_files, run_id, "monitor", zenoh, out, wait, None, "monitor")


def register(app: typer.Typer) -> None:
    """Add the fleet's process commands to ``app`` (``ncs run --robots N`` starts them; ``ncs start --robots N``
    collects them started by hand)."""
    for name, command in (("fleet-plant", fleet_plant), ("fleet-controller", fleet_controller),
                          ("fleet-relay", fleet_relay), ("fleet-monitor", fleet_monitor)):
        app.command(name)(command)
