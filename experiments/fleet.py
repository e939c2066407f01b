"""Fleet runs in process: their summary, their run directory, and the figures a sweep reads of any run.

``ncs simulate --robots N --out DIR`` (N > 1) writes ``config.toml`` (the resolved scenario,
``[fleet]`` included), ``robots/r<i>/trace.csv`` (each robot's trace, the columns of a single
run's ``trace.csv``) with ``robots/r<i>/config.toml`` (the scenario that robot ran, its ``[fleet]`` the fleet's, so that
``ncs plot DIR/robots/r<i>`` draws it) and ``summary.json`` last (a
:class:`~loop.summary.FleetSummary`).

:func:`headline` reads the same figures from a single run's summary and a fleet's, so that a
sweep over ``fleet.robots`` can put N = 1 and N > 1 in one table.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ncs.config.scenario import ScenarioConfig
from ncs.experiments.rundir import SUMMARY, TraceBlocks, recording_status, write_config
from ncs.loop.fleet import FleetRun, simulate_fleet
from ncs.loop.metrics import compute_metrics
from ncs.loop.summary import (
    DIRECTIONS,
    FleetSummary,
    Receivers,
    dump,
    kept_up,
    messages_of,
    now,
    run_identity,
)
from ncs.loop.tracefile import write_json_atomic

#: Told (simulated time s, events so far over the fleet) after every step.
FleetProgress = Callable[[float, int], None]


def robot_records(run: FleetRun, extras: list[dict[str, Any]] | None = None) -> list[dict[str, Any]]:
    """The ``robots`` list of a fleet summary: each robot's metrics, link counts and receivers.

    ``extras``: per robot, what a distributed run adds (``monitor``: the monitor's counts per
    direction; realtime: ``latency_ms``, ``tick_lateness_ms``), and ``trace_figures`` where its
    trace's figures were computed already (``n_updates``, ``iae_ss``, ``iac_ss``,
    ``in_ultimate_set``, ``ultimate_set_violation``: then its ``trace`` is not read).
    """
    records = []
    for robot, (result, scenario) in enumerate(zip(run.robots, run.scenarios, strict=True)):
        extra = dict(extras[robot]) if extras is not None else {}
        given = extra.pop("trace_figures", None)
        diverged = run.diverged.get(robot)
        n_updates = given["n_updates"] if given is not None else int(np.count_nonzero(result.trace.transmit))
        if diverged is not None:
            figures = {"iae_ss": None, "iac_ss": None, "in_ultimate_set": False, "ultimate_set_violation": None,
                       "diverged_at_s": diverged[0]}
        elif given is not None:
            figures = {k: given[k] for k in ("iae_ss", "iac_ss", "in_ultimate_set", "ultimate_set_violation")}
            figures["diverged_at_s"] = None
        else:
            metrics = compute_metrics(result.trace, scenario)
            figures = {"iae_ss": metrics.iae_ss, "iac_ss": metrics.iac_ss,
                       "in_ultimate_set": metrics.in_ultimate_set,
                       "ultimate_set_violation": metrics.ultimate_set_violation, "diverged_at_s": None}
        links = {d: {k: result.links[d][k] for k in ("sent", "delivered", "dropped", "drops_by_cause")}
                 for d in DIRECTIONS}
        records.append({"robot": robot, "trigger": scenario.trigger.kind, "law": scenario.controller.law,
                        "n_updates": n_updates, **figures, **links, "receivers": Receivers(**result.receivers)})
        records[-1].update(extra)
    return records


def fleet_block(records: list[dict[str, Any]], dt: float) -> dict[str, Any]:
    """The ``fleet`` block of a fleet summary from its ``robots`` records."""
    def per_direction(counter: str) -> dict[str, int]:
        return {d: sum(r[d][counter] for r in records) for d in DIRECTIONS}

    finished = [r for r in records if r["diverged_at_s"] is None]
    diverged = sorted((r for r in records if r["diverged_at_s"] is not None), key=lambda r: r["diverged_at_s"])
    worst = diverged[0] if diverged else max(records, key=lambda r: r["iae_ss"])
    inside = sum(1 for r in records if r["in_ultimate_set"])
    return {
        "robots": len(records),
        "total": {"n_updates": sum(r["n_updates"] for r in records), "sent": messages_of(per_direction("sent")),
                  "delivered": messages_of(per_direction("delivered")),
                  "dropped": messages_of(per_direction("dropped"))},
        "mean": {"n_updates": float(np.mean([r["n_updates"] for r in records])),
                 "iae_ss": float(np.mean([r["iae_ss"] for r in finished])) if finished else None,
                 "iac_ss": float(np.mean([r["iac_ss"] for r in finished])) if finished else None},
        "worst": {"robot": worst["robot"], "iae_ss": worst["iae_ss"], "in_ultimate_set": worst["in_ultimate_set"],
                  "diverged_at_s": worst["diverged_at_s"]},
        "in_ultimate_set": inside,
        "all_in_ultimate_set": inside == len(records),
        "diverged": len(diverged),
        **({"timing": worst_timing(records, dt)} if records and records[0].get("tick_lateness_ms") else {}),
    }


def worst_timing(records: list[dict[str, Any]], dt: float) -> dict[str, Any]:
    """A realtime fleet's worst robots: by p99 tick lateness, and by p99 measurement-to-command latency;
    and whether the latest robot kept the loop's pace (:func:`loop.summary.kept_up`, period ``dt`` s)."""
    def worst(key: str) -> dict[str, Any] | None:
        timed = [r for r in records if (r.get(key) or {}).get("p99") is not None]
        if not timed:
            return None
        robot = max(timed, key=lambda r: r[key]["p99"])
        return {"robot": robot["robot"], "p50": robot[key]["p50"], "p99": robot[key]["p99"]}

    latest = worst("tick_lateness_ms")
    return {"tick_lateness_ms": latest, "latency_ms": worst("latency_ms"), "kept_up": kept_up(latest, dt)}


