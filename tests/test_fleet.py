"""The in-process fleet (loop/fleet.py, config/fleet.py, experiments/fleet.py): what holds, exactly.

- A fleet of one is the single-robot run, bit for bit, on any network.
- Robot i's random numbers depend on (seed, i) only: when no channel carries two robots' links,
  robot i is the same in every fleet that has it, and equals ``simulate(config, seed, robot=i)``.
- On a shared channel robots interact through it only; a rerun is identical to the bit.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from ncs.cli.app import app
from ncs.config.build import make_plant
from ncs.config.fleet import GOLDEN_ANGLE, FleetConfig
from ncs.config.loading import load_config
from ncs.core.errors import ConfigError, DivergenceError
from ncs.core.seeding import DISTURBANCE
from ncs.experiments.fleet import fleet_block, headline, robot_records, simulate_fleet_to_dir
from ncs.experiments.sweep import SweepSpec, parse_axis, run_sweep
from ncs.loop.fleet import simulate_fleet
from ncs.loop.simulation import Run, simulate
from ncs.loop.summary import FleetSummary, SimulateSummary, parse_summary
from ncs.loop.tracefile import read_csv, write_trace
from ncs.plant import batch
from ncs.plant.disturbances import realise_disturbances
from ncs.plant.robot import RobotPlant
from tests.cli_helpers import RUNNER, invoke_ok
from tests.golden import digests as golden

SEED = 3
SHORT = "duration=6.0"


def config(*sets: str):
    return load_config(None, [SHORT, *sets])


def identical(a: Run, b: Run) -> bool:
    """Every trace array equal to the bit (−0.0 is not 0.0, NaN where NaN), and the same counters."""
    arrays = zip(a.trace.arrays().values(), b.trace.arrays().values(), strict=True)
    return all(x.shape == y.shape and x.tobytes() == y.tobytes() for x, y in arrays) and (a.links, a.receivers) == (
        b.links, b.receivers)


@pytest.mark.parametrize("network", [[], ['network.profile="wifi-congested"'], ['network.profile="wifi-fleet"']],
                         ids=["ideal", "wifi-congested", "wifi-fleet"])
def test_a_fleet_of_one_is_the_single_robot_run(network):
    scenario = config(*network)
    single, fleet = simulate(scenario, SEED), simulate_fleet(scenario, SEED)
    assert identical(single, fleet.robots[0])
    assert fleet.channels == single.channels and fleet.diverged == {}


@pytest.fixture(params=["robot by robot", "batched"])
def integration(request, monkeypatch):
    """The fleet's integration of its robots: robot by robot (small fleets), or batched however few there are."""
    if request.param == "batched":
        monkeypatch.setattr(batch, "MIN_BATCH", 2)
    return request.param


@pytest.mark.parametrize("network", [[], ['network.profile="lossy-bursty"'], ['network.profile="wifi-good"']],
                         ids=["ideal", "lossy-bursty", "wifi-good (own rate limit per link)"])
def test_without_a_shared_channel_robot_i_does_not_depend_on_n(network, integration):
    small, large = (simulate_fleet(config(*network, f"fleet.robots={n}"), SEED) for n in (3, 5))
    assert identical(small.robots[0], simulate(config(*network), SEED))  # robot 0 is the single robot
    for robot in range(3):
        assert identical(small.robots[robot], large.robots[robot])
        assert identical(large.robots[robot], simulate(config(*network, "fleet.robots=5"), SEED, robot=robot))
    # and the robots are different loops
    assert len({float(np.sum(r.trace.e)) for r in large.robots}) == 5


@pytest.mark.slow
def test_on_a_shared_channel_robots_interact_and_a_rerun_is_identical():
    scenario = config('network.profile="wifi-fleet"', "fleet.robots=4", 'trigger.kind="time"')
    first, second = simulate_fleet(scenario, SEED), simulate_fleet(scenario, SEED)
    assert all(identical(a, b) for a, b in zip(first.robots, second.robots, strict=True))
    assert first.channels == second.channels
    alone = simulate(config('network.profile="wifi-fleet"', 'trigger.kind="time"'), SEED)
    assert not identical(alone, first.robots[0])  # the others' traffic delays robot 0's messages
    channel = first.channels["air"]
    assert channel["collisions"] > 0 and channel["stations"] == 5  # four uplinks and the access point
    assert channel["frames"] == sum(r.links[d]["sent"] for r in first.robots for d in ("uplink", "downlink"))


