"""The capacity experiment: event- against time-triggered fleets on one shared Wi-Fi-like channel.

``python tools/capacity.py [--seeds 3] [--jobs 1] [--runs DIR] [--out docs/figures]`` runs

    ncs sweep fleet.robots=1,2,3,5,8,10,12,15,20,30,50 --trigger both --seeds 3 \\
        --set network.profile='"wifi-fleet"' --out DIR --json

(in process, 50 s, the paper's scenario for every robot; resumable like any ``ncs sweep``), then
reads every run's summary and writes

- ``capacity.png``: against the number of robots N, for both triggers, the mean and the worst
  robot's IAE_ss, the share of robots that stay in Proposition 1's set, the messages offered and
  delivered per second, the channel's utilization against the airtime the fleet asks for, the
  messages dropped by cause and the channel's access delay;
- ``capacity.md`` and ``capacity.csv``: the same numbers per (trigger, N), and for each trigger
  the largest N at which every robot of every seed stays in the set and the smallest N at which one
  leaves it.

The channel is the ``wifi-fleet`` profile: IEEE 802.11 DCF (CSMA/CA) at 1 Mbit/s, every robot's
uplink a station, every downlink sent by the access point (docs/fleet.md).
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np

from ncs.experiments.plots import save_figure
from ncs.experiments.records import write_records_csv

ROOT = Path(__file__).resolve().parent.parent
ROBOTS = (1, 2, 3, 5, 8, 10, 12, 15, 20, 30, 50)
TRIGGERS = ("event", "time")
LABELS = {"event": "event-triggered (λ trigger)", "time": "time-triggered (every 10 ms)"}
#: As in every other figure of the project (Fig. 4, the Pareto figures): event-triggered blue, time-triggered red.
COLORS = {"event": "C0", "time": "C3"}
PROFILE = "wifi-fleet"


def run_sweep(runs: Path, seeds: int, jobs: int, robots: tuple[int, ...]) -> list[dict]:
    """``ncs sweep`` over N × trigger × seed; each run's summary, with its seed and trigger."""
    command = [str(ROOT / ".venv" / "bin" / "ncs"), "sweep", "fleet.robots=" + ",".join(map(str, robots)),
               "--trigger", "both", "--seeds", str(seeds), "--jobs", str(jobs),
               "--set", f'network.profile="{PROFILE}"', "--out", str(runs), "--json",
               "--force"]  # the tool's own directory: another --seeds or N keeps the runs it shares
    print("running:", " ".join(command[1:]), file=sys.stderr, flush=True)
    subprocess.run(command, check=True, stdout=subprocess.DEVNULL)
    rows = json.loads((runs / "sweep.json").read_text())["runs"]
    return [{**row, "summary": json.loads((runs / row["run_id"] / "summary.json").read_text())} for row in rows]


def figures_of(summary: dict) -> dict:
    """One run's figures, whether it is a single robot's summary or a fleet's."""
    duration = summary["duration_s"]
    channel = summary["channel"]["air"]
    if summary["kind"] == "fleet":
        robots = summary["robots"]
        excess = [math.inf if r["ultimate_set_violation"] is None else r["ultimate_set_violation"] for r in robots]
        fleet = summary["fleet"]
        iae = [r["iae_ss"] for r in robots]
        sent, delivered = fleet["total"]["sent"]["total"], fleet["total"]["delivered"]["total"]
        n_updates = fleet["mean"]["n_updates"]
    else:
        robots = [{"iae_ss": summary["iae_ss"], "in_ultimate_set": summary["in_ultimate_set"],
                   "diverged_at_s": None}]
        excess = [summary["ultimate_set_violation"]]
        iae = [summary["iae_ss"]]
        sent = summary["messages"]["total"]
        delivered = sum(summary["links"][d]["emulator"]["delivered"] for d in ("uplink", "downlink"))
        n_updates = summary["n_updates"]
    finished = [v for v in iae if v is not None]
    drops = channel["drops_by_cause"]
    return {
        "robots": len(robots),
        "n_updates_mean": n_updates,
        "iae_mean": float(np.mean(finished)) if finished else math.nan,
        "iae_worst": math.inf if len(finished) < len(iae) else max(finished),
        "in_set": sum(bool(r["in_ultimate_set"]) for r in robots),
        "excess_worst": max(excess),
        "diverged": sum(r["diverged_at_s"] is not None for r in robots),
        "sent_per_s": sent / duration,
        "delivered_per_s": delivered / duration,
        "dropped_queue": drops.get("queue", 0),
        "dropped_collision": drops.get("collision", 0),
        "frames": channel["frames"],
        "utilization": channel["utilization"],
        "access_delay_ms": channel["access_delay_ms"]["mean"],
        "collisions": channel["collisions"],
    }


