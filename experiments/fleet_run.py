"""``ncs run --robots N`` (N > 1): the fleet as worker processes, one relay and one monitor.

:class:`FleetOrchestrator` is the single run's :class:`~runtime.supervisor.Orchestrator`
with other children (:mod:`runtime.fleet`): ``relay``, ``monitor``, ``plant-w<i>`` and
``controller-w<i>``, each worker hosting K robots (``--robots-per-process``; by default about
one worker per core on each side). It writes the run directory the in-process fleet writes
(:mod:`experiments.fleet`): ``config.toml``, ``robots/r<i>/`` with each robot's
``trace.csv`` and ``config.toml`` (and here its ``plant_trace.csv`` and
``controller_log.csv``), the processes' reports (``<name>_report.json``), ``logs/`` and
``summary.json`` last, a :class:`~loop.summary.FleetSummary` whose ``robots`` also carry
the monitor's counts per direction.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from typing import Any

from ncs.config.scenario import ScenarioConfig
from ncs.core.errors import ConfigError, ProcessFailure
from ncs.experiments.fleet import fleet_summary
from ncs.experiments.rundir import write_config
from ncs.loop.fleet import FleetRun
from ncs.loop.simulation import Run
from ncs.loop.tracefile import join_traces, read_csv, write_json_atomic
from ncs.network.keys import robot_name, role_of, worker_name
from ncs.runtime.attach import AttachedRun
from ncs.runtime.files import fetch_file, serving_roles
from ncs.runtime.fleet import default_per_process, fleet_files, report_file, robot_dir, robot_groups
from ncs.runtime.launch import CHILD_MODULE
from ncs.runtime.session import ZenohOptions
from ncs.runtime.supervisor import Orchestrator, RunRequest, monitor_counts, run_distributed

#: Start-up time allowed per process of a fleet run (s); never less than a single run's.
READY_S_PER_PROCESS = 4.0
#: How long ``ncs start`` looks for the file servers of a fleet's processes whose files it misses (s).
SERVING_WAIT_S = 3.0
#: Time allowed per robot and sample for a controller worker's report (it writes the robots' traces), s.
REPORT_S_PER_ROBOT_SAMPLE = 2e-4


class FleetOrchestrator(Orchestrator):
    """One distributed fleet run: ``per_process`` robots per worker (None: the default)."""

    def __init__(self, request: RunRequest, per_process: int | None = None, progress: Any = None) -> None:
        n_robots = request.config.fleet.robots
        per_process = per_process or default_per_process(n_robots)
        groups = robot_groups(n_robots, per_process)
        # Many processes start on few cores: give them time to (every one imports the testbed).
        request = dataclasses.replace(request, ready_timeout_s=max(request.ready_timeout_s,
                                                                   READY_S_PER_PROCESS * (2 * len(groups) + 2)))
        super().__init__(request, progress)
        self.per_process = per_process
        self.groups = groups
        self.plants = tuple(worker_name("plant", w) for w in range(len(self.groups)))
        controllers = tuple(worker_name("controller", w) for w in range(len(self.groups)))
        self.roles = ("relay", "monitor", *self.plants, *controllers)
        # After the stop each controller worker joins its robots' traces (the summary's main work).
        self.report_timeout_s += REPORT_S_PER_ROBOT_SAMPLE * per_process * request.config.n_samples

    def _loop_finished(self) -> bool:
        return all(name in self.reports for name in self.plants)

    def _command(self, role: str, options: ZenohOptions, cpus: tuple[int, int] | None) -> list[str]:
        del cpus  # the workers sample in parallel: not pinned to one CPU
        request = self.request
        out = request.out_dir
        common = ["--run-id", self.keys.run_id, *options.as_args(), "--out", str(out),
                  "--config", str(out / "config.toml"), "--wait", repr(request.ready_timeout_s)]
        if role == "monitor":
            command = ["fleet-monitor", *common]
        elif role == "relay":
            command = ["fleet-relay", *common, "--clock", request.clock, "--seed", str(request.seed),
                       "--robots-per-process", str(self.per_process)]
        else:
            side, worker = role.split("-w")
            robots = ",".join(str(r) for r in self.groups[int(worker)])
            command = [f"fleet-{side}", *common, "--clock", request.clock, "--robots", robots, "--worker", worker]
            if side == "plant":
                command += ["--seed", str(request.seed)]
                if request.faults is not None:
                    command += ["--fault-deadline", repr(request.faults.deadline_s), "--failsafe",
                                request.faults.failsafe, "--on-fault", request.faults.on_fault]
        return [*request.wrappers.get(role, ()), sys.executable, "-m", CHILD_MODULE, *command]

    def _full_reports(self) -> dict[str, dict[str, Any]]:
        out = self.request.out_dir
        full = {}
        for name in self.roles:
            path = report_file(out, name)
            full[name] = json.loads(path.read_text()) if path.is_file() else self.reports[name]
        return full

    def _summarise(self, wall: float) -> dict[str, Any]:
        request = self.request
        config, out = request.config, request.out_dir
        reports = self._full_reports()
        relay = reports["relay"]
        plants = {r: report for name in self.plants for r, report in reports[name]["robots"].items()}
        controllers = {r: report for name in self.roles if name.startswith("controller-")
                       for r, report in reports[name]["robots"].items()}
        runs, scenarios, extras = [], [], []
        for robot in range(config.fleet.robots):
            scenario = config.robot_scenario(robot)
            folder = robot_dir(out, robot)
            controller, plant = controllers[str(robot)], plants[str(robot)]
            figures = controller.get("trace_figures")
            trace = None
            if figures is None:  # its controller worker could not join the traces: join them here
                trace = join_traces(folder / "plant_trace.csv", read_csv(folder / "controller_log.csv"), scenario,
                                    folder / "trace.csv", scenario.n_samples)
            write_config(folder, scenario)
            receivers = {"controller": controller["receiver"], "plant": plant["receiver"]}
            runs.append(Run(trace, relay["robots"][str(robot)]["links"], receivers, {}))
            scenarios.append(scenario)
            extras.append({"monitor": monitor_counts(reports["monitor"]["keys"], robot_name(robot)),
                           **({"trace_figures": figures} if figures is not None else {}),
                           **({"latency_ms": plant["latency_ms"], "tick_lateness_ms": plant["tick_lateness_ms"]}
                              if request.clock == "realtime" else {})})
        diverged = {int(r): (p["diverged_at_s"], p["divergence"]) for r, p in plants.items()
                    if p.get("diverged_at_s") is not None}
        summary = fleet_summary(config, request.seed, FleetRun(runs, relay["channels"], scenarios,
                                                               dict(sorted(diverged.items()))), wall,
                                self.run_id, clock=request.clock, extras=extras, processes=self.process_reports())
        write_json_atomic(out / "summary.json", summary)
        return summary


class AttachedFleetRun(AttachedRun, FleetOrchestrator):
    """``ncs start --robots N``: a fleet whose relay, monitor and workers were started by hand.

    The hand-started single run's waiting and liveliness watch (:class:`~runtime.attach.AttachedRun`)
    over the fleet's processes and summary (:class:`FleetOrchestrator`). Each process writes its
    files into its own ``--out``; those started with ``--serve-files`` serve them over Zenoh once
    the run is over, and those not here already are fetched; the others must share this run directory.
    """

    def __init__(self, request: RunRequest, key_id: str, per_process: int, progress: Any = None,
                 **say: Any) -> None:
        super().__init__(request, key_id, progress, **say, per_process=per_process)
        # Started by hand, the processes are up or not: wait as long as --wait says, not as long as
        # a fleet that is still importing on few cores needs.
        self.request = dataclasses.replace(self.request, ready_timeout_s=request.ready_timeout_s)

    def _files(self, name: str) -> tuple[str, ...]:
        """The files of process ``name`` that the summary reads (:func:`runtime.fleet.fleet_files`)."""
        robots = self.groups[int(name.rsplit("-w", 1)[1])] if role_of(name) in ("plant", "controller") else ()
        return fleet_files(name, robots)

    def _after_reports(self, session: Any) -> None:
        """Fetch the files not here from the processes that serve them, then check that every file the
        summary reads is here.

        Who serves is asked again until each process with files missing is seen serving, for up to
        ``SERVING_WAIT_S``: one liveliness query through a router here once answered with none.
        """
        out = self.request.out_dir
        missing = {name: [path for path in self._files(name) if not (out / path).is_file()] for name in self.roles}
        wanted = {name for name, paths in missing.items() if paths}
        serving: set[str] = set()
        deadline = time.monotonic() + SERVING_WAIT_S
        while wanted - serving and time.monotonic() < deadline:
            serving |= serving_roles(session, self.keys)
            if wanted - serving:
                time.sleep(0.1)
        for name in self.roles:
            for path in missing[name] if name in serving else ():
                (out / path).parent.mkdir(parents=True, exist_ok=True)
                fetch_file(session, self.keys, name, path, out / path)
                self.fetched.append(path)
        absent = next((path for name in self.roles for path in self._files(name) if not (out / path).is_file()),
                      None)
        if absent is not None:
            raise ProcessFailure(f"ncs start: expected {absent} in {out} (start every process of a fleet with "
                                 f"the same --out, or with --serve-files when it runs on another host), got none")

    def _full_reports(self) -> dict[str, dict[str, Any]]:
        """The processes' reports; a robot's trace joined by its controller worker on another host is joined
        here again (from the traces fetched), so that the run directory has it."""
        reports = super()._full_reports()
        for name in self.roles:
            if role_of(name) == "controller":
                for robot, report in reports[name]["robots"].items():
                    if not (robot_dir(self.request.out_dir, int(robot)) / "trace.csv").is_file():
                        report.pop("trace_figures", None)
        return reports


def run_attached_fleet(request: RunRequest, key_id: str, per_process: int, **say: Any) -> dict[str, Any]:
    """Start, stop and collect the hand-started fleet ``key_id`` of ``per_process`` robots per worker
    (``say``: where its notes go, as for :func:`runtime.attach.run_attached`); SIGINT/SIGTERM end it cleanly."""
    return run_distributed(request, orchestrator=AttachedFleetRun(request, key_id, per_process, **say))


def fleet_request_ok(config: ScenarioConfig, clock: str, replay_fates: Any = None) -> None:
    """Refuse what a distributed fleet cannot do (before any process starts)."""
    contention = [c.name for c in config.network.channels if c.access != "fifo"]
    if clock == "realtime" and contention:
        raise ConfigError(f"network.channels: expected no contention channel (csma, aloha) in a realtime fleet, "
                          f"got {', '.join(contention)} (lockstep runs them)")
    if replay_fates is not None:
        raise ConfigError(f"--replay-fates: expected a single robot's run, got a fleet of {config.fleet.robots}")