def test_robot_streams_are_spawned_children_of_the_single_robots():
    base = load_config().disturbance
    assert realise_disturbances(base, SEED, 0) == realise_disturbances(base, SEED)
    child = np.random.SeedSequence(SEED, spawn_key=(DISTURBANCE, 1)).spawn(3)[2]
    expected = np.random.default_rng(child).uniform(base.f_min, base.f_max, size=base.n_tones)
    assert_allclose(realise_disturbances(base, SEED, 2).dw.frequencies, expected, rtol=0, atol=0)
    assert realise_disturbances(base, SEED, 1) != realise_disturbances(base, SEED, 2)


def test_robots_drive_their_own_copy_of_the_ellipse_apart():
    scenario = config("fleet.robots=50")
    starts = np.array([make_plant(scenario, SEED, robot).initial_state().q[:2] for robot in range(50)])
    gaps = np.linalg.norm(starts[:, None, :] - starts[None, :, :], axis=2)[np.triu_indices(50, 1)]
    assert gaps.min() > 0.5  # 2 m apart on a grid, the ellipse 1 m × 1.6 m
    assert FleetConfig().placement(0, 0.5) == (0.0, 0.0, 0.0)
    shift, dx, dy = FleetConfig().placement(13, 0.5)
    assert_allclose((shift, dx, dy), (math.fmod(13 * GOLDEN_ANGLE, 2 * math.pi) / 0.5, 6.0, 2.0), rtol=1e-15, atol=0)
    # the same tracking problem: the initial error is the paper's for every robot
    assert_allclose(make_plant(scenario, SEED, 7).sample(make_plant(scenario, SEED, 7).initial_state())[1].sample.e,
                    make_plant(scenario, SEED, 0).sample(make_plant(scenario, SEED, 0).initial_state())[1].sample.e,
                    rtol=0, atol=1e-12)


def test_per_robot_overrides_make_a_mixed_fleet():
    scenario = config("fleet.robots=3", 'fleet.robot.r1.trigger="time"', "fleet.robot.r2.controller.epsilon=0.3")
    fleet = simulate_fleet(scenario, SEED)
    assert fleet.robots[1].trace.transmit.all() and not fleet.robots[0].trace.transmit.all()
    assert [s.trigger.kind for s in fleet.scenarios] == ["event", "time", "event"]
    assert fleet.scenarios[2].controller.epsilon == 0.3 and fleet.scenarios[0] is scenario
    assert identical(fleet.robots[1], simulate(scenario, SEED, robot=1))


def test_a_single_robots_override_is_its_scenario():
    """One robot is the single-robot scenario: its [fleet.robot.r0] is that scenario's own (simulate once
    applied it under a header naming the event trigger and an ideal network, and run ignored it)."""
    folded = config('fleet.robot.r0.trigger="time"', "fleet.robot.r0.network.loss=0.5")
    plain = config('trigger.kind="time"', "network.loss=0.5")
    assert folded.trigger.kind == "time" and folded.network.uplink.loss == folded.network.downlink.loss == 0.5
    assert folded.fleet.robot == {} and folded == plain
    assert config("fleet.robots=2", 'fleet.robot.r0.trigger="time"').trigger.kind == "event"  # a fleet keeps it


@pytest.mark.parametrize(("sets", "message"), [
    (["fleet.robots=2", 'fleet.robot.r2.trigger="time"'], r"^fleet\.robot\.r2: expected a robot of the fleet, r0 … r1"),
    (["fleet.robots=2", "fleet.robot.r1.trigger.alpha=-1"], r"^fleet\.robot\.r1\.trigger\.alpha: expected a finite"),
    (["fleet.robots=2", "fleet.robot.r1.network.dealy=1"], r"^fleet\.robot\.r1\.network\.dealy: unknown key; did you"),
    (["fleet.robots=2", "fleet.robot.r1.network.channels=[]"], r"^fleet\.robot\.r1\.network\.channels: expected no"),
    (["fleet.robots=2", "fleet.robot.r1.trigger.c1=0.5"], r"^fleet\.robot\.r1: design constraints violated"),
    (["fleet.robots=0"], r"^fleet\.robots: expected an integer ≥ 1, got 0"),
])
def test_bad_fleet_sections_are_refused_naming_the_key(sets, message):
    with pytest.raises(ConfigError, match=message):
        config(*sets)


