"""``ncs run``: launch plant, controller, relay and monitor, run, collect, clean up.

Children are forked from a preloaded fork server (:mod:`ncs.runtime.launch`; never from a
process with a session open) or started with :mod:`subprocess`, each with its own log file.
The orchestrator waits until every child reports ready (which they do only once they see each
other's liveliness tokens), publishes ``start``, then watches: if any child exits before it is
done, the run fails at once naming it, and every other child is terminated. Nothing outlives the
run, whatever ends it.

Authentication (:mod:`network.auth`): the orchestrator makes the run's key (or takes
``--key-file``), writes it to a file readable by its owner only in a private temporary
folder, hands each child that file's path (never the key itself) and removes it when the
run ends. It signs its own start and stop and admits only the statuses its children signed,
each on its own role's key (and, for the children it started itself, from their pid).
"""

from __future__ import annotations

import contextlib
import os
import re
import secrets
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ncs.config.loading import config_to_dict, dumps_toml
from ncs.config.scenario import ScenarioConfig
from ncs.core.errors import Interrupted, InterruptedBeforeStart, NeverStarted, ProcessFailure, WireError
from ncs.loop.metrics import Metrics, compute_metrics
from ncs.loop.summary import (
    DIRECTIONS,
    DistributedSummary,
    Receivers,
    dump,
    kept_up,
    messages_of,
    now,
    run_identity,
)
from ncs.loop.tracefile import join_traces, read_csv, trace_extent, write_json_atomic
from ncs.network.auth import RunSecret
from ncs.network.keys import RunKeys, is_concrete
from ncs.network.wire import Control, Status, decode, encode
from ncs.runtime.edge import Edge
from ncs.runtime.launch import CHILD_MODULE, Child, launch
from ncs.runtime.plant import FaultPolicy
from ncs.runtime.session import ZenohOptions, free_port, live_keys, reachable

ROLES = ("relay", "controller", "monitor", "plant")
READY_TIMEOUT_S = 40.0
REPORT_TIMEOUT_S = 10.0
#: How long a child's report may trail its clean exit (its "done" queued behind other samples).
REPORT_GRACE_S = 3.0
#: How often the stop is repeated while the final reports are awaited (a stop is idempotent).
AGAIN_S = 1.0
#: How long children may take to exit by themselves after stop (a run that worked, one that failed).
EXIT_GRACE_S = 5.0
FAILED_EXIT_GRACE_S = 1.0
#: How often a wait looks whether a child has died, s.
POLL_S = 0.01


@dataclass(frozen=True)
class RunRequest:
    """Everything ``ncs run`` needs."""

    config: ScenarioConfig
    seed: int
    clock: str
    out_dir: Path
    zenoh: ZenohOptions
    replay_fates: Path | None = None
    pin_loop: bool | None = None  # None: pin in lockstep, not in realtime
    timeout_s: float = 600.0
    wrappers: dict[str, tuple[str, ...]] = field(default_factory=dict)
    child_zenoh: dict[str, ZenohOptions] = field(default_factory=dict)
    faults: FaultPolicy | None = None  # the realtime plant's fault policy (None: its default)
    run_id: str | None = None  # the id people see (the run directory's); None: a new one
    ready_timeout_s: float = READY_TIMEOUT_S

    @property
    def pins_loop(self) -> bool:
        """Whether the loop goes on one CPU (``pin_loop``, or by default in lockstep)."""
        return self.clock == "lockstep" if self.pin_loop is None else self.pin_loop


def _idle_ticks() -> dict[int, int]:
    """Idle plus iowait ticks of every CPU so far, from /proc/stat ({} where unreadable)."""
    ticks: dict[int, int] = {}
    try:
        with open("/proc/stat") as stat:
            for line in stat:
                name, *values = line.split()
                if name.startswith("cpu") and name[3:].isdigit():
                    ticks[int(name[3:])] = int(values[3]) + int(values[4])
    except (OSError, ValueError, IndexError):
        return {}
    return ticks


