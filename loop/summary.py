"""One schema for every run's summary: ``summary.json``, ``compare.json`` and the ``--json`` outputs.

``ncs simulate`` (in process), ``ncs run`` (plant, controller, relay and monitor as processes)
and ``ncs compare`` (two runs) all write and print objects of this module's models, told
apart by ``kind``: :class:`SimulateSummary`, :class:`DistributedSummary` and
:class:`CompareSummary`; ``ncs simulate --robots N`` with N > 1 writes a :class:`FleetSummary`.
Every object carries ``schema_version``; a change that renames,
removes or retypes a field raises it. ``docs/summary.md`` documents every field, and
``docs/summary.schema.json`` is the JSON Schema of :data:`Summary`, written by

    python -m ncs.loop.summary docs/summary.schema.json

(``tests/test_summary_schema.py`` checks that the committed file equals the models' schema).

The link counters are keyed by what produced them: ``emulator`` for the in-process network
(the same event queue and link models as the relay, but no relay process), ``relay`` and
``monitor`` for a distributed run. ``messages`` counts what was put on the data plane: the
emulator's offers in process, the monitor's count of the tx keys in a distributed run.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Mapping
from datetime import datetime
from pathlib import Path
from typing import Annotated, Any, Generic, Literal, TypeVar

from pydantic import AwareDatetime, BaseModel, BeforeValidator, ConfigDict, Field, NonNegativeInt, TypeAdapter

from ncs.config.scenario import ScenarioConfig

SCHEMA_VERSION = 1
SCHEMA_ID = f"ncs.summary/{SCHEMA_VERSION}"
DIRECTIONS = ("uplink", "downlink")
LinkT = TypeVar("LinkT")


def _nan_to_none(value: Any) -> Any:
    """JSON has no NaN: a statistic of nothing (e.g. inter-event times of one event) is null."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


#: A float that is null when there is nothing to compute it from.
OptionalFloat = Annotated[float | None, BeforeValidator(_nan_to_none)]


class _Record(BaseModel):
    """Strict: a key the schema does not document is an error, not silently kept."""

    model_config = ConfigDict(extra="forbid", frozen=True)


# -- parts ---------------------------------------------------------------------------------
class Stats(_Record):
    """Order statistics of a sample (all null when it is empty)."""

    p50: OptionalFloat = Field(description="Median.")
    p99: OptionalFloat = Field(description="99th percentile.")
    max: OptionalFloat = Field(description="Largest value.")
    mean: OptionalFloat = Field(description="Mean.")
    n: NonNegativeInt = Field(description="Number of values.")


class QueueDelay(_Record):
    mean: float = Field(description="Mean time a message waited in the link's queue (ms).")
    max: float = Field(description="Longest wait in the link's queue (ms).")


class LinkModelCounters(_Record):
    """What one link model did, counted where fates are decided (the emulator or the relay)."""

    sent: NonNegativeInt = Field(description="Messages offered to the link.")
    delivered: NonNegativeInt = Field(description="Copies delivered (duplicates included).")
    dropped: NonNegativeInt = Field(description="Messages the link dropped (loss, queue, outage).")
    duplicated: NonNegativeInt = Field(description="Extra copies made by duplication.")
    reordered: NonNegativeInt = Field(description="Copies delivered after a later-sent message.")
    corrupted: NonNegativeInt = Field(description="Messages forwarded with flipped bits.")
    rejected: NonNegativeInt = Field(description="Frames the relay could not decode on the tx side (0 in process).")
    bytes: NonNegativeInt = Field(description="Bytes offered (frame sizes, B).")
    in_flight: NonNegativeInt = Field(description="Copies not delivered when the run ended.")
    bytes_delivered: NonNegativeInt = Field(description="Bytes delivered (B).")
    drops_by_cause: dict[str, NonNegativeInt] = Field(
        description="Messages lost to the loop by cause: loss, queue, outage, corruption, collision.")
    queue_delay_ms: QueueDelay = Field(description="Queueing delay in the link (ms).")