def statistics(rows: list[dict], robots: tuple[int, ...]) -> list[dict]:
    """One record per (trigger, N): means over the seeds, worst over seeds and robots."""
    records = []
    for trigger in TRIGGERS:
        for n in robots:
            runs = [figures_of(r["summary"]) for r in rows if r["trigger"] == trigger and r["fleet.robots"] == n]
            if not runs:
                raise SystemExit(f"{trigger}, N = {n}: expected runs in the sweep, got none")
            total = sum(run["robots"] for run in runs)
            iae_means = [run["iae_mean"] for run in runs if math.isfinite(run["iae_mean"])]
            frames = sum(run["frames"] for run in runs)
            records.append({
                "trigger": trigger, "robots": n, "n_seeds": len(runs),
                "n_updates_mean": float(np.mean([run["n_updates_mean"] for run in runs])),
                "iae_ss_mean": float(np.mean(iae_means)) if iae_means else math.nan,
                "iae_ss_worst": max(run["iae_worst"] for run in runs),
                "in_set_share": sum(run["in_set"] for run in runs) / total,
                "all_in_set": all(run["in_set"] == run["robots"] for run in runs),
                "excess_worst": max(run["excess_worst"] for run in runs),
                "diverged_share": sum(run["diverged"] for run in runs) / total,
                "sent_per_s": float(np.mean([run["sent_per_s"] for run in runs])),
                "delivered_per_s": float(np.mean([run["delivered_per_s"] for run in runs])),
                "dropped_queue_share": sum(run["dropped_queue"] for run in runs) / frames,
                "dropped_collision_share": sum(run["dropped_collision"] for run in runs) / frames,
                "utilization": float(np.mean([run["utilization"] for run in runs])),
                "access_delay_ms": float(np.mean([run["access_delay_ms"] for run in runs])),
                "collisions": float(np.mean([run["collisions"] for run in runs])),
            })
    single = {r["trigger"]: r for r in records if r["robots"] == 1}
    for record in records:  # the airtime N independent robots would ask for, from one robot's run
        record["demand"] = record["robots"] * single[record["trigger"]]["utilization"]
    return records


def thresholds(records: list[dict]) -> dict[str, dict]:
    """Per trigger: the largest N with every robot of every seed in the set, and the smallest N with one out."""
    out = {}
    for trigger in TRIGGERS:
        rows = sorted((r for r in records if r["trigger"] == trigger), key=lambda r: r["robots"])
        first_out = next((r["robots"] for r in rows if not r["all_in_set"]), None)
        last_in = max((r["robots"] for r in rows if r["all_in_set"] and (first_out is None or r["robots"] < first_out)),
                      default=None)
        out[trigger] = {"last_all_in_set": last_in, "first_out_of_set": first_out}
    return out


def _fmt(value: float, digits: int) -> str:
    if isinstance(value, float) and math.isinf(value):
        return "diverged"
    if isinstance(value, float) and math.isnan(value):
        return "–"
    return f"{value:.{digits}f}"


def _excess(value: float) -> str:
    if math.isinf(value):
        return "diverged"
    return "0" if value <= 0 else f"{value:.2g}"


