#!/usr/bin/env bash
# Regenerate the figures and tables of docs/results.md with the ncs commands themselves.
# Runs go to $NCS_FIGURE_RUNS (default runs/figures, not committed); PNGs and tables to docs/figures.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
tools/bootstrap.sh
ncs="$root/.venv/bin/ncs"
runs="${NCS_FIGURE_RUNS:-runs/figures}"
out="docs/figures"
mkdir -p "$runs" "$out"

# Fig. 4: the paper's scenario (50 s, seed 0), event- vs time-triggered, distributed over Zenoh.
rm -rf "$runs/compare"
"$ncs" compare --out "$runs/compare" --json > "$runs/compare.json"
"$ncs" plot "$runs/compare" --out "$runs/compare" --format png,svg
cp "$runs/compare/fig4.png" "$out/fig4_compare.png"

# The README's `ncs compare --profile wifi-congested` table (numbers only, from compare-wifi.json).
rm -rf "$runs/compare-wifi"
"$ncs" compare --profile wifi-congested --out "$runs/compare-wifi" --json > "$runs/compare-wifi.json"

# Fig. 5: with and without concurrent learning, in process.
"$ncs" plot-fig5 --seed 0 --out "$runs" --format png,svg
cp "$runs/fig5.png" "$out/fig5.png"

# Table I over 10 seeds.
"$ncs" table --seeds 10 --out "$runs/table" --json > /dev/null
cp "$runs/table/table.md" "$runs/table/table.csv" "$out/"
# The same with the paper's robust exact differentiator (Levant) estimating ė for concurrent learning.
"$ncs" table --seeds 10 --set plant.derivative_estimator='"levant"' --out "$runs/table-levant" --json > /dev/null
cp "$runs/table-levant/table.md" "$out/table_levant.md"
cp "$runs/table-levant/table.csv" "$out/table_levant.csv"

# Sweep of the tanh boundary layer ε with and without concurrent learning, 10 seeds: the choice of the
# default controller.epsilon (ncs sweep epsilon=… law=smc,cl_smc; mean ± std and the figure by the script).
"$root/.venv/bin/python" tools/epsilon_sweep.py --seeds 10 --runs "$runs/sweep-epsilon" --out "$out"

# Sweep of the threshold α, both triggers, 3 seeds each; the Pareto figure of N_up against IAE_ss.
"$ncs" sweep alpha=0.05,0.1,0.15,0.2,0.3,0.4 --trigger both --seeds 3 --out "$runs/sweep-alpha" \
  --plot --format png,svg --json > /dev/null
cp "$runs/sweep-alpha/pareto.png" "$out/pareto_alpha.png"
cp "$runs/sweep-alpha/sweep.md" "$out/sweep_alpha.md"

# Control under impairments: loss × delay on both links, both triggers (in-process, seed 0).
"$ncs" sweep loss=0,10%,20%,30% delay=0,25ms,50ms,100ms --trigger both --out "$runs/grid" --json > /dev/null
"$ncs" plot "$runs/grid" --out "$runs/grid" --format png > /dev/null
cp "$runs/grid/sweep.md" "$out/grid_loss_delay.md"
cp "$runs/grid/sweep.csv" "$out/grid_loss_delay.csv"
cp "$runs/grid/pareto.png" "$out/grid_loss_delay_pareto.png"
cp "$runs/grid/grid.png" "$out/grid_loss_delay.png"

# Capacity of one shared 1 Mbit/s 802.11 DCF channel: event- and time-triggered fleets of N = 1 … 50 robots,
# 3 seeds, in process (ncs sweep fleet.robots=… --set network.profile="wifi-fleet"; the figure and table by the script).
"$root/.venv/bin/python" tools/capacity.py --seeds 3 --runs "$runs/capacity" --out "$out"

# The equal-performance periodic baseline of the paper's scenario.
"$ncs" baseline --seed 0 --out "$runs/baseline" --json > /dev/null
cp "$runs/baseline/baseline.csv" "$out/baseline.csv"
cp "$runs/baseline/baseline.json" "$out/baseline.json"
echo "figures in $out"
