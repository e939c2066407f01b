"""The sweep of the tanh boundary layer ε, with and without concurrent learning: figure and table.

``python tools/epsilon_sweep.py [--seeds 10] [--jobs 1] [--runs DIR] [--out docs/figures]`` runs

    ncs sweep epsilon=0.05,…,0.5 law=cl_smc,smc --seeds 10 --out DIR --json

(the λ-triggered paper scenario, 50 s, in process; resumable like any ``ncs sweep``), then
reads each run's N_up, IAE_ss and IAC_ss from the sweep's ``sweep.json`` and writes

- ``epsilon_sweep.png``: the three metrics against ε, mean ± sample std over the seeds, for
  both laws, and the paired difference with − without concurrent learning per seed;
- ``epsilon_sweep.md`` and ``epsilon_sweep.csv``: the same numbers as a table (the CSV at
  full precision), the scenario's default ε in bold.

``ncs sweep``'s own tables give means only; the standard deviations and the paired
differences are computed here, from the same per-run summaries.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from ncs.experiments.plots import save_figure
from ncs.experiments.records import write_records_csv

ROOT = Path(__file__).resolve().parent.parent
EPSILONS = (0.05, 0.07, 0.1, 0.12, 0.15, 0.16, 0.17, 0.18, 0.19, 0.2, 0.22, 0.25, 0.3, 0.4, 0.5)
LAWS = ("smc", "cl_smc")
LAW_LABELS = {"smc": "without CL, (15)", "cl_smc": "with CL, (20)"}
METRICS = ("n_updates", "iae_ss", "iac_ss")
HEADERS = {"n_updates": "N_up", "iae_ss": "IAE_ss", "iac_ss": "IAC_ss"}
MATH = {"n_updates": r"$N_\mathrm{up}$", "iae_ss": r"$\mathrm{IAE}_\mathrm{ss}$",
        "iac_ss": r"$\mathrm{IAC}_\mathrm{ss}$"}
#: Table I of the paper (hardware).
PAPER = {"smc": {"n_updates": 316, "iae_ss": 2.11, "iac_ss": 22.49},
         "cl_smc": {"n_updates": 273, "iae_ss": 1.38, "iac_ss": 18.72}}
TIME_TRIGGERED_UPDATES = 5001
#: As in Fig. 5 (ncs plot-fig5): with concurrent learning blue, without red.
COLORS = {"cl_smc": "C0", "smc": "C3"}


def default_epsilon() -> float:
    from ncs.config.loading import load_config

    return float(load_config(None, []).controller.epsilon)


def run_sweep(runs: Path, seeds: int, jobs: int) -> list[dict]:
    """``ncs sweep`` over ε × law; the per-run rows of its ``sweep.json``."""
    command = [str(ROOT / ".venv" / "bin" / "ncs"), "sweep", "epsilon=" + ",".join(map(str, EPSILONS)),
               "law=" + ",".join(LAWS), "--seeds", str(seeds), "--jobs", str(jobs), "--out", str(runs), "--json",
               "--force"]  # the tool's own directory: another --seeds keeps the runs it shares
    print("running:", " ".join(command[1:]), file=sys.stderr, flush=True)
    subprocess.run(command, check=True, stdout=subprocess.DEVNULL)
    return json.loads((runs / "sweep.json").read_text())["runs"]


def statistics(rows: list[dict]) -> list[dict]:
    """One record per ε: mean and sample std per law and metric, and the paired differences."""
    records = []
    for eps in EPSILONS:
        by_law = {law: {r["seed"]: r for r in rows
                        if r["controller.epsilon"] == eps and r["controller.law"] == law} for law in LAWS}
        seeds = sorted(by_law["smc"])
        if sorted(by_law["cl_smc"]) != seeds or len(seeds) < 2:
            raise SystemExit(f"ε = {eps}: expected the same seeds (at least 2) for both laws, "
                             f"got {sorted(by_law['smc'])} and {sorted(by_law['cl_smc'])}")
        record: dict = {"epsilon": eps, "n_seeds": len(seeds)}
        for metric in METRICS:
            values = {law: np.array([by_law[law][s][metric] for s in seeds], dtype=float) for law in LAWS}
            for law in LAWS:
                record[f"{metric}_{law}_mean"] = float(values[law].mean())
                record[f"{metric}_{law}_std"] = float(values[law].std(ddof=1))
            diff = values["cl_smc"] - values["smc"]
            record[f"{metric}_diff_mean"] = float(diff.mean())
            record[f"{metric}_diff_std"] = float(diff.std(ddof=1))
            record[f"{metric}_cl_lower_seeds"] = int(np.sum(diff < 0))
        record["reduction_cl"] = 1.0 - record["n_updates_cl_smc_mean"] / TIME_TRIGGERED_UPDATES
        record["table_i_direction"] = all(record[f"{m}_diff_mean"] < 0 for m in METRICS)
        records.append(record)
    return records


def _pm(mean: float, std: float, digits: int) -> str:
    return f"{mean:.{digits}f} ± {std:.{digits}f}"


DIGITS = {"n_updates": 1, "iae_ss": 3, "iac_ss": 2}


def write_table(records: list[dict], out: Path, chosen: float) -> None:
    write_records_csv(out / "epsilon_sweep.csv", list(records[0]), records)
    n = records[0]["n_seeds"]
    head = ["ε", *(f"{HEADERS[m]} {'no CL' if law == 'smc' else 'CL'}" for m in METRICS for law in LAWS),
            "reduction (CL)", *(f"Δ{HEADERS[m]} (k/{n})" for m in METRICS), "Table I direction"]
    lines = [f"Sweep of the tanh boundary layer ε (λ trigger, 50 s, seeds 0–{n - 1}, in process): mean ± sample "
             f"std over the seeds. Δ = with − without concurrent learning, paired by seed (mean ± std; k/{n}: "
             f"seeds where CL is lower). Reduction: 1 − N_up/{TIME_TRIGGERED_UPDATES} with CL. Direction: CL "
             f"lowers the means of all three. The default, ε = {chosen:g}, in bold. Paper (hardware): N_up "
             f"316 → 273, IAE_ss 2.11 → 1.38, IAC_ss 22.49 → 18.72.",
             "", "| " + " | ".join(head) + " |", "|" + "---:|" * len(head)]
    for r in records:
        cells = [f"{r['epsilon']:g}",
                 *(_pm(r[f"{m}_{law}_mean"], r[f"{m}_{law}_std"], DIGITS[m]) for m in METRICS for law in LAWS),
                 f"{100 * r['reduction_cl']:.2f} %",
                 *(f"{r[f'{m}_diff_mean']:+.{DIGITS[m]}f} ± {r[f'{m}_diff_std']:.{DIGITS[m]}f} "
                   f"({r[f'{m}_cl_lower_seeds']}/{n})" for m in METRICS),
                 "yes" if r["table_i_direction"] else "no"]
        if r["epsilon"] == chosen:
            cells = [f"**{c}**" for c in cells]
        lines.append("| " + " | ".join(cells) + " |")
    (out / "epsilon_sweep.md").write_text("\n".join(lines) + "\n")


def draw(records: list[dict], out: Path, chosen: float, formats: tuple[str, ...]) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FixedLocator, NullLocator, ScalarFormatter

    eps = np.array([r["epsilon"] for r in records])
    n = records[0]["n_seeds"]
    fig, axes = plt.subplots(2, 2, figsize=(11.0, 7.6), layout="constrained", sharex=True)
    ylabels = {"n_updates": r"$N_\mathrm{up}$, control updates in 50 s",
               "iae_ss": r"$\mathrm{IAE}_\mathrm{ss}$ = ∫ ‖e‖ dt over 25–50 s" "\n[s × ‖e‖, e in (m, m, rad)]",
               "iac_ss": r"$\mathrm{IAC}_\mathrm{ss}$ = ∫ ‖u‖ dt over 25–50 s" "\n[s × ‖u‖, u in (m/s, rad/s)]"}
    titles = {"n_updates": "(a) control updates", "iae_ss": "(b) steady-state tracking error",
              "iac_ss": "(c) steady-state control effort"}
    # The two laws side by side at each ε (a small factor, the x axis being logarithmic).
    shift = {"smc": 1 / 1.02, "cl_smc": 1.02}
    for ax, metric in zip((axes[0, 0], axes[0, 1], axes[1, 0]), METRICS, strict=True):
        for law in LAWS:
            ax.errorbar(eps * shift[law], [r[f"{metric}_{law}_mean"] for r in records],
                        yerr=[r[f"{metric}_{law}_std"] for r in records], color=COLORS[law], marker="o",
                        markersize=3.5, linewidth=1.0, capsize=2.5, label=f"{LAW_LABELS[law]}: mean ± std")
        if metric != "iae_ss":  # the paper's IAE_ss (2.11, 1.38) lies far above the simulated range
            for law in LAWS:
                ax.axhline(PAPER[law][metric], color=COLORS[law], linestyle=":", linewidth=1.0,
                           label=f"paper, {LAW_LABELS[law].split(',')[0]}: {PAPER[law][metric]:g}")
        else:
            ax.plot([], [], " ", label="paper: 2.11 without CL, 1.38 with CL\n(hardware; off this scale)")
        if metric == "n_updates":
            ax.axhspan(0.85 * 273, 1.15 * 273, color=COLORS["cl_smc"], alpha=0.08, label="273 ± 15 %")
            ax.set_yscale("log")
            ax.yaxis.set_major_locator(FixedLocator([50, 100, 200, 300, 500, 1000]))
            ax.yaxis.set_minor_locator(NullLocator())
            ax.yaxis.set_major_formatter(ScalarFormatter())
        ax.set_ylabel(ylabels[metric])
        ax.set_title(titles[metric], fontsize=10)
    ax = axes[1, 1]
    markers = {"n_updates": "o", "iae_ss": "s", "iac_ss": "^"}
    offsets = {"n_updates": 1 / 1.025, "iae_ss": 1.0, "iac_ss": 1.025}
    for i, metric in enumerate(METRICS):
        scale = np.array([100.0 / r[f"{metric}_smc_mean"] for r in records])
        ax.errorbar(eps * offsets[metric], scale * [r[f"{metric}_diff_mean"] for r in records],
                    yerr=scale * [r[f"{metric}_diff_std"] for r in records], color=("C1", "C2", "C4")[i],
                    marker=markers[metric], markersize=3.5, linewidth=1.0, capsize=2.5,
                    label=f"Δ{MATH[metric]} ± std")
    ax.axhline(0.0, color="black", linewidth=0.8)
    ax.set_ylabel("with − without CL, paired by seed\n(% of the mean without CL)")
    ax.set_title("(d) effect of concurrent learning (below 0: CL lowers it)", fontsize=10)
    for a in axes.ravel():
        a.axvline(chosen, color="0.3", linestyle="--", linewidth=0.9, label=f"default ε = {chosen:g}")
        a.set_xscale("log")
        a.xaxis.set_major_locator(FixedLocator([0.05, 0.07, 0.1, 0.15, 0.2, 0.3, 0.5]))
        a.xaxis.set_minor_locator(NullLocator())
        a.xaxis.set_major_formatter(ScalarFormatter())
        a.grid(True, alpha=0.3)
        a.legend(fontsize=7, loc="best", framealpha=0.85)
    for a in axes[1]:
        a.set_xlabel("ε, boundary layer of tanh(s/ε) in (17) (log scale)")
    fig.suptitle(f"Sweep of ε: λ trigger, paper's scenario, 50 s, mean ± sample std over {n} seeds", fontsize=12)
    return save_figure(fig, out, "epsilon_sweep", formats)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=10, help="seeds 0 … N−1 (default 10)")
    parser.add_argument("--jobs", type=int, default=1, help="worker processes of ncs sweep (default 1)")
    parser.add_argument("--runs", type=Path, default=ROOT / "runs" / "figures" / "sweep-epsilon",
                        help="the sweep directory (resumable)")
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "figures", help="where the figure and table go")
    parser.add_argument("--format", default="png", help="figure formats, comma-separated (png, svg)")
    args = parser.parse_args()
    rows = run_sweep(args.runs, args.seeds, args.jobs)
    records = statistics(rows)
    chosen = default_epsilon()
    args.out.mkdir(parents=True, exist_ok=True)
    write_table(records, args.out, chosen)
    paths = draw(records, args.out, chosen, tuple(f.strip() for f in args.format.split(",") if f.strip()))
    for path in [args.out / "epsilon_sweep.md", args.out / "epsilon_sweep.csv", *paths]:
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