def choose_cpus(sample_s: float = 0.05) -> tuple[int, int]:
    """CPUs for ``--pin-loop``: (the loop's, the monitor's), the two idlest allowed ones.

    A lockstep step passes plant → relay → controller → relay → plant one after the other,
    so nothing runs in parallel there; on one CPU each hand-over is a local wake-up instead
    of a cross-CPU one, which on a small VM is most of a hop. The CPUs are the ones that
    were idlest over ``sample_s`` seconds, so that runs started side by side tend to spread
    out (the last two allowed CPUs if /proc/stat cannot be read). Nothing of the run's own
    runs meanwhile (its fork server waits for its first request): only other work counts.
    """
    allowed = sorted(os.sched_getaffinity(0))
    before = _idle_ticks()
    time.sleep(sample_s)
    after = _idle_ticks()
    # Ties go to the higher-numbered CPU, away from CPU 0 where the system's own work tends to run.
    ranked = sorted(allowed, key=lambda cpu: (after.get(cpu, 0) - before.get(cpu, 0), cpu), reverse=True)
    loop = ranked[0]
    return loop, ranked[1] if len(ranked) > 1 else loop


def new_run_id() -> str:
    return time.strftime("%Y%m%d-%H%M%S") + "-" + secrets.token_hex(3)


def key_prefix(run_id: str) -> str:
    """The key chunk of a run started by ``ncs run``: its id made a valid chunk, made unique.

    Ids are folder paths (``cmp/event``); a key chunk is letters, digits, '-' and '_' only, and
    two runs through one router must not share one, so a random suffix follows.
    """
    return re.sub(r"[^A-Za-z0-9_-]+", "-", run_id).strip("-")[:64] + "-" + secrets.token_hex(3)


def _child_command(role: str, request: RunRequest, run_id: str, options: ZenohOptions,
                   cpus: tuple[int, int] | None = None) -> list[str]:
    cmd = [*request.wrappers.get(role, ()), sys.executable, "-m", CHILD_MODULE, role, "--run-id", run_id,
           *options.as_args()]
    cmd += ["--out", str(request.out_dir)]
    if role in ("plant", "controller", "relay"):
        cmd += ["--config", str(request.out_dir / "config.toml")]
    if role in ("plant", "controller", "relay"):
        cmd += ["--clock", request.clock]
    if role in ("plant", "relay"):
        cmd += ["--seed", str(request.seed)]
    if cpus is not None:
        cmd += ["--cpus", str(cpus[1] if role == "monitor" else cpus[0])]
        if role != "monitor" and cpus[1] != cpus[0]:
            # The loop's socket writes go to the monitor's CPU (ncs.runtime.threads).
            cmd += ["--tx-cpus", str(cpus[1])]
    if role == "plant" and request.faults is not None:
        cmd += ["--fault-deadline", repr(request.faults.deadline_s), "--failsafe", request.faults.failsafe,
                "--on-fault", request.faults.on_fault]
    if role == "relay":
        cmd += ["--record-fates", str(request.out_dir / "fates.json")]
        if request.replay_fates is not None:
            cmd += ["--replay-fates", str(Path(request.replay_fates).resolve())]
    return cmd