def test_a_diverging_robot_stops_and_the_others_go_on(integration):
    scenario = load_config(None, ["duration=10.0", "fleet.robots=3", 'fleet.robot.r1.network.delay="0.5s"'])
    fleet = simulate_fleet(scenario, 0)
    assert list(fleet.diverged) == [1] and 7.0 < fleet.diverged[1][0] < 8.0
    assert np.isnan(fleet.robots[1].trace.e[-1]).all()
    for robot in (0, 2):
        assert identical(fleet.robots[robot], simulate(scenario, 0, robot=robot))
    _, summary = simulate_fleet_to_dir(scenario, 0, None)
    robots = summary["robots"]
    assert robots[1]["iae_ss"] is None and robots[1]["diverged_at_s"] == fleet.diverged[1][0]
    assert summary["fleet"]["worst"]["robot"] == 1 and summary["fleet"]["diverged"] == 1
    assert summary["fleet"]["mean"]["iae_ss"] == pytest.approx(np.mean([robots[0]["iae_ss"], robots[2]["iae_ss"]]))


def test_simulate_robots_json_is_a_fleet_summary(tmp_path):
    out = tmp_path / "fleet"
    text = invoke_ok("simulate", "--robots", "3", "--duration", "2", "--profile", "wifi-fleet", "--json",
                     "--out", out).stdout
    payload = json.loads(text)
    assert isinstance(parse_summary(text), FleetSummary)
    assert [r["robot"] for r in payload["robots"]] == [0, 1, 2]
    for record in payload["robots"]:
        assert {"robot", "n_updates", "iae_ss", "iac_ss", "in_ultimate_set"} <= set(record)
        assert set(record["uplink"]) == set(record["downlink"]) == {"sent", "delivered", "dropped", "drops_by_cause"}
    fleet = payload["fleet"]
    assert fleet["total"]["n_updates"] == sum(r["n_updates"] for r in payload["robots"])
    assert fleet["total"]["sent"]["total"] == payload["channel"]["air"]["frames"]
    assert (out / "robots" / "r2" / "trace.csv").is_file()
    assert json.loads((out / "summary.json").read_text()) == {k: v for k, v in payload.items() if k != "out"}


def test_simulate_robots_1_prints_todays_single_robot_summary():
    one = json.loads(invoke_ok("simulate", "--robots", "1", "--duration", "2", "--json").stdout)
    plain = json.loads(invoke_ok("simulate", "--duration", "2", "--json").stdout)
    assert isinstance(parse_summary(json.dumps(one)), SimulateSummary)
    variable = {"created", "wall_s"}
    assert {k: v for k, v in one.items() if k not in variable} == {k: v for k, v in plain.items() if k not in variable}
    assert "channel" not in plain  # no channel in the network: the summary is what it was


def test_a_sweep_over_fleet_robots_tabulates_one_and_many_robots(tmp_path):
    spec = SweepSpec((parse_axis("robots=1,3"),), ("event",), (0,), sets=('network.profile="wifi-fleet"',),
                     duration=2.0)
    result = run_sweep(spec, tmp_path / "sweep", jobs=1)
    rows = {row["fleet.robots"]: row for row in result.fleet_rows()}
    assert rows[1]["robots"] == 1 and rows[3]["robots"] == 3
    assert 0 < rows[1]["utilization"] < rows[3]["utilization"] < 1
    kinds = [summary["kind"] for summary in result.summaries]
    assert kinds == ["simulate", "fleet"]
    assert headline(result.summaries[1])["n_updates"] == result.summaries[1]["fleet"]["mean"]["n_updates"]
    assert "fleet_points" in result.as_dict()
    again = run_sweep(spec, tmp_path / "sweep", jobs=1)  # resumable: nothing runs twice
    assert again.ran == () and len(again.skipped) == 2