class MonitorCounters(_Record):
    """What the passive monitor saw on the data-plane keys of one direction."""

    sent: NonNegativeInt = Field(description="Messages seen on the tx key.")
    delivered: NonNegativeInt = Field(description="Messages seen on the rx key.")
    dropped: int = Field(description="sent − delivered: includes messages in flight at the end; "
                                     "negative when duplicates outnumber losses.")
    bytes: NonNegativeInt = Field(description="Bytes seen on the tx key (B).")
    bytes_delivered: NonNegativeInt = Field(description="Bytes seen on the rx key (B).")


class _Directions(_Record, Generic[LinkT]):
    """One ``LinkT`` per direction of the loop."""

    uplink: LinkT = Field(description="Plant → controller (measurements).")
    downlink: LinkT = Field(description="Controller → plant (commands).")


class InProcessLink(_Record):
    emulator: LinkModelCounters = Field(description="The in-process network emulator's counters.")


class InProcessLinks(_Directions[InProcessLink]):
    pass


class DistributedLink(_Record):
    relay: LinkModelCounters = Field(description="The relay's counters.")
    monitor: MonitorCounters = Field(description="The monitor's independent counts.")


class DistributedLinks(_Directions[DistributedLink]):
    pass


class Messages(_Record):
    """Messages put on the data plane, per direction."""

    uplink: NonNegativeInt = Field(description="Measurements sent.")
    downlink: NonNegativeInt = Field(description="Commands sent.")
    total: NonNegativeInt = Field(description="uplink + downlink.")


class ControllerReceiver(_Record):
    received: NonNegativeInt = Field(description="Measurements delivered that passed validation.")
    used: NonNegativeInt = Field(description="Measurements the law updated on (one command each).")
    stale: NonNegativeInt = Field(description="Measurements not newer than the last used (dropped).")
    rejected: NonNegativeInt = Field(description="Measurements that failed validation (e.g. corrupted).")


class PlantReceiver(_Record):
    received: NonNegativeInt = Field(description="Commands delivered that passed validation.")
    applied: NonNegativeInt = Field(description="Commands applied to the robot.")
    stale: NonNegativeInt = Field(description="Commands answering an older measurement than one applied.")
    rejected: NonNegativeInt = Field(description="Commands that failed validation (e.g. corrupted).")


class Receivers(_Record):
    controller: ControllerReceiver = Field(description="The uplink's receiver.")
    plant: PlantReceiver = Field(description="The downlink's receiver.")


class ChannelDelay(_Record):
    mean: float = Field(description="Mean time from a frame's arrival at the channel to its last bit (ms).")
    max: float = Field(description="Longest such time (ms).")


class ChannelQueue(_Record):
    mean: float = Field(description="Time-averaged number of frames the channel held (waiting or sending).")
    max: NonNegativeInt = Field(description="Most frames the channel held at once.")


class ChannelCounters(_Record):
    """What one shared channel did (network.medium.ChannelStats), over [0, T]."""

    access: Literal["fifo", "csma", "aloha"] = Field(description="Access method of the channel.")
    rate_bps: float = Field(description="Bit rate of the medium (bit/s).")
    stations: NonNegativeInt = Field(description="Stations that sent on it (one FIFO counts as none).")
    frames: NonNegativeInt = Field(description="Messages offered to the channel (a duplicate's copies are one frame).")
    delivered: NonNegativeInt = Field(description="Frames sent successfully.")
    dropped: NonNegativeInt = Field(description="Frames dropped by the channel.")
    drops_by_cause: dict[str, NonNegativeInt] = Field(
        description="Frames dropped by cause: queue (tail drop), collision (too many attempts).")
    attempts: NonNegativeInt = Field(description="Transmissions, retries included.")
    collisions: NonNegativeInt = Field(description="Collision events (two or more transmissions overlapping).")
    collided: NonNegativeInt = Field(description="Transmissions lost to collisions.")
    busy_s: float = Field(description="Time the medium carried a signal: frames, ACKs, collisions (s).")
    utilization: float = Field(description="busy_s / T.")
    throughput_bps: float = Field(description="Bits of frames sent successfully (size + overhead, every copy) per s.")
    access_delay_ms: ChannelDelay = Field(description="Arrival to last bit of frames sent (ms).")
    queue_length: ChannelQueue = Field(description="Frames held by the channel.")
    window_s: float = Field(description="Width of the bins of the series (s).")
    utilization_series: list[float] = Field(description="Utilization per bin of window_s, from t = 0.")
    queue_length_series: list[float] = Field(description="Time-averaged frames held per bin of window_s.")


