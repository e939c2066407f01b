"""Speed of the in-process fleet (skipped in the normal suite; run with ``--benchmark-only``).

    .venv/bin/python -m pytest tests/test_bench_fleet.py --benchmark-only -s

Prints the CPU time of a 50-s fleet of 50 robots against one robot's run (target: at most
linear, ≤ 50×), on the ideal network and on a shared CSMA/CA channel fast enough not to
saturate (802.11g-like, 54 Mbit/s), and, for context, 50 single runs one after another: the same
Python work as the fleet, without the interleaving of 50 robots' state at every sample. CPU time
(``time.process_time``), best of 3, because this machine is shared.
"""

from __future__ import annotations

import pytest

from ncs.config.loading import load_config
from ncs.core.stats import cpu_best
from ncs.loop.fleet import simulate_fleet
from ncs.loop.simulation import simulate

N = 50
#: A shared channel that 50 event-triggered robots do not saturate: CSMA/CA at 54 Mbit/s.
FAST_CSMA = ('network.channel="air"', 'network.channels=[{name="air", access="csma", rate="54mbit", overhead=64, '
             'preamble="20us", slot="9us", sifs="10us", difs="28us", cw_min=15, queue_limit=50}]')
NETWORKS = {"ideal": (), "csma-54mbit": FAST_CSMA}


@pytest.mark.parametrize("network", list(NETWORKS))
def test_bench_fleet_of_50_against_one_robot(benchmark, network: str) -> None:
    one = load_config(None, list(NETWORKS[network]))
    fleet = load_config(None, [*NETWORKS[network], f"fleet.robots={N}"])
    single_s = cpu_best(lambda: simulate(one, 0), 5)
    fleet_s = cpu_best(lambda: simulate_fleet(fleet, 0), 3)
    alone_s = cpu_best(lambda: [simulate(fleet, 0, robot=robot) for robot in range(N)], 2)
    run = benchmark.pedantic(simulate_fleet, args=(fleet, 0), rounds=1, iterations=1)
    assert len(run.robots) == N and not run.diverged
    print(f"\n{network}: one robot {single_s:.3f} s CPU, fleet of {N} {fleet_s:.2f} s: {fleet_s / single_s:.1f}x "
          f"(target <= {N}x); {N} robots one after another {alone_s:.2f} s: {alone_s / single_s:.1f}x")
    benchmark.extra_info.update(single_s=single_s, fleet_s=fleet_s, ratio=fleet_s / single_s,
                                sequential_ratio=alone_s / single_s)