@pytest.mark.integration
@pytest.mark.lockstep
@pytest.mark.parametrize("trigger", ["lambda", "time"])
def test_a_lockstep_relay_drives_a_contention_channel_as_the_simulation_does(trigger, tmp_path):
    # One robot through real processes over the CSMA/CA channel: the same bits as in process.
    case = (trigger, "cl_smc", "wifi-fleet")
    assert golden.distributed(*case, tmp_path / "run") == golden.in_process(*case)



def test_a_fleet_summarys_counters_are_each_robots_own_and_their_sums():
    # Without a shared channel robot i's loop is the single-robot run of robot i, whose counters the
    # closed-loop counter tests check against hand counts; the fleet summary must carry them unchanged.
    scenario = config('network.profile="lossy-bursty"', "fleet.robots=3")
    _, summary = simulate_fleet_to_dir(scenario, SEED, None)
    sent = {"uplink": 0, "downlink": 0}
    delivered = {"uplink": 0, "downlink": 0}
    dropped = {"uplink": 0, "downlink": 0}
    updates = 0
    for robot, record in enumerate(summary["robots"]):
        single = simulate(scenario, SEED, robot=robot)
        for direction in ("uplink", "downlink"):
            own = single.links[direction]
            assert record[direction] == {k: own[k] for k in ("sent", "delivered", "dropped", "drops_by_cause")}
            sent[direction] += own["sent"]
            delivered[direction] += own["delivered"]
            dropped[direction] += own["dropped"]
        assert record["receivers"] == single.receivers
        assert record["n_updates"] == int(np.count_nonzero(single.trace.transmit))
        updates += record["n_updates"]
    assert sum(dropped.values()) > 0  # the profile loses messages: the counters are not all equal by chance
    total = summary["fleet"]["total"]
    assert total["n_updates"] == updates
    for name, counts in (("sent", sent), ("delivered", delivered), ("dropped", dropped)):
        assert total[name] == {**counts, "total": counts["uplink"] + counts["downlink"]}, name


def _heading(*args: str) -> str:
    """A table's title, which rich wraps to the table's width: the lines before its top border, joined."""
    lines = invoke_ok("simulate", "--duration", "0.5", *args).stdout.splitlines()
    return " ".join(line.strip() for line in lines[:next(i for i, line in enumerate(lines) if line.startswith("┏"))])


@pytest.mark.parametrize("args, network", [((), "ideal"), (("--delay", "20ms"), "custom"),
                                           (("--profile", "wifi-fleet"), "wifi-fleet")])
def test_a_fleets_heading_names_what_a_single_runs_does(args, network):
    single, heading = _heading(*args), _heading("--robots", "2", *args)
    assert single == f"ncs simulate: event trigger, cl_smc, 0.5 s, seed 0, in-process clock, network {network}"
    assert heading == single.replace("ncs simulate: ", "ncs simulate: fleet of 2 robots, ")


def test_a_mixed_fleets_heading_names_its_triggers():
    heading = _heading("--robots", "3", "--set", 'fleet.robot.r1.trigger="time"')
    assert heading.startswith("ncs simulate: fleet of 3 robots, mixed triggers (event, time), cl_smc, 0.5 s, "), heading


def test_batched_and_robot_by_robot_fleets_are_identical_a_diverging_robot_included(monkeypatch):
    scenario = load_config(None, ["duration=10.0", "fleet.robots=4", 'fleet.robot.r1.network.delay="0.5s"',
                                  'network.profile="lossy-bursty"'])
    alone = simulate_fleet(scenario, 0)
    monkeypatch.setattr(batch, "MIN_BATCH", 2)
    integrated = []
    advance = batch.BatchIntegrator.advance
    monkeypatch.setattr(batch.BatchIntegrator, "advance", lambda self, items: integrated.append(
        len(done := advance(self, items))) or done)
    together = simulate_fleet(scenario, 0)
    assert together.diverged == alone.diverged and list(alone.diverged) == [1]
    assert all(identical(a, b) for a, b in zip(alone.robots, together.robots, strict=True))
    assert sum(integrated) > 2 * scenario.n_samples  # robots 1-3 mostly batched (not vacuous)