# -- fleets --------------------------------------------------------------------------------------
class RobotLink(_Record):
    """One direction of one robot's link, as the emulator counted it."""

    sent: NonNegativeInt = Field(description="Messages offered to the link.")
    delivered: NonNegativeInt = Field(description="Copies delivered.")
    dropped: NonNegativeInt = Field(description="Messages dropped (loss, queue, outage, collision).")
    drops_by_cause: dict[str, NonNegativeInt] = Field(description="Messages lost to the loop by cause.")


class RobotSummary(_Record):
    """One robot of a fleet."""

    robot: NonNegativeInt = Field(description="The robot's number (r0, r1, …).")
    trigger: str = Field(description="Its trigger kind ([fleet.robot.rN] may change it).")
    law: str = Field(description="Its control law.")
    n_updates: NonNegativeInt = Field(description="N_up: samples it transmitted.")
    iae_ss: OptionalFloat = Field(description="IAE_ss; null when its loop diverged.")
    iac_ss: OptionalFloat = Field(description="IAC_ss; null when its loop diverged.")
    in_ultimate_set: bool = Field(
        description="Whether its second half stays in Proposition 1's set (false if diverged).")
    ultimate_set_violation: OptionalFloat = Field(description="Largest excess over that set; null when diverged.")
    diverged_at_s: OptionalFloat = Field(description="When its loop diverged and stopped (s); null when it did not.")
    uplink: RobotLink = Field(description="Its uplink (measurements).")
    downlink: RobotLink = Field(description="Its downlink (commands).")
    receivers: Receivers = Field(description="What its two sides did with what they received.")
    monitor: dict[str, MonitorCounters] | None = Field(
        None, description="A distributed run's: per direction, what the monitor counted on the robot's keys.")
    latency_ms: Stats | None = Field(
        None, description="Realtime: measurement-to-command latency at its plant (ms, wall).")
    tick_lateness_ms: Stats | None = Field(
        None, description="Realtime: how late its samples left after their deadlines t0 + k·dt (ms).")


class FleetTotals(_Record):
    n_updates: NonNegativeInt = Field(description="Control updates of all robots.")
    sent: Messages = Field(description="Messages offered to the links, per direction.")
    delivered: Messages = Field(description="Copies delivered, per direction.")
    dropped: Messages = Field(description="Messages dropped, per direction.")


class FleetMeans(_Record):
    n_updates: float = Field(description="Mean N_up over all robots.")
    iae_ss: OptionalFloat = Field(description="Mean IAE_ss over the robots that did not diverge (null: none).")
    iac_ss: OptionalFloat = Field(description="Mean IAC_ss over the robots that did not diverge (null: none).")


class WorstRobot(_Record):
    robot: NonNegativeInt = Field(
        description="The robot with the largest IAE_ss (a diverged one first, earliest first).")
    iae_ss: OptionalFloat = Field(description="Its IAE_ss (null: diverged).")
    in_ultimate_set: bool = Field(description="Whether it stays in Proposition 1's set.")
    diverged_at_s: OptionalFloat = Field(description="When it diverged (s), null when it did not.")