def fleet_summary(config: ScenarioConfig, seed: int, run: FleetRun, wall_s: float, run_id: str,
                  clock: str = "in-process", **distributed: Any) -> dict[str, Any]:
    """The :class:`~loop.summary.FleetSummary` of ``run``, as plain JSON (what ``summary.json`` holds).

    A distributed run's ``clock`` is its own, and ``distributed`` gives ``extras`` (per robot,
    what :func:`robot_records` adds) and ``processes`` (each process's report).
    """
    records = robot_records(run, distributed.pop("extras", None))
    return dump(FleetSummary(kind="fleet", clock=clock, run_id=run_id, **run_identity(config, seed),
                             created=now(),
                             wall_s=wall_s, n_samples=config.n_samples, robots=records,
                             fleet=fleet_block(records, config.dt), channel=run.channels, **distributed))


def simulate_fleet_to_dir(config: ScenarioConfig, seed: int, out: Path | None,
                          progress: FleetProgress | None = None) -> tuple[FleetRun, dict[str, Any]]:
    """Run :func:`loop.fleet.simulate_fleet`, writing a fleet run directory when ``out`` is given.

    Returns the run and its summary.
    """
    if out is None:
        return _simulate_fleet(config, seed, None, progress)
    out.mkdir(parents=True, exist_ok=True)
    (out / SUMMARY).unlink(missing_ok=True)  # a stale summary would make the directory look finished
    write_config(out, config)
    with recording_status(out, kind="fleet", clock="in-process", seed=seed):
        return _simulate_fleet(config, seed, out, progress)


def _simulate_fleet(config: ScenarioConfig, seed: int, out: Path | None,
                    progress: FleetProgress | None) -> tuple[FleetRun, dict[str, Any]]:
    traces: list[TraceBlocks] = []
    if out is not None:  # each robot's trace is written as the run goes, as a single run's
        for robot in range(config.fleet.robots):
            folder = out / "robots" / f"r{robot}"
            write_config(folder, config.robot_scenario(robot))  # the robot's own scenario: ncs plot reads it
            traces.append(TraceBlocks(folder / "trace.csv", config.robot_scenario(robot)))
    started = time.perf_counter()
    try:
        run = simulate_fleet(config, seed, progress, traces or None)
    except BaseException:
        for trace in traces:
            trace.close()
        raise
    wall = time.perf_counter() - started
    summary = fleet_summary(config, seed, run, wall, out.name if out is not None else "in-process")
    if out is not None:
        for trace, result in zip(traces, run.robots, strict=True):
            trace.finish(result.trace)
        write_json_atomic(out / SUMMARY, summary)
    return run, summary


def _channel_utilization(summary: dict[str, Any]) -> float | None:
    channels = summary.get("channel") or {}
    return max((c["utilization"] for c in channels.values()), default=None)


def headline(summary: dict[str, Any]) -> dict[str, Any]:
    """The figures a sweep tabulates, from a single run's summary or a fleet's.

    ``n_updates``, ``iae_ss`` and ``iac_ss`` are the means over the robots (IAE_ss and IAC_ss
    over those that did not diverge); ``worst_iae_ss`` is the worst robot's (inf when one
    diverged); ``in_ultimate_set`` whether every robot stays in Proposition 1's set;
    ``messages`` and ``dropped`` are totals over both directions of every robot;
    ``utilization`` that of the busiest channel (None without a channel).
    """
    if summary.get("kind") == "fleet":
        fleet = summary["fleet"]
        worst = fleet["worst"]["iae_ss"]
        return {"robots": fleet["robots"], "n_updates": fleet["mean"]["n_updates"], "iae_ss": fleet["mean"]["iae_ss"],
                "iac_ss": fleet["mean"]["iac_ss"], "wall_s": summary["wall_s"],
                "worst_iae_ss": math.inf if worst is None else worst,
                "in_ultimate_set": fleet["all_in_ultimate_set"], "diverged": fleet["diverged"],
                "messages": fleet["total"]["sent"]["total"], "dropped": fleet["total"]["dropped"]["total"],
                "utilization": _channel_utilization(summary)}
    links = summary.get("links", {})
    dropped = sum(next(iter(sides.values()))["dropped"] for sides in links.values())
    return {"robots": 1, "n_updates": summary.get("n_updates"), "iae_ss": summary.get("iae_ss"),
            "iac_ss": summary.get("iac_ss"), "wall_s": summary.get("wall_s"), "worst_iae_ss": summary.get("iae_ss"),
            "in_ultimate_set": summary.get("in_ultimate_set"), "diverged": 0,
            "messages": (summary.get("messages") or {}).get("total"), "dropped": dropped,
            "utilization": _channel_utilization(summary)}