class Orchestrator:
    """One distributed run."""

    def __init__(self, request: RunRequest, progress: Any = None) -> None:
        self.request = request
        self.progress = progress
        self.run_id = request.run_id or new_run_id()
        self.keys = RunKeys(key_prefix(request.run_id) if request.run_id else self.run_id)
        self.children: dict[str, Child] = {}
        self.statuses: dict[str, Status] = {}
        self.reports: dict[str, dict] = {}
        self._inbox: list[tuple[str, bytes]] = []
        #: Set by each status that arrives, so that a wait looks at once rather than at its next poll.
        self._arrived = threading.Event()
        self._key_dir: str | None = None
        self._clean_exits: dict[str, float] = {}
        #: What ended a failed run: the process that died (role, pid, how), for failure.json.
        self.failed: dict[str, Any] = {}
        self.edge: Edge | None = None
        #: The processes of the run, by name (a fleet's workers included).
        self.roles: tuple[str, ...] = ROLES
        #: How long the final reports may take after the stop.
        self.report_timeout_s = REPORT_TIMEOUT_S

    def _loop_finished(self) -> bool:
        """Whether the closed loop is over (the plant reported)."""
        return "plant" in self.reports

    def _spawn(self, options: ZenohOptions) -> None:
        logs = self.request.out_dir / "logs"
        logs.mkdir(parents=True, exist_ok=True)
        env = dict(os.environ)
        cpus = choose_cpus() if self.request.pins_loop else None
        if cpus is not None:
            # numpy's BLAS starts its threads at import, before a child can pin itself; on one
            # CPU they would only compete with the loop.
            env["OPENBLAS_NUM_THREADS"] = "1"
        for role in self.roles:
            child_options = self.request.child_zenoh.get(role, options).with_key(self._key_file,
                                                                                 self.request.zenoh.insecure)
            self.children[role] = launch(self._command(role, child_options, cpus), logs / f"{role}.log", env)

    def _command(self, role: str, options: ZenohOptions, cpus: tuple[int, int] | None) -> list[str]:
        """The command line of the child ``role``."""
        return _child_command(role, self.request, self.keys.run_id, options, cpus)

    def _dead_child(self) -> str | None:
        for role, child in self.children.items():
            code = child.poll()
            if code is not None and not (code == 0 and role in self.reports):
                if code == 0 and self._report_may_be_on_its_way(role):
                    continue
                return self._exit_message(role, "died")
        return None

    def _report_may_be_on_its_way(self, role: str) -> bool:
        """A child that exited cleanly may have said "done" behind a queue of other samples (junk,
        under attack): wait for its report up to ``REPORT_GRACE_S`` after its exit was seen."""
        seen = self._clean_exits.setdefault(role, time.monotonic())
        return time.monotonic() - seen < REPORT_GRACE_S

    def _exit_message(self, role: str, what: str) -> str:
        """"process 'relay' (pid N) died: killed by signal 9", with the tail of its log."""
        child = self.children[role]
        code = child.returncode
        how = f"killed by signal {-code}" if code is not None and code < 0 else f"exit code {code}"
        self.failed.setdefault("process", {"role": role, "pid": child.pid, "what": what, "how": how})
        tail = self._log_tail(role)
        return f"process '{role}' (pid {child.pid}) {what}: {how}" + (f"\n{tail}" if tail else "")

    def _log_tail(self, role: str, lines: int = 8) -> str:
        path = self.request.out_dir / "logs" / f"{role}.log"
        try:
            text = path.read_text(errors="replace").strip().splitlines()
        except OSError:
            return ""
        return "\n".join(f"  {role}: {line}" for line in text[-lines:])

    # -- authentication and isolation -------------------------------------------------------
    def _run_key(self) -> tuple[RunSecret | None, str | None]:
        """The run's key and the file its children read it from (None, None: --insecure)."""
        options = self.request.zenoh
        if options.insecure:
            return None, None
        if options.key_file is not None:
            return options.secret(), str(Path(options.key_file).resolve())
        secret = RunSecret.generate()
        self._key_dir = tempfile.mkdtemp(prefix="ncs-key-")  # 0700: only its owner can enter
        path = Path(self._key_dir) / "run.key"
        secret.save(path)
        return secret, str(path)

    def _remove_key(self) -> None:
        if self._key_dir is not None:
            shutil.rmtree(self._key_dir, ignore_errors=True)
            self._key_dir = None

    def _unused_run_id(self, session: Any) -> None:
        """Draw key prefixes until one has no live process (liveliness tokens) on this Zenoh network.

        The run keeps the id people see (its directory's); only its key prefix changes.
        """
        for _ in range(5):
            # A wildcard token (ncs/**) matches every id: only concrete tokens are live processes.
            if not live_keys(session, f"{self.keys.root}/**", is_concrete, limit=1):
                return
            self.keys = RunKeys(key_prefix(self.run_id))
        raise ProcessFailure("expected an unused run id, got live processes under five fresh ones")

    def _on_status(self, sample: Any) -> None:
        item = self.edge.admit_sample(sample)
        if item is not None:
            self._inbox.append(item)
            self._arrived.set()

    def _admit_status(self, key: str, payload: bytes) -> Status | None:
        """A status that its role's process sent, or None (counted)."""
        try:
            status = decode(payload, Status)
        except WireError as exc:
            self.edge.rejections.count(key, exc.cause)
            return None
        child = self.children.get(status.role)
        if status.role not in self.roles or key != self.keys.status(status.role):
            self.edge.rejections.count(key, "key")
            return None
        if child is not None and not self.request.wrappers.get(status.role) and status.pid != child.pid:
            self.edge.rejections.count(key, "key")
            return None
        return status

    def _drain(self) -> None:
        while self._inbox:
            status = self._admit_status(*self._inbox.pop(0))
            if status is None:
                continue
            self.statuses[status.role] = status
            if status.state == "done":
                self.reports[status.role] = status.report
            elif status.state == "failed":
                raise ProcessFailure(f"process '{status.role}' failed: {status.detail}")
            elif status.state == "running" and status.role == "plant" and self.progress is not None:
                self.progress(status.report)

    def _wait(self, condition: Callable[[], bool], timeout: float, what: str,
              again: Callable[[], None] | None = None) -> None:
        """Wait for ``condition``; ``again`` is called every ``AGAIN_S`` meanwhile (e.g. to repeat a stop)."""
        deadline = time.monotonic() + timeout
        next_again = time.monotonic() + AGAIN_S
        while True:
            if again is not None and time.monotonic() >= next_again:
                again()
                next_again = time.monotonic() + AGAIN_S
            self._arrived.clear()  # before the drain: a status after it sets it again
            self._drain()
            if condition():
                return
            dead = self._dead_child()
            if dead:
                # A child that said "done" and exited may have done so after the last drain.
                self._drain()
                if condition():
                    return
                dead = self._dead_child()
            if dead:
                raise ProcessFailure(dead)
            if time.monotonic() > deadline:
                missing = [role for role in self.roles if role not in self.reports]
                raise ProcessFailure(f"timed out after {timeout:.0f} s waiting for {what}"
                                     + (f" (none yet from {', '.join(missing)})" if missing else ""))
            # Woken by a status; the poll is for the children's exits, which nothing signals here.
            self._arrived.wait(POLL_S)

    def terminate(self, grace_s: float = 0.0) -> None:
        """Stop every child still running: let it exit for ``grace_s``, then SIGTERM, then SIGKILL.

        After ``stop`` the children finish on their own (the relay and the monitor write their
        reports and the fate log after they say "done"), so a successful run waits for them.
        """
        deadline = time.monotonic() + grace_s
        for child in self.children.values():
            with contextlib.suppress(subprocess.TimeoutExpired):
                child.wait(timeout=max(0.0, deadline - time.monotonic()))
        for child in self.children.values():
            if child.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(child.pid, signal.SIGTERM)
                    os.killpg(child.pid, signal.SIGCONT)  # a stopped child (SIGSTOP) can only die once continued
        deadline = time.monotonic() + 2.0
        for child in self.children.values():
            remaining = max(0.0, deadline - time.monotonic())
            try:
                child.wait(timeout=remaining)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(child.pid, signal.SIGKILL)
                child.wait()

    def execute(self) -> dict[str, Any]:
        """Run to completion and return the summary; raises ProcessFailure on any failure
        (after writing ``failure.json``: what died, and where each trace ends)."""
        try:
            return self._execute()
        except ProcessFailure as exc:
            self._write_failure(str(exc))
            raise

    def _write_failure(self, error: str) -> None:
        out = self.request.out_dir
        with contextlib.suppress(OSError):
            self.terminate()  # every child gone: their traces are final
            failed = self.failed.get("process")
            if failed is None:
                failed = next(({"role": status.role, "pid": status.pid, "what": "failed", "how": status.detail}
                               for status in self.statuses.values() if status.state == "failed"), None)
            write_json_atomic(out / "failure.json", {
                "run_id": self.run_id, "clock": self.request.clock, "error": error.splitlines()[0],
                "process": failed,
                "traces": {name: trace_extent(out / name) for name in ("plant_trace.csv", "controller_log.csv")},
                "reports": sorted(self.reports)})

    def _execute(self) -> dict[str, Any]:
        import zenoh

        request = self.request
        request.out_dir.mkdir(parents=True, exist_ok=True)
        # An earlier run's summary would make a failed or half-written rerun look finished.
        (request.out_dir / "summary.json").unlink(missing_ok=True)
        (request.out_dir / "config.toml").write_text(dumps_toml(config_to_dict(request.config)))
        own = request.zenoh
        children_options = request.zenoh
        if request.zenoh.config_file is None and not request.zenoh.connect:
            # The orchestrator listens (on --listen, or on a loopback port of its own) and the children
            # connect to it; they listen on loopback too (not on every interface), for each other's links.
            listen = request.zenoh.listen or (f"tcp/127.0.0.1:{free_port()}",)
            own = ZenohOptions(request.zenoh.mode, (), listen)
            children_options = ZenohOptions(request.zenoh.mode, tuple(map(reachable, listen)), ("tcp/127.0.0.1:0",))
        finished = False
        secret, self._key_file = self._run_key()
        with contextlib.ExitStack() as cleanup:
            cleanup.callback(self._remove_key)
            session = cleanup.enter_context(zenoh.open(own.build("orchestrator")))
            self._unused_run_id(session)
            self.edge = Edge(secret, self.keys, "orchestrator")
            self.edge.warn_if_insecure()
            session.declare_subscriber(self.keys.all_status, self._on_status)
            self._on_session(session)
            control = self.edge.wrap(session.declare_publisher(self.keys.command,
                                                               congestion_control=zenoh.CongestionControl.BLOCK),
                                     self.keys.command)
            try:
                self._spawn(children_options)
                try:
                    self._wait(lambda: all(self.statuses.get(r) is not None for r in self.roles),
                               request.ready_timeout_s, "every process to be ready")
                except Interrupted as exc:  # nothing has run
                    raise InterruptedBeforeStart(exc.signum, exc.detail) from exc
                except ProcessFailure as exc:  # a child died or never came: nothing has run
                    raise NeverStarted(str(exc)) from exc
                start_ns = time.time_ns() + (200_000_000 if request.clock == "realtime" else 0)
                started = time.perf_counter()
                control.put(encode(Control("start", start_ns)))
                self._wait(self._loop_finished, request.timeout_s, "the plant to finish")
                wall = time.perf_counter() - started
                control.put(encode(Control("stop", 0)))
                self._wait(lambda: all(r in self.reports for r in self.roles), self.report_timeout_s,
                           "the final reports", again=lambda: control.put(encode(Control("stop", 0))))
                self._after_reports(session)
                finished = True
            finally:
                with contextlib.suppress(Exception):
                    control.put(encode(Control("stop", 0)))
                self.terminate(EXIT_GRACE_S if finished else FAILED_EXIT_GRACE_S)
        self._check_exits()
        return self._summarise(wall)

    def _on_session(self, session: Any) -> None:
        """Called once the orchestrator's session is open and subscribed (nothing to add here)."""

    def _after_reports(self, session: Any) -> None:
        """Called with every final report in, before the session closes (nothing to add here)."""

    def _check_exits(self) -> None:
        """A run succeeds only if every child also exited cleanly after its report."""
        for role, child in self.children.items():
            if child.returncode != 0:
                raise ProcessFailure(self._exit_message(role, "did not exit cleanly after the run"))

    def process_reports(self) -> dict[str, dict[str, Any]]:
        """Every process's final report, by name, and this one's: what it refused on the status keys."""
        return {**self.reports, "orchestrator": {"rejected": self.edge.rejections.report()}}

    def _summarise(self, wall: float) -> dict[str, Any]:
        request = self.request
        out = request.out_dir
        trace = join_traces(out / "plant_trace.csv", read_csv(out / "controller_log.csv"), request.config,
                            out / "trace.csv")
        summary = dump(distributed_summary(self.run_id, request.config, request.seed, request.clock, wall,
                                           compute_metrics(trace, request.config), self.process_reports(),
                                           request.replay_fates))
        write_json_atomic(out / "summary.json", summary)
        return summary