KEPT_UP = ("Realtime: whether the machine kept the loop's pace, the plant's tick lateness p99 within one "
           "sample period dt; false: its latencies and tracking measure the machine's load, not the network")


def kept_up(tick_lateness_ms: Mapping[str, Any] | None, dt: float) -> bool | None:
    """Whether a realtime loop kept its pace: at the 99th percentile its samples left within one
    sample period ``dt`` (s) of their deadlines t0 + k·dt. None without lateness (lockstep, in process).

    A plant a whole period late at p99 ran its samples when the machine let it, not at its rate:
    what such a run says of latencies and tracking is about the machine's load, not the network.
    """
    p99 = (tick_lateness_ms or {}).get("p99")
    return None if p99 is None else bool(p99 <= dt * 1e3)


class WorstTiming(_Record):
    """The robot of a realtime fleet with the worst value of one timing statistic."""

    robot: NonNegativeInt = Field(description="The robot.")
    p50: OptionalFloat = Field(description="Its median (ms).")
    p99: OptionalFloat = Field(description="Its 99th percentile (ms), the statistic that ranks the robots.")


class FleetTiming(_Record):
    """A realtime fleet's worst robots."""

    tick_lateness_ms: WorstTiming = Field(description="The robot whose samples were latest (by p99).")
    latency_ms: WorstTiming | None = Field(
        description="The robot with the slowest measurement-to-command latency (by p99); null: no command came.")
    kept_up: bool | None = Field(None, description=KEPT_UP + " (the latest robot's)")


class FleetBlock(_Record):
    """The fleet as a whole."""

    robots: NonNegativeInt = Field(description="Number of robots N.")
    total: FleetTotals = Field(description="Totals over the robots.")
    mean: FleetMeans = Field(description="Means over the robots.")
    worst: WorstRobot = Field(description="The worst robot.")
    in_ultimate_set: NonNegativeInt = Field(description="Robots that stay in Proposition 1's set.")
    all_in_ultimate_set: bool = Field(description="Whether every robot does.")
    diverged: NonNegativeInt = Field(description="Robots whose loop diverged.")
    timing: FleetTiming | None = Field(None, description="Realtime (ncs run): the worst robots' timing.")


# -- summaries -----------------------------------------------------------------------------
class _RunSummary(_Record):
    """Identity, metrics and counters of one run (the fields every run has)."""

    schema_version: Literal[1] = Field(description="Version of this schema.")
    run_id: str = Field(description="The run's id: its directory's path under runs/ (the directory's name "
                                    "elsewhere; in-process without --out).")
    seed: int = Field(description="Disturbance and network seed.")
    trigger: str = Field(description="Trigger kind (event, time, relative, periodic).")
    law: str = Field(description="Control law (cl_smc, smc, kanayama).")
    duration_s: float = Field(description="Simulated duration T (s).")
    dt: float = Field(description="Sampling period (s).")
    network_profile: str | None = Field(description="The network profile the scenario named, null for none.")
    created: AwareDatetime = Field(description="When the summary was made (ISO 8601 with offset).")
    wall_s: float = Field(description="Wall-clock time of the closed loop (s).")
    # Metrics (loop.metrics.Metrics), at top level: ncs ls, ncs show and sweeps read them.
    n_updates: NonNegativeInt = Field(description="N_up: samples transmitted (control updates).")
    n_samples: NonNegativeInt = Field(description="Samples t_0 … t_N.")
    reduction: float = Field(description="1 − n_updates / n_samples.")
    iae_ss: float = Field(description="IAE_ss = ∫_{T/2}^{T} ‖e‖ dt.")
    iac_ss: float = Field(description="IAC_ss = ∫_{T/2}^{T} ‖u‖ dt.")
    min_inter_event_s: OptionalFloat = Field(description="Shortest time between events (s); null below 2 events.")
    mean_inter_event_s: OptionalFloat = Field(description="Mean time between events (s); null below 2 events.")
    in_ultimate_set: bool = Field(description="Whether the second half stays in Proposition 1's set.")
    ultimate_set_violation: float = Field(description="Largest excess over that set (0 when inside).")
    final_w_norm: float = Field(description="‖Ŵ‖ at the end.")
    final_rho: float = Field(description="ϱ̂ at the end.")
    max_w_norm: float = Field(description="Largest ‖Ŵ‖.")
    max_rho: float = Field(description="Largest ϱ̂.")
    messages: Messages = Field(description="Messages on the data plane.")
    receivers: Receivers = Field(description="What each side did with what it received.")
    out: str | None = Field(None, description="The run directory (--json output only; null without --out).")