def test_a_divergence_while_applying_a_command_stops_the_robot_alike_batched_or_not(monkeypatch):
    # Robot 2's step to a command's instant inside a sample raises from 3 s on: finish_together
    # must stop it as its own body would have.
    scenario = load_config(None, ["duration=5.0", "fleet.robots=4", 'network.delay="3ms"'])
    advance = RobotPlant.advance

    def failing(plant, state, t_end):
        if getattr(plant.params.reference, "shift", 0.0) == scenario.fleet.placement(2, scenario.reference.rate)[0] \
                and state.t >= 3.0 and t_end < plant.sample_time(state.k):
            raise DivergenceError(f"injected at t = {state.t:.3f} s")
        return advance(plant, state, t_end)

    monkeypatch.setattr(RobotPlant, "advance", failing)
    alone = simulate_fleet(scenario, 0)  # 4 robots: no batching, each body finishes its own intervals
    monkeypatch.setattr(batch, "MIN_BATCH", 2)
    together = simulate_fleet(scenario, 0)
    assert list(alone.diverged) == [2] and alone.diverged[2][1].startswith("injected at t = 3.0")
    assert together.diverged == alone.diverged
    assert all(identical(a, b) for a, b in zip(alone.robots, together.robots, strict=True))


def test_an_in_process_fleet_directory_says_how_its_run_ended(tmp_path):
    from ncs.core.errors import Interrupted
    from ncs.experiments.rundir import read_status

    scenario = config("fleet.robots=2", "duration=3.0")
    run, _ = simulate_fleet_to_dir(scenario, 0, tmp_path / "done")
    assert read_status(tmp_path / "done")["state"] == "finished"
    for robot in (0, 1):  # written a block at a time, then completed: the file write_trace makes
        write_trace(tmp_path / f"whole{robot}.csv", run.robots[robot].trace)
        assert (tmp_path / "done" / "robots" / f"r{robot}" / "trace.csv").read_bytes() == \
            (tmp_path / f"whole{robot}.csv").read_bytes()

    def ctrl_c(t: float, events: int) -> None:
        if t >= 2.5:
            raise KeyboardInterrupt

    stopped = r"^interrupted by signal 2 \(SIGINT, Ctrl-C\): its trace ends at t = 1\.99 s \(robot 0's\); what it"
    with pytest.raises(Interrupted, match=stopped):
        simulate_fleet_to_dir(scenario, 0, tmp_path / "stopped", ctrl_c)
    status = read_status(tmp_path / "stopped")
    assert status["state"] == "interrupted" and status["kind"] == "fleet"
    assert not (tmp_path / "stopped" / "summary.json").exists()
    # Each robot's rows were written as the run went, a second (100 samples) at a time, the same as
    # the finished run's to the bit.
    for robot in (0, 1):
        rows = read_csv(tmp_path / "stopped" / "robots" / f"r{robot}" / "trace.csv")
        whole = read_csv(tmp_path / "done" / "robots" / f"r{robot}" / "trace.csv")
        assert rows["t"].size == 200
        for column in ("t", "x", "y", "theta", "s1", "s2", "v", "omega", "transmit"):
            assert np.array_equal(rows[column], whole[column][:200]), column


def test_plotting_a_fleet_names_its_robots_and_an_unfinished_one_says_where_robot_0_got(tmp_path):
    from ncs.experiments.rundir import unfinished_text, write_status

    out = tmp_path / "fleet"
    simulate_fleet_to_dir(config("fleet.robots=3", "duration=1.0"), 0, out)
    refused = RUNNER.invoke(app, ["plot", str(out)])
    assert refused.exit_code != 0
    # Named by its path, which ncs plot takes (its folder's name alone said "the fleet event" of a compare's side).
    assert str(refused.exception) == (f"RUN: expected a run to plot, got the fleet {out}; plot one robot: ncs plot "
                                      f"{out}/robots/rI, I = 0 … 2")
    (out / "summary.json").unlink()
    (out / "robots" / "r0" / "trace.csv").rename(out / "robots" / "r0" / "plant_trace.csv")
    write_status(out, "interrupted", "by signal 2", kind="fleet")
    assert "robots/r0/plant_trace.csv ends at t = 1 s" in unfinished_text(out)