def write_table(records: list[dict], limits: dict[str, dict], out: Path) -> None:
    write_records_csv(out / "capacity.csv", list(records[0]), records)
    n_seeds = records[0]["n_seeds"]
    head = ["trigger", "N", "N_up (mean)", "IAE_ss mean", "IAE_ss worst", "robots in set", "worst excess", "diverged",
            "messages/s offered", "delivered", "dropped: queue", "dropped: collision", "utilization",
            "airtime asked", "access delay ms"]
    lines = [f"Capacity of one shared 1 Mbit/s 802.11 DCF channel (profile `{PROFILE}`): N robots, each the "
             f"paper's loop (50 s, cl_smc, ε = 0.18), seeds 0–{n_seeds - 1}, in process. N_up, IAE_ss mean, "
             "messages, utilization and delay: means over the seeds (IAE_ss over the robots that did not diverge); "
             "IAE_ss worst: the worst robot of any seed; robots in set: the share of all robots of all seeds that "
             "stay in Proposition 1's set over 25–50 s; worst excess: the largest excess of any robot over that set "
             "(max of |x_e| − α/k1, |y_e| − α/c2, |θ_e| − α/c3 over 25–50 s; 0: inside; the bounds are 0.15 m, "
             "0.15 m, 0.136 rad); dropped: share of the frames offered to the channel; "
             "airtime asked: N × one robot's utilization (the load N independent robots would put on it).",
             "", "| " + " | ".join(head) + " |", "|---|" + "---:|" * (len(head) - 1)]
    for r in records:
        cells = [r["trigger"], str(r["robots"]), f"{r['n_updates_mean']:.1f}", _fmt(r["iae_ss_mean"], 3),
                 _fmt(r["iae_ss_worst"], 3), f"{100 * r['in_set_share']:.0f} %", _excess(r["excess_worst"]),
                 f"{100 * r['diverged_share']:.0f} %",
                 f"{r['sent_per_s']:.0f}", f"{r['delivered_per_s']:.0f}", f"{100 * r['dropped_queue_share']:.1f} %",
                 f"{100 * r['dropped_collision_share']:.2f} %", f"{100 * r['utilization']:.1f} %",
                 f"{100 * r['demand']:.0f} %", f"{r['access_delay_ms']:.3g}"]
        if not r["all_in_set"]:
            cells[4] = f"**{cells[4]}**"
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "Every robot of every seed stays in Proposition 1's set up to N = "
              + "; ".join(f"{limits[t]['last_all_in_set']} ({t}-triggered)" for t in TRIGGERS)
              + ". The first N at which a robot leaves it: "
              + "; ".join(f"{_first_out(limits[t], records, t)} ({t}-triggered)" for t in TRIGGERS)
              + " (in bold: a robot outside the set)."]
    (out / "capacity.md").write_text("\n".join(lines) + "\n")


def _first_out(limit: dict, records: list[dict], trigger: str) -> str:
    """The first N swept at which a robot leaves the set, or that none does up to the largest N swept."""
    if limit["first_out_of_set"] is not None:
        return str(limit["first_out_of_set"])
    return f"none up to N = {max(r['robots'] for r in records if r['trigger'] == trigger)}"


def around_collapse(records: list[dict], trigger: str) -> list[int]:
    """The largest N at which every robot of every seed finished its run, and the next N swept."""
    rows = sorted((r for r in records if r["trigger"] == trigger), key=lambda r: r["robots"])
    held = [r["robots"] for r in rows if r["diverged_share"] == 0]
    last = max(held) if held else rows[0]["robots"]
    later = [r["robots"] for r in rows if r["robots"] > last]
    return [last, *later[:1]]