class SimulateSummary(_RunSummary):
    """``ncs simulate``: the closed loop in one process, through the in-process network emulator."""

    kind: Literal["simulate"] = Field(description="What produced the summary.")
    clock: Literal["in-process"] = Field(description="Simulated time in one process.")
    links: InProcessLinks = Field(description="Per direction, the emulator's counters.")
    channel: dict[str, ChannelCounters] | None = Field(
        None, description="Each shared channel's counters, by name; absent when the network has no channel.")


class FleetSummary(_Record):
    """``ncs simulate --robots N`` (N > 1): N closed loops in one process over one network."""

    schema_version: Literal[1] = Field(description="Version of this schema.")
    kind: Literal["fleet"] = Field(description="What produced the summary.")
    clock: Literal["in-process", "lockstep", "realtime"] = Field(
        description="Simulated time in one process (ncs simulate), or a distributed run's clock (ncs run).")
    run_id: str = Field(description="The run's id (the directory name, or in-process without --out).")
    seed: int = Field(description="Disturbance and network seed.")
    trigger: str = Field(description="The scenario's trigger kind (each robot's is in robots).")
    law: str = Field(description="The scenario's control law (each robot's is in robots).")
    duration_s: float = Field(description="Simulated duration T (s).")
    dt: float = Field(description="Sampling period (s).")
    network_profile: str | None = Field(description="The network profile the scenario named, null for none.")
    created: AwareDatetime = Field(description="When the summary was made (ISO 8601 with offset).")
    wall_s: float = Field(description="Wall-clock time of the fleet's simulation (s).")
    n_samples: NonNegativeInt = Field(description="Samples t_0 … t_N of each robot.")
    robots: list[RobotSummary] = Field(description="Each robot, in order.")
    fleet: FleetBlock = Field(description="Totals, means and the worst robot.")
    channel: dict[str, ChannelCounters] = Field(description="Each shared channel's counters, by name.")
    out: str | None = Field(None, description="The run directory (--json output only; null without --out).")
    processes: dict[str, dict[str, Any]] | None = Field(
        None, description="A distributed run's: each process's final report, by name (plant-w0, relay, …), "
                          "and the orchestrator's (what it refused on the status keys, by cause).")


class DistributedSummary(_RunSummary):
    """``ncs run``: plant, controller, relay and monitor as processes over Zenoh."""

    kind: Literal["run"] = Field(description="What produced the summary.")
    clock: Literal["lockstep", "realtime"] = Field(description="Lockstep simulated time or wall-clock time.")
    links: DistributedLinks = Field(description="Per direction, the relay's and the monitor's counters.")
    latency_ms: Stats | None = Field(None, description="Measurement-to-command latency at the plant (ms, wall).")
    tick_lateness_ms: Stats | None = Field(None, description="Lateness of the plant's ticks (ms; realtime only).")
    kept_up: bool | None = Field(None, description=KEPT_UP + "; null in lockstep")
    replayed_fates: str | None = Field(
        None, description="The fate log the relay replayed (--replay-fates), null for none: every message's fate "
                          "was then the log's, whatever network_profile and config.toml say.")
    processes: dict[str, dict[str, Any]] | None = Field(
        None, description="Each process's own final report, by role (free-form), and the orchestrator's "
                          "(what it refused on the status keys, by cause).")