@pytest.mark.parametrize("sets", [['network.profile="lossy-bursty"'], ['network.profile="satellite"', "duration=20.0"]],
                         ids=["late-answers", "diverging"])
def test_a_fleet_trace_written_as_it_went_is_completed_to_the_file_of_the_result(tmp_path, sets):
    run, _ = simulate_fleet_to_dir(config("fleet.robots=2", *sets), 0, tmp_path / "fleet")
    for robot in (0, 1):
        write_trace(tmp_path / "whole.csv", run.robots[robot].trace)
        assert (tmp_path / "fleet" / "robots" / f"r{robot}" / "trace.csv").read_bytes() == \
            (tmp_path / "whole.csv").read_bytes()
    if "diverging" in str(sets) and not run.diverged:
        pytest.fail("expected the satellite fleet to diverge within 20 s")


def test_a_fleet_runs_closing_line_says_how_to_show_it_and_ncs_show_does_not_repeat_it(tmp_path):
    out = tmp_path / "fleet"
    ran = invoke_ok("simulate", "--robots", "2", "--duration", "1", "--out", str(out)).stdout
    assert f"results in {out} (ncs show {out})" in " ".join(ran.split())
    shown = invoke_ok("show", str(out)).stdout
    assert "fleet: N_up" in shown and "(ncs show" not in shown


# -- aggregation: the fleet block and the headline, from hand-built records -----------------------------------------
def _record(robot: int, iae_ss: float | None, n_updates: int, inside: bool, diverged_at_s: float | None = None,
            sent: int = 10, delivered: int = 8) -> dict:
    """A ``robots`` record as robot_records makes it: a diverged robot has no IAE_ss and is not in the set."""
    link = {"sent": sent, "delivered": delivered, "dropped": sent - delivered, "drops_by_cause": {}}
    return {"robot": robot, "iae_ss": iae_ss, "iac_ss": None if iae_ss is None else 2 * iae_ss,
            "n_updates": n_updates, "in_ultimate_set": inside, "diverged_at_s": diverged_at_s,
            "uplink": dict(link), "downlink": dict(link)}


def test_without_a_divergence_the_fleets_worst_robot_has_the_largest_iae_ss():
    records = [_record(0, 0.10, 100, True), _record(1, 0.30, 120, False), _record(2, 0.05, 90, True)]
    block = fleet_block(records, 0.01)
    assert block["worst"] == {"robot": 1, "iae_ss": 0.30, "in_ultimate_set": False, "diverged_at_s": None}
    assert block["diverged"] == 0 and block["in_ultimate_set"] == 2 and block["all_in_ultimate_set"] is False


def test_the_fleets_worst_robot_is_the_one_that_diverged_first_and_its_counts_cover_every_robot():
    """Robots 1 (at 7.2 s) and 3 (at 5.0 s) diverge: the worst is robot 3; the two that finish are in the set, but
    not every robot is; N_up's total and mean are over all four robots, IAE_ss's mean over the two that finished."""
    records = [_record(0, 0.10, 100, True), _record(1, None, 80, False, 7.2), _record(2, 0.20, 120, True),
               _record(3, None, 50, False, 5.0)]
    block = fleet_block(records, 0.01)
    assert block["worst"] == {"robot": 3, "iae_ss": None, "in_ultimate_set": False, "diverged_at_s": 5.0}
    assert block["diverged"] == 2 and block["in_ultimate_set"] == 2 and block["all_in_ultimate_set"] is False
    assert block["total"]["n_updates"] == 100 + 80 + 120 + 50
    assert block["mean"]["n_updates"] == pytest.approx((100 + 80 + 120 + 50) / 4)
    assert block["mean"]["iae_ss"] == pytest.approx((0.10 + 0.20) / 2)
    assert block["mean"]["iac_ss"] == pytest.approx((0.20 + 0.40) / 2)
    assert block["total"]["sent"].total == 4 * 2 * 10 and block["total"]["delivered"].total == 4 * 2 * 8