def monitor_counts(monitor_keys: dict[str, dict[str, int]], robot: str) -> dict[str, dict[str, int]]:
    """Per direction, what the monitor counted on robot ``robot``'s (``r0``) tx and rx keys."""
    counts = {}
    for direction in DIRECTIONS:
        tx = monitor_keys.get(f"{robot}/{direction}/tx", {"messages": 0, "bytes": 0})
        rx = monitor_keys.get(f"{robot}/{direction}/rx", {"messages": 0, "bytes": 0})
        counts[direction] = {"sent": tx["messages"], "delivered": rx["messages"],
                             "dropped": tx["messages"] - rx["messages"], "bytes": tx["bytes"],
                             "bytes_delivered": rx["bytes"]}
    return counts


def distributed_summary(run_id: str, config: ScenarioConfig, seed: int, clock: str, wall_s: float,
                        metrics: Metrics, reports: dict[str, dict[str, Any]],
                        replayed_fates: Path | None = None) -> DistributedSummary:
    """The summary of a distributed run from the processes' final reports (by role)."""
    relay_links = reports["relay"]["links"]
    monitor = monitor_counts(reports["monitor"]["keys"], "r0")
    links = {direction: {"relay": relay_links[direction], "monitor": monitor[direction]} for direction in DIRECTIONS}
    # The loop's receivers count alike in process and here (ncs.loop.plant_side, controller_side).
    receivers = Receivers(controller=reports["controller"]["receiver"], plant=reports["plant"]["receiver"])
    return DistributedSummary(
        kind="run", run_id=run_id, clock=clock, **run_identity(config, seed), created=now(), wall_s=wall_s,
        **metrics.as_dict(),
        messages=messages_of({d: links[d]["monitor"]["sent"] for d in DIRECTIONS}),
        links=links, receivers=receivers,
        latency_ms=reports["plant"].get("latency_ms"), tick_lateness_ms=reports["plant"].get("tick_lateness_ms"),
        kept_up=kept_up(reports["plant"].get("tick_lateness_ms"), config.dt),
        replayed_fates=None if replayed_fates is None else str(Path(replayed_fates).resolve()), processes=reports)


def run_distributed(request: RunRequest, progress: Any = None,
                    orchestrator: Orchestrator | None = None) -> dict[str, Any]:
    """Run one distributed experiment; SIGINT/SIGTERM end it cleanly (children included).

    ``orchestrator``: one made already (e.g. :class:`ncs.runtime.attach.AttachedRun`), else a new one.
    """
    orchestrator = orchestrator or Orchestrator(request, progress)

    def _interrupt(signum: int, _frame: Any) -> None:
        raise Interrupted(signum)

    previous = {sig: signal.signal(sig, _interrupt) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        return orchestrator.execute()
    finally:
        orchestrator.terminate()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