def draw(records: list[dict], limits: dict[str, dict], out: Path, formats: tuple[str, ...],
         series_runs: dict[tuple[str, int], dict]) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FixedLocator, FuncFormatter, NullFormatter, PercentFormatter, ScalarFormatter

    fig = plt.figure(figsize=(15.5, 12.4), layout="constrained")
    grid = fig.add_gridspec(3, 3)
    axes = np.array([[fig.add_subplot(grid[i, j]) for j in range(3)] for i in range(2)])
    n_seeds = records[0]["n_seeds"]
    by = {t: sorted((r for r in records if r["trigger"] == t), key=lambda r: r["robots"]) for t in TRIGGERS}

    def series(trigger: str, key: str) -> tuple[np.ndarray, np.ndarray]:
        rows = by[trigger]
        return np.array([r["robots"] for r in rows], dtype=float), np.array([r[key] for r in rows], dtype=float)

    def two_series(ax: Any, key: str, label: str, other: str, other_style: dict[str, Any], scale: float = 1.0) -> None:
        """Per trigger, ``key`` (circles, labelled with the trigger) and ``other`` (``other_style``), × ``scale``."""
        for t in TRIGGERS:
            n, values = series(t, key)
            _, others = series(t, other)
            ax.plot(n, scale * values, color=COLORS[t], marker="o", markersize=4, label=f"{LABELS[t]}: {label}")
            ax.plot(n, scale * others, color=COLORS[t], **other_style)

    ax = axes[0, 0]
    # A strip above the data for each trigger's "diverged" marks: on one row, one trigger's hid the other's.
    tops = {"event": 1500.0, "time": 700.0}
    for t in TRIGGERS:
        top = tops[t]
        n, mean = series(t, "iae_ss_mean")
        _, worst = series(t, "iae_ss_worst")
        ax.plot(n, mean, color=COLORS[t], marker="o", markersize=4, label=f"{LABELS[t]}: mean")
        shown = np.where(np.isfinite(worst), worst, np.nan)
        ax.plot(n, shown, color=COLORS[t], marker="v", markersize=4, linestyle="--", label="worst robot")
        gone = ~np.isfinite(worst)
        ax.plot(n[gone], np.full(gone.sum(), top), color=COLORS[t], marker="x", markersize=7, linestyle="none",
                label="worst robot diverged")
    ax.set_yscale("log")
    ax.set_ylim(0.012, max(tops.values()) * 1.6)  # the decade below 0.1 is the legend's (every error is above 0.3)
    ax.set_ylabel(r"$\mathrm{IAE}_\mathrm{ss}$ = ∫ ‖e‖ dt over 25–50 s" "\n[s × ‖e‖, e in (m, m, rad)]")
    ax.set_title("(a) tracking error (mean over robots that did not diverge; worst robot)", fontsize=9.5)

    ax = axes[0, 1]
    for t in TRIGGERS:
        n, inside = series(t, "in_set_share")
        _, gone = series(t, "diverged_share")
        ax.plot(n, inside, color=COLORS[t], marker="o", markersize=4, label=f"{t}-triggered: in the set")
        ax.plot(n, gone, color=COLORS[t], marker="x", markersize=5, linestyle=":", label=f"{t}-triggered: diverged")
        first = limits[t]["first_out_of_set"]
        if first is not None:
            ax.axvline(first, color=COLORS[t], linewidth=0.9, alpha=0.7, linestyle="-.",
                       label=f"{t}-triggered: first robot out, N = {first}")
        # The strict exit can be a graze (2.8e-5 rad at N = 5, event-triggered); the first divergence is
        # where the fleet collapses, as the README's table says.
        diverged = next((r["robots"] for r in by[t] if r["diverged_share"] > 0), None)
        if diverged is not None:
            ax.axvline(diverged, color=COLORS[t], linewidth=1.1, alpha=0.7, linestyle=(0, (1, 1.5)),
                       label=f"{t}-triggered: first robot diverged, N = {diverged}")
    ax.yaxis.set_major_formatter(PercentFormatter(1.0))
    ax.set_ylim(-0.03, 1.6)  # room above 100 % for the legend's four rows
    ax.set_yticks([0, 0.2, 0.4, 0.6, 0.8, 1.0])
    ax.set_ylabel(f"share of all robots of {n_seeds} seeds")
    ax.set_title("(b) robots inside Proposition 1's set over 25–50 s, and diverged", fontsize=9.5)

    ax = axes[0, 2]
    two_series(ax, "sent_per_s", "offered", "delivered_per_s",
               {"marker": "s", "markersize": 3.5, "linestyle": "--", "label": "delivered"})
    ax.set_yscale("log")
    ax.set_ylabel("messages per second, both directions, whole fleet")
    ax.set_title("(c) traffic: measurements and commands", fontsize=9.5)

    ax = axes[1, 0]
    two_series(ax, "utilization", "measured", "demand", {"linestyle": ":", "label": "N × one robot's (asked)"})
    ax.axhline(1.0, color="0.3", linewidth=0.8)
    ax.set_yscale("log")
    ax.yaxis.set_major_formatter(PercentFormatter(1.0))
    ax.set_ylabel("channel utilization (airtime share:\nframes, ACKs, collisions)")
    ax.set_title("(d) the channel: busy time against the airtime asked", fontsize=9.5)

    ax = axes[1, 1]
    two_series(ax, "dropped_queue_share", "queue full", "dropped_collision_share",
               {"marker": "^", "markersize": 4, "linestyle": "--", "label": "7 collisions (retry limit)"}, scale=100)
    ax.set_yscale("symlog", linthresh=0.01)
    ax.set_ylim(-0.002, 100)
    ax.set_ylabel("frames dropped, % of frames offered\n(symmetric log scale, linear below 0.01 %)")
    ax.set_title("(e) drops by cause", fontsize=9.5)

    ax = axes[1, 2]
    for t in TRIGGERS:
        n, delay = series(t, "access_delay_ms")
        ax.plot(n, delay, color=COLORS[t], marker="o", markersize=4, label=LABELS[t])
    ax.set_yscale("log")
    ax.set_ylabel("mean access delay [ms]\n(arrival at the station to last bit sent)")
    ax.set_title("(f) queueing, backoff and retries on the channel", fontsize=9.5)

    swept = sorted({r["robots"] for r in records})
    labelled = [n for n in (1, 2, 3, 5, 10, 20, 50) if n in swept]
    # (a): two columns, three rows, under the data (every loop's error is above 0.5 to the right of N = 3);
    # (b): above the shares, which end at 100 %.
    places = {(0, 0): "lower right", (0, 1): "upper center"}
    for (i, j), a in np.ndenumerate(axes):
        a.set_xscale("log")
        a.xaxis.set_major_locator(FixedLocator(labelled))
        a.xaxis.set_minor_locator(FixedLocator([n for n in swept if n not in labelled]))
        a.xaxis.set_major_formatter(ScalarFormatter())
        a.xaxis.set_minor_formatter(NullFormatter())
        a.grid(True, alpha=0.3, which="both")
        a.legend(fontsize=6.5 if (i, j) in places else 7, loc=places.get((i, j), "best"), framealpha=0.85,
                 ncol=2 if (i, j) in places else 1)
        a.set_xlabel("robots N on the channel (log scale; a tick per N swept)")

    # Bottom row: the channel over time, seed 0, on both sides of each trigger's collapse.
    shown = [(t, n) for t in TRIGGERS for n in around_collapse(records, t)]
    styles = {0: "-", 1: "--"}
    ax_util, ax_queue, ax_nup = (fig.add_subplot(grid[2, j]) for j in range(3))
    for t, n in shown:
        summary = series_runs.get((t, n))
        if summary is None:
            continue
        channel = summary["channel"]["air"]
        width = channel["window_s"]
        centres = (np.arange(len(channel["utilization_series"])) + 0.5) * width
        style = styles[around_collapse(records, t).index(n)]
        label = f"{t}-triggered, N = {n}"
        ax_util.plot(centres, channel["utilization_series"], color=COLORS[t], linestyle=style, label=label)
        ax_queue.plot(centres, np.maximum(channel["queue_length_series"], 1e-2), color=COLORS[t], linestyle=style,
                      label=label)
    ax_util.yaxis.set_major_formatter(PercentFormatter(1.0))
    ax_util.set_ylim(0, 1.02)
    ax_util.set_ylabel(f"channel utilization per {width:g}-s bin")
    ax_util.set_title("(g) the channel over time, seed 0: the last N that holds and the first that fails",
                      fontsize=9.5)
    ax_queue.set_yscale("log")
    ax_queue.set_ylabel("frames held by the channel (mean per bin;\nwaiting, contending or sent), log scale")
    ax_queue.set_title("(h) queues over time, seed 0", fontsize=9.5)
    for a in (ax_util, ax_queue):
        a.set_xlabel("time t [s]")
        a.grid(True, alpha=0.3)
        a.legend(fontsize=7, loc="best", framealpha=0.85)
    for t in TRIGGERS:
        n, nup = series(t, "n_updates_mean")
        ax_nup.plot(n, nup, color=COLORS[t], marker="o", markersize=4, label=LABELS[t])
    ax_nup.set_xscale("log")
    ax_nup.set_yscale("log")
    ax_nup.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))  # 300, not 3×10²
    ax_nup.yaxis.set_minor_formatter(FuncFormatter(lambda v, _: f"{v:g}" if str(v)[0] in "25" else ""))
    ax_nup.xaxis.set_major_locator(FixedLocator(labelled))
    ax_nup.xaxis.set_minor_locator(FixedLocator([n for n in swept if n not in labelled]))
    ax_nup.xaxis.set_major_formatter(ScalarFormatter())
    ax_nup.xaxis.set_minor_formatter(NullFormatter())
    ax_nup.set_xlabel("robots N on the channel (log scale; a tick per N swept)")
    ax_nup.set_ylabel(r"$N_\mathrm{up}$ per robot in 50 s (mean; up to divergence)")
    ax_nup.set_title("(i) control updates per robot: delays make events", fontsize=9.5)
    ax_nup.grid(True, alpha=0.3, which="both")
    ax_nup.legend(fontsize=7, loc="best", framealpha=0.85)
    fig.suptitle(f"Capacity of one shared 1 Mbit/s 802.11 DCF (CSMA/CA) channel: N robots, each the paper's loop "
                 f"(50 s), {n_seeds} seeds, in process", fontsize=12)
    return save_figure(fig, out, "capacity", formats)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=3, help="seeds 0 … N−1 (default 3)")
    parser.add_argument("--jobs", type=int, default=1, help="worker processes of ncs sweep (default 1)")
    parser.add_argument("--robots", default=",".join(map(str, ROBOTS)), help="fleet sizes, comma-separated")
    parser.add_argument("--runs", type=Path, default=ROOT / "runs" / "figures" / "capacity",
                        help="the sweep directory (resumable)")
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "figures", help="where the figure and table go")
    parser.add_argument("--format", default="png", help="figure formats, comma-separated (png, svg)")
    args = parser.parse_args()
    robots = tuple(int(n) for n in args.robots.split(","))
    if 1 not in robots:
        raise SystemExit("--robots: expected 1 among the sizes (the airtime asked is N × one robot's)")
    rows = run_sweep(args.runs, args.seeds, args.jobs, robots)
    records = statistics(rows, robots)
    limits = thresholds(records)
    args.out.mkdir(parents=True, exist_ok=True)
    write_table(records, limits, args.out)
    seed0 = {(r["trigger"], r["fleet.robots"]): r["summary"] for r in rows if r["seed"] == 0}
    paths = draw(records, limits, args.out, tuple(f.strip() for f in args.format.split(",") if f.strip()), seed0)
    for path in [args.out / "capacity.md", args.out / "capacity.csv", *paths]:
        print(f"wrote {path}")
    print(json.dumps(limits))


if __name__ == "__main__":
    main()