def test_a_diverged_robots_record_has_no_figures_and_is_not_in_the_ultimate_set():
    run = simulate_fleet(load_config(None, ["duration=0.5", "fleet.robots=3"]), SEED)
    records = robot_records(run._replace(diverged={1: (0.25, "injected")}))
    assert records[1]["in_ultimate_set"] is False and records[1]["diverged_at_s"] == 0.25
    assert records[1]["iae_ss"] is None and records[1]["iac_ss"] is None
    assert records[1]["ultimate_set_violation"] is None
    assert records[0]["diverged_at_s"] is None and records[0]["iae_ss"] is not None
    block = fleet_block(records, 0.01)
    assert block["all_in_ultimate_set"] is False and block["diverged"] == 1 and block["worst"]["robot"] == 1
    assert block["in_ultimate_set"] == sum(1 for r in (records[0], records[2]) if r["in_ultimate_set"])


def _fleet_summary(worst_iae_ss: float | None, inside: int, robots: int = 3, diverged: int = 0,
                   utilizations: tuple[float, ...] = (0.9, 0.2)) -> dict:
    """A fleet summary as summary.json holds it, reduced to what headline reads."""
    return {"kind": "fleet", "wall_s": 1.5,
            "channel": {f"c{i}": {"utilization": u} for i, u in enumerate(utilizations)},
            "fleet": {"robots": robots, "mean": {"n_updates": 100.0, "iae_ss": 0.2, "iac_ss": 0.4},
                      "worst": {"robot": 0, "iae_ss": worst_iae_ss}, "in_ultimate_set": inside,
                      "all_in_ultimate_set": inside == robots, "diverged": diverged,
                      "total": {"sent": {"uplink": 30, "downlink": 30, "total": 60},
                                "delivered": {"uplink": 25, "downlink": 27, "total": 52},
                                "dropped": {"uplink": 5, "downlink": 3, "total": 8}}}}


def test_a_fleets_headline_counts_what_was_sent_and_the_busiest_channel():
    figures = headline(_fleet_summary(0.3, 3))
    assert figures["messages"] == 60 and figures["dropped"] == 8  # sent (not the 52 delivered), both directions
    assert figures["utilization"] == 0.9  # channels at 0.9 and 0.2: the busiest
    assert headline(_fleet_summary(0.3, 3, utilizations=(0.2, 0.9)))["utilization"] == 0.9
    assert figures["worst_iae_ss"] == 0.3 and figures["in_ultimate_set"] is True and figures["robots"] == 3


def test_a_fleets_headline_is_in_the_set_only_if_every_robot_is_and_a_divergence_is_infinitely_worst():
    assert headline(_fleet_summary(0.3, 2))["in_ultimate_set"] is False  # 2 of 3 robots in the set
    assert headline(_fleet_summary(0.3, 0))["in_ultimate_set"] is False
    diverged = headline(_fleet_summary(None, 2, diverged=1))
    assert diverged["worst_iae_ss"] == math.inf and diverged["diverged"] == 1 and diverged["in_ultimate_set"] is False


def test_a_distributed_single_runs_headline_counts_the_relays_drops_not_the_monitors():
    """The monitor's dropped is sent − delivered as it saw them (in flight included): the relay's counters decide."""
    def side(dropped: int) -> dict:
        return {"sent": 50, "delivered": 50 - dropped, "dropped": dropped}

    summary = {"kind": "run", "n_updates": 40, "iae_ss": 0.2, "iac_ss": 0.5, "wall_s": 2.0, "in_ultimate_set": True,
               "messages": {"uplink": 50, "downlink": 50, "total": 100},
               "links": {"uplink": {"relay": side(3), "monitor": side(4)},
                         "downlink": {"relay": side(2), "monitor": side(7)}}}
    figures = headline(summary)
    assert figures["dropped"] == 3 + 2 and figures["messages"] == 100
    assert figures["robots"] == 1 and figures["diverged"] == 0 and figures["worst_iae_ss"] == 0.2
    assert figures["utilization"] is None  # no channel