class CompareSummary(_Record):
    """``ncs compare``: an event- and a time-triggered run, same seed and network."""

    schema_version: Literal[1] = Field(description="Version of this schema.")
    kind: Literal["compare"] = Field(description="What produced the summary.")
    created: AwareDatetime = Field(description="When the summary was made (ISO 8601 with offset).")
    reduction: OptionalFloat = Field(
        description="1 − messages(event) / messages(time), both directions, as the monitor counted.")
    event: DistributedSummary | FleetSummary = Field(
        discriminator="kind", description="The event-triggered run (a fleet's with --robots N).")
    time: DistributedSummary | FleetSummary = Field(
        discriminator="kind", description="The time-triggered run (a fleet's with --robots N).")
    out: str | None = Field(None, description="The compare directory.")


#: Any summary: the kind says which.
Summary = Annotated[SimulateSummary | DistributedSummary | CompareSummary | FleetSummary, Field(discriminator="kind")]
SUMMARY_ADAPTER: TypeAdapter[SimulateSummary | DistributedSummary | CompareSummary | FleetSummary] = \
    TypeAdapter(Summary)


# -- making and reading them ------------------------------------------------------------------
def now() -> datetime:
    """The current local time with its UTC offset, to the second."""
    return datetime.now().astimezone().replace(microsecond=0)


def run_identity(config: ScenarioConfig, seed: int) -> dict[str, Any]:
    """The scenario's identity fields of a summary, and its version."""
    return {"schema_version": SCHEMA_VERSION, "seed": seed, "trigger": config.trigger.kind,
            "law": config.controller.law, "duration_s": config.duration, "dt": config.dt,
            "network_profile": config.network.profile or None}


def messages_of(sent: Mapping[str, int]) -> Messages:
    """``messages`` from the number sent per direction."""
    return Messages(uplink=sent["uplink"], downlink=sent["downlink"], total=sent["uplink"] + sent["downlink"])


def dump(summary: BaseModel) -> dict[str, Any]:
    """A summary as plain JSON values: what ``summary.json`` holds (no ``out``: a directory can move).

    A single run's ``channel`` is left out when the network has none, so that such a run's
    summary is what it was before channels were counted.
    """
    exclude = {"out"}
    if isinstance(summary, SimulateSummary) and summary.channel is None:
        exclude.add("channel")
    return summary.model_dump(mode="json", exclude=exclude)


def parse_summary(payload: Mapping[str, Any] | str | bytes
                  ) -> SimulateSummary | DistributedSummary | CompareSummary | FleetSummary:
    """Validate a summary (a JSON text, strictly, or a decoded object); raises pydantic's ValidationError."""
    if isinstance(payload, str | bytes):
        return SUMMARY_ADAPTER.validate_json(payload, strict=True)
    return SUMMARY_ADAPTER.validate_python(payload)


def json_schema() -> dict[str, Any]:
    """The JSON Schema of every summary."""
    schema = SUMMARY_ADAPTER.json_schema()
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", "$id": SCHEMA_ID,
            "title": "ncs run summary",
            "description": "summary.json, compare.json and the --json output of ncs simulate, run and compare "
                           "(docs/summary.md).",
            **schema}


def json_schema_text() -> str:
    """:func:`json_schema` as the committed file holds it."""
    return json.dumps(json_schema(), indent=2, sort_keys=True, ensure_ascii=False) + "\n"


def main(argv: list[str]) -> int:
    """``python -m ncs.loop.summary [FILE]``: write the JSON Schema to FILE, or print it."""
    if len(argv) > 1:
        sys.stderr.write("usage: python -m ncs.loop.summary [FILE]\n")
        return 2
    if argv:
        Path(argv[0]).write_text(json_schema_text())
    else:
        sys.stdout.write(json_schema_text())
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
