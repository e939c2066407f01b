"""``ncs simulate --robots N`` for N > 1: the fleet run in one process, its tables and its JSON."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from rich.table import Table

from ncs.cli.output import UNITS, console, header, network_name, print_json
from ncs.cli.progress import simulation_progress
from ncs.config.scenario import ScenarioConfig
from ncs.experiments.fleet import simulate_fleet_to_dir
from ncs.experiments.records import format_cell
from ncs.experiments.rundir import run_ref


def robots_table(summary: dict[str, Any], command: str, network: str) -> Table:
    """One row per robot: its trigger, metrics and messages per direction (the relay's, in a distributed run).

    ``network`` names the network in the heading (:func:`ncs.cli.output.network_name`); the heading
    names what a single run's does (:func:`ncs.cli.output.scenario_heading`), in its order."""
    triggers = sorted({r["trigger"] for r in summary["robots"]}) or [summary["trigger"]]
    trigger = f"{triggers[0]} trigger" if len(triggers) == 1 else f"mixed triggers ({', '.join(triggers)})"
    table = Table(title=f"{command}: fleet of {summary['fleet']['robots']} robots, {trigger}, {summary['law']}, "
                        f"{summary['duration_s']:g} s, seed {summary['seed']}, {summary['clock']} clock, "
                        f"network {network}", title_justify="left")
    wire = bool(summary["robots"]) and summary["robots"][0].get("monitor") is not None
    timed = bool(summary["robots"]) and summary["robots"][0].get("tick_lateness_ms") is not None
    columns = ("robot", "trigger", "N_up", header("IAE_ss", UNITS["iae_ss"]), header("IAC_ss", UNITS["iac_ss"]),
               "in set", "up", "down",
               *(("wire up", "wire down") if wire else ()),
               *(("late p99 ms", "latency p50/p99 ms") if timed else ()), "diverged")
    for col in columns:
        table.add_column(col, justify="left" if col in ("robot", "trigger") else "right")
    for r in summary["robots"]:
        diverged = "–" if r["diverged_at_s"] is None else f"{r['diverged_at_s']:.2f} s"
        counts = [r[d] for d in ("uplink", "downlink")] + ([r["monitor"][d] for d in ("uplink", "downlink")]
                                                           if wire else [])
        table.add_row(f"r{r['robot']}", r["trigger"], str(r["n_updates"]), format_cell(r["iae_ss"]),
                      format_cell(r["iac_ss"]), format_cell(r["in_ultimate_set"]),
                      *("/".join(str(c[k]) for k in ("sent", "delivered", "dropped")) for c in counts),
                      *((format_cell(r["tick_lateness_ms"]["p99"]),
                         f"{format_cell(r['latency_ms']['p50'])}/{format_cell(r['latency_ms']['p99'])}")
                        if timed else ()),
                      diverged)
    table.caption = "up, down: messages sent/delivered/dropped on the uplink and the downlink" + (
        " (the relay's); wire: the monitor's count on the robot's keys" if wire else "")
    return table


def channel_table(summary: dict[str, Any]) -> Table:
    """One row per shared channel."""
    table = Table(title="Shared channels (over the run)")
    columns = ("channel", "frames", "sent", "dropped", "collisions", "busy", "queue", "delay ms")
    for col in columns:
        table.add_column(col, justify="left" if col == "channel" else "right")
    for name, c in summary["channel"].items():
        drops = ", ".join(f"{k} {v}" for k, v in c["drops_by_cause"].items()) or "0"
        table.add_row(f"{name} ({c['access']})", str(c["frames"]), str(c["delivered"]), drops, str(c["collisions"]),
                      f"{100 * c['utilization']:.1f} %",
                      f"{c['queue_length']['mean']:.2g}/{c['queue_length']['max']}",
                      f"{c['access_delay_ms']['mean']:.3g}")
    table.caption = ("busy: share of time the medium carried a signal; queue: frames held, mean/max; "
                     "delay: arrival to last bit")
    return table


def simulated_payload(to_dir: Callable[..., tuple[Any, dict[str, Any]]], scenario: ScenarioConfig, seed: int,
                      out: Path | None, as_json: bool) -> dict[str, Any] | None:
    """Run ``to_dir(scenario, seed, out, progress)`` under a progress bar; its summary to print as
    tables, or None once printed as JSON (``as_json``)."""
    with simulation_progress(scenario, console, enabled=not as_json) as progress:
        _, payload = to_dir(scenario, seed, out, progress)
    if out is not None:
        payload["out"] = str(out)
    if as_json:
        print_json(payload)
        return None
    return payload


def simulate_fleet_command(scenario: ScenarioConfig, seed: int, as_json: bool, out: Path | None) -> None:
    """Run the fleet of ``scenario`` and print its tables, or its summary with ``as_json``."""
    payload = simulated_payload(simulate_fleet_to_dir, scenario, seed, out, as_json)
    if payload is None:
        return
    print_fleet_run(payload, "ncs simulate", network_name(scenario))


def print_fleet_run(payload: dict[str, Any], command: str, network: str, show_hint: bool = True) -> None:
    """The tables and the closing line of a fleet run's summary (``payload["out"]``: its directory, if any;
    ``show_hint``: the closing line says how to show it again, as a single run's does)."""
    out = payload.get("out")
    console.print(robots_table(payload, command, network))
    if payload["channel"]:
        console.print(channel_table(payload))
    fleet = payload["fleet"]
    worst = fleet["worst"]
    console.print(f"fleet: N_up {fleet['total']['n_updates']} in all (mean {fleet['mean']['n_updates']:.1f}), "
                  f"mean IAE_ss {format_cell(fleet['mean']['iae_ss'])}, worst r{worst['robot']} "
                  f"{format_cell(worst['iae_ss'])}; {fleet['in_ultimate_set']} of {fleet['robots']} in "
                  f"Proposition 1's set, {fleet['diverged']} diverged; messages {fleet['total']['sent']['total']}, "
                  f"dropped {fleet['total']['dropped']['total']}; wall {payload['wall_s']:.2f} s"
                  + (f"; results in {out}" if out is not None else "")
                  + (f" (ncs show {run_ref(Path(out))})" if out is not None and show_hint else ""), soft_wrap=True)
    timing = fleet.get("timing")
    if timing:
        late, latency = timing["tick_lateness_ms"], timing["latency_ms"]
        console.print(f"worst robot (wall clock): tick lateness r{late['robot']} p50 {format_cell(late['p50'])} / "
                      f"p99 {format_cell(late['p99'])} ms"
                      + (f"; measurement → command latency r{latency['robot']} p50 {format_cell(latency['p50'])} / "
                         f"p99 {format_cell(latency['p99'])} ms" if latency else "; no command came back"))
