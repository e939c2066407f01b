"""Sweeps (content-hashed, resumable, parallel), the periodic trigger and the equal-performance baseline."""

from __future__ import annotations

import contextlib
import csv
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from ncs.cli.app import app
from ncs.cli.errors import error_line
from ncs.config.loading import load_config
from ncs.core.errors import ConfigError
from ncs.experiments.baseline import find_baseline, metrics_of, with_trigger
from ncs.experiments.rundir import RunDirError
from ncs.experiments.sweep import (
    SweepError,
    SweepResult,
    SweepSpec,
    check_sweep_dir,
    parse_axis,
    parse_seeds,
    run_id_of,
)
from ncs.loop.metrics import compute_metrics
from ncs.loop.simulation import simulate
from ncs.plant.triggers import PeriodicTrigger
from tests.cli_helpers import invoke_ok

RUNNER = CliRunner()


def _sweep(*args: object) -> dict:
    result = RUNNER.invoke(app, ["sweep", *map(str, args), "--json"])
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)


def test_axes_take_dotted_keys_and_aliases():
    assert parse_axis("alpha=0.05,0.1").key == "trigger.alpha"
    assert parse_axis("alpha=0.05,0.1").values == (0.05, 0.1)
    assert parse_axis("epsilon=0.3").key == "controller.epsilon"
    assert parse_axis("K=2,3").key == "controller.K"
    assert parse_axis("loss=0.1").key == "network.loss"
    assert parse_axis("delay=0.01").key == "network.delay" and parse_axis("jitter=0").key == "network.jitter"
    assert parse_axis("law=smc,cl_smc").values == ("smc", "cl_smc")
    assert parse_axis("surface.k2=1.5").key == "surface.k2"
    assert parse_seeds("3") == (0, 1, 2) and parse_seeds("2-4") == (2, 3, 4) and parse_seeds("5,7") == (5, 7)
    with pytest.raises(SweepError, match="expected KEY=v1,v2"):
        parse_axis("alpha")
    with pytest.raises(SweepError, match="expected N, A-B or a,b,c"):
        parse_seeds("x")


@pytest.mark.parametrize(("text", "match"), [
    ("alpah=0.1,0.2", r"^sweep parameter alpah: expected an alias \(alpha, epsilon, K, .*robots\), a top-level key "
                      r"\(dt, duration, lipschitz_L, allow_violations\) or a dotted key such as trigger\.alpha, got "
                      r"'alpah'; did you mean alpha\?$"),
    ("epsilom=0.1", r"did you mean epsilon\?$"),
    ("durration=5", r"did you mean duration\?$"),
    ("zzz=1", r"got 'zzz'$"),
    ("controller=1", r"got 'controller'$"),  # a section, not a value
])
def test_an_axis_neither_alias_nor_key_is_refused_naming_the_aliases(text, match):
    """Before: the scenario's check refused it, naming only its sections (controller, trigger, …)."""
    with pytest.raises(SweepError, match=match):
        parse_axis(text)


@pytest.mark.parametrize("text", ["alpha=0.1,,0.2", "alpha=0.1,", "alpha=,0.1", "alpha=0.1, ,0.2"])
def test_an_empty_value_among_an_axis_values_is_refused(text):
    """Before: it was dropped, and the sweep ran one point fewer than typed, saying nothing."""
    raw = text.split("=", 1)[1]
    with pytest.raises(SweepError, match=r"^sweep parameter alpha: expected values separated by single commas, got an "
                                         r"empty one in " + re.escape(repr(raw)) + "$"):
        parse_axis(text)
    with pytest.raises(SweepError, match=r"^sweep parameter alpha: expected at least one value, got ''$"):
        parse_axis("alpha=")


def test_an_undotted_top_level_key_is_an_axis():
    assert parse_axis("duration=1,2").key == "duration"
    assert parse_axis("dt=0.01").key == "dt"


@pytest.mark.parametrize(("params", "match"), [
    (("alpha=0.1", "alpha=0.2"), r"^sweep parameter trigger\.alpha \(alpha\): expected it once, .* got it 2 times: "
                                 r"trigger\.alpha=0\.1 and trigger\.alpha=0\.2$"),
    (("alpha=0.1", "trigger.alpha=0.2,0.3"), r"trigger\.alpha \(alpha\): .* 2 times: trigger\.alpha=0\.1 and "
                                             r"trigger\.alpha=0\.2,0\.3$"),
    (("surface.k2=1", "epsilon=0.2", "surface.k2=2", "surface.k2=3"), r"^sweep parameter surface\.k2: .* 3 times"),
])
def test_a_parameter_swept_twice_is_refused(params, match):
    """Before: the later axis overwrote the earlier's value in every point, so only its values ran."""
    with pytest.raises(SweepError, match=match):
        SweepSpec(tuple(parse_axis(p) for p in params), ("event",), (0,))


def test_points_set_typed_values_parsed_once():
    spec = SweepSpec((parse_axis("delay=20ms,0.05"), parse_axis("law=smc")), ("event", "time"), (0,),
                     sets=("network.loss=2%",), duration=1.0)
    assert spec.axes[0].values == ("20ms", 0.05)  # as read from the text, once; the model parses the units
    points = spec.points()
    assert [(p.params, p.trigger) for p in points] == [
        ((("network.delay", "20ms"), ("controller.law", "smc")), "event"),
        ((("network.delay", "20ms"), ("controller.law", "smc")), "time"),
        ((("network.delay", 0.05), ("controller.law", "smc")), "event"),
        ((("network.delay", 0.05), ("controller.law", "smc")), "time")]
    for point in points:
        expected = load_config(overrides=["network.loss=2%", f"network.delay={dict(point.params)['network.delay']}",
                                          "controller.law=smc", f"trigger.kind={point.trigger}", "duration=1.0"])
        assert point.config == expected


def test_run_ids_are_content_hashes_of_config_seed_and_backend():
    a = load_config(overrides=["duration=2.0"])
    b = load_config(overrides=["duration=2.0", "trigger.alpha=0.15"])  # the default, spelt out
    c = load_config(overrides=["duration=2.0", "trigger.alpha=0.2"])
    assert run_id_of(a, 0, "simulate") == run_id_of(b, 0, "simulate")
    assert len({run_id_of(a, 0, "simulate"), run_id_of(c, 0, "simulate"), run_id_of(a, 1, "simulate"),
                run_id_of(a, 0, "distributed")}) == 4


def test_sweep_writes_runs_tables_and_json_that_agree(tmp_path):
    out = tmp_path / "sw"
    payload = _sweep("alpha=0.1,0.2", "--seeds", "2", "--duration", "2", "--jobs", "1", "--out", out)
    assert len(payload["runs"]) == 4 and len(payload["ran"]) == 4 and payload["skipped"] == []
    for row in payload["runs"]:
        config = load_config(overrides=[f"trigger.alpha={row['trigger.alpha']}", "duration=2.0"])
        metrics = compute_metrics(simulate(config, row["seed"]).trace, config)
        assert row["n_updates"] == metrics.n_updates
        np.testing.assert_allclose([row["iae_ss"], row["iac_ss"]], [metrics.iae_ss, metrics.iac_ss], rtol=0, atol=0)
        summary = json.loads((out / row["run_id"] / "summary.json").read_text())
        assert summary["iae_ss"] == row["iae_ss"]
    with open(out / "sweep.csv", newline="") as handle:
        csv_rows = list(csv.DictReader(handle))
    md_lines = [[c.strip() for c in line.strip("|").split("|")] for line in (out / "sweep.md").read_text().splitlines()]
    md_rows = [dict(zip(md_lines[0], cells, strict=True)) for cells in md_lines[2:]]
    assert len(csv_rows) == len(md_rows) == len(payload["points"]) == 2
    for point, csv_row, md_row in zip(payload["points"], csv_rows, md_rows, strict=True):
        seeds = [r for r in payload["runs"] if r["trigger.alpha"] == point["trigger.alpha"]]
        np.testing.assert_allclose(float(csv_row["iae_ss"]), np.mean([r["iae_ss"] for r in seeds]), rtol=1e-15, atol=0)
        np.testing.assert_allclose(float(csv_row["iae_ss"]), point["iae_ss"], rtol=0, atol=0)
        assert md_row["trigger.alpha"] == csv_row["trigger.alpha"]
        for metric in ("n_updates", "iae_ss", "iac_ss"):
            # The Markdown shows 4 significant digits.
            np.testing.assert_allclose(float(md_row[metric]), float(csv_row[metric]), rtol=5e-4, atol=0)
    shown = json.loads(RUNNER.invoke(app, ["show", str(out), "--json"]).stdout)
    assert shown["kind"] == "sweep" and shown["points"] == payload["points"]


def test_a_restarted_sweep_reruns_only_the_unfinished_run(tmp_path):
    out = tmp_path / "sw"
    first = _sweep("epsilon=0.4,0.5,0.6", "--duration", "1", "--jobs", "1", "--out", out)
    victim = first["runs"][1]["run_id"]
    (out / victim / "summary.json").unlink()  # as if killed before its summary was written
    kept = {r["run_id"]: (out / r["run_id"] / "summary.json").stat().st_mtime_ns
            for r in first["runs"] if r["run_id"] != victim}
    second = _sweep("epsilon=0.4,0.5,0.6", "--duration", "1", "--jobs", "1", "--out", out)
    assert second["ran"] == [victim]
    assert sorted(second["skipped"]) == sorted(kept)
    for run_id, mtime in kept.items():
        assert (out / run_id / "summary.json").stat().st_mtime_ns == mtime
    assert [r["iae_ss"] for r in second["runs"]] == [r["iae_ss"] for r in first["runs"]]


def _fleet_seed(worst_iae_ss: float | None, all_in: bool, diverged: int, utilization: float, sent: int) -> dict:
    """One seed's fleet summary of three robots, reduced to what the sweep's headline reads."""
    return {"kind": "fleet", "wall_s": 1.0, "channel": {"air": {"utilization": utilization}},
            "fleet": {"robots": 3, "mean": {"n_updates": 50.0, "iae_ss": 0.1, "iac_ss": 0.2},
                      "worst": {"robot": 0, "iae_ss": worst_iae_ss}, "in_ultimate_set": 3 if all_in else 1,
                      "all_in_ultimate_set": all_in, "diverged": diverged,
                      "total": {"sent": {"total": sent}, "dropped": {"total": sent // 10}}}}


def test_a_fleet_points_row_takes_the_worst_seed_and_means_over_the_seeds():
    """Seed 0 clean (worst IAE_ss 0.2, every robot in the set); seed 1 with a robot out of the set and one diverged:
    the point's worst IAE_ss is inf, it is not in the set, one robot diverged (the most in a seed), and messages,
    drops and utilization are the seeds' means."""
    spec = SweepSpec((parse_axis("robots=3"),), ("event",), (0, 1), duration=1.0)
    points = spec.points()
    summaries = (_fleet_seed(0.2, True, 0, 0.4, 100), _fleet_seed(None, False, 1, 0.6, 200))
    result = SweepResult(spec, Path("unused"), tuple(points), summaries, tuple(p.run_id for p in points), ())
    [row] = result.fleet_rows()
    assert row["n_seeds"] == 2 and row["robots"] == 3
    assert row["worst_iae_ss"] == float("inf") and row["in_ultimate_set"] is False and row["diverged"] == 1
    assert row["messages"] == pytest.approx((100 + 200) / 2) and row["dropped"] == pytest.approx((10 + 20) / 2)
    assert row["utilization"] == pytest.approx((0.4 + 0.6) / 2)
    # both seeds clean: the larger worst IAE_ss, and in the set
    clean = SweepResult(spec, Path("unused"), tuple(points),
                        (_fleet_seed(0.2, True, 0, 0.4, 100), _fleet_seed(0.5, True, 0, 0.6, 100)), (), ())
    [row] = clean.fleet_rows()
    assert row["worst_iae_ss"] == 0.5 and row["in_ultimate_set"] is True and row["diverged"] == 0
    # two seeds that diverge: the most robots that diverged in one seed, not their sum
    twice = SweepResult(spec, Path("unused"), tuple(points),
                        (_fleet_seed(None, False, 1, 0.4, 100), _fleet_seed(None, False, 2, 0.6, 100)), (), ())
    assert twice.fleet_rows()[0]["diverged"] == 2


def _spec(*params: str) -> SweepSpec:
    return SweepSpec(tuple(parse_axis(p) for p in params), ("event",), (0,), duration=1.0)


def _lay_out(path: Path, layout: str) -> None:
    """A directory as a user may give to --out: what is in it, by name."""
    files = {"empty": [], "own files": ["notes.txt"],
             "run": ["config.toml", "trace.csv", "status.json", "summary.json"],
             "compare": ["compare.json", "status.json", "event/summary.json", "time/summary.json"],
             "run and own files": ["trace.csv", "summary.json", "notes.txt"],
             "same sweep": ["sweep_spec.json", "sweep.csv", "8d7442548739/summary.json"],
             "other sweep": ["sweep_spec.json", "sweep.csv", "sweep.json", "pareto.png", "4cfa9932a829/summary.json",
                             ".4cfa9932a829.incoming-x/trace.csv"],
             "other sweep and own files": ["sweep_spec.json", "sweep.csv", "4cfa9932a829/summary.json", "notes.md"],
             "unreadable sweep": ["sweep_spec.json", "sweep.csv"]}[layout]
    path.mkdir()
    for name in files:
        (path / name).parent.mkdir(parents=True, exist_ok=True)
        (path / name).write_text("{}")
    if "sweep" in layout and layout != "unreadable sweep":
        spec = _spec("alpha=0.1") if layout == "same sweep" else _spec("alpha=0.2")
        (path / "sweep_spec.json").write_text(json.dumps(spec.as_dict()))


@pytest.mark.parametrize(("layout", "force", "match"), [
    ("empty", False, None),
    ("same sweep", False, None),  # a rerun: it runs what is missing
    ("same sweep", True, None),  # and keeps what is finished, --force or not
    ("own files", False, r"^--out: expected a new or empty directory, or this sweep's own, got '.*/out', which "
                         r"holds files that are not a sweep's \(choose another --out\)$"),
    ("own files", True, r"holds files that are not a sweep's"),
    ("run", False, r"^--out: .*, which holds the run 'out' already \(--force replaces it, or choose another --out\)$"),
    ("run", True, None),
    ("compare", False, r"which holds the compare 'out' already \(--force replaces it"),
    ("compare", True, None),
    ("run and own files", True, r"which holds the run 'out' and files that are not its \(notes\.txt; choose another"),
    ("other sweep", False, r"which holds another sweep \(of other arguments.*\) already \(--force replaces it"),
    ("other sweep", True, None),
    ("other sweep and own files", True, r"which holds another sweep .* files that are not its \(notes\.md;"),
    ("unreadable sweep", False, r"which holds another sweep \(of other arguments, or an unreadable sweep_spec"),
])
def test_a_sweep_goes_into_a_new_directory_its_own_or_with_force_a_replaced_one(tmp_path, layout, force, match):
    out = tmp_path / "out"
    _lay_out(out, layout)
    before = sorted(p.relative_to(out) for p in out.rglob("*"))
    if match is not None:
        with pytest.raises(RunDirError, match=match):
            check_sweep_dir(out, _spec("alpha=0.1"), force)
        assert sorted(p.relative_to(out) for p in out.rglob("*")) == before  # nothing touched
        return
    replaced = check_sweep_dir(out, _spec("alpha=0.1"), force)
    assert sorted(replaced) == (sorted(out.iterdir()) if layout not in ("empty", "same sweep") else [])


def test_a_sweep_extended_with_force_keeps_the_runs_it_shares(tmp_path):
    out = tmp_path / "out"
    _lay_out(out, "same sweep")  # alpha=0.1, its run 8d7442548739
    with pytest.raises(RunDirError, match="which holds another sweep"):
        check_sweep_dir(out, _spec("alpha=0.1,0.2"))
    assert check_sweep_dir(out, _spec("alpha=0.1,0.2"), force=True) == [out / "sweep.csv", out / "sweep_spec.json"]


@pytest.mark.parametrize(("layout", "args", "left"), [
    ("own files", (), ["notes.txt"]),
    ("run", (), ["config.toml", "status.json", "summary.json", "trace.csv"]),
    ("other sweep", (), [".4cfa9932a829.incoming-x", "4cfa9932a829", "pareto.png", "sweep.csv", "sweep.json",
                         "sweep_spec.json"]),
    ("other sweep", ("--force",), ["8d7442548739", "sweep.csv", "sweep.json", "sweep.md", "sweep_runs.csv",
                                   "sweep_spec.json"]),
    ("run", ("--force",), ["8d7442548739", "sweep.csv", "sweep.json", "sweep.md", "sweep_runs.csv", "sweep_spec.json"]),
])
def test_sweep_out_refuses_what_is_not_its_own_before_writing_and_force_replaces_it(tmp_path, layout, args, left):
    """Before: every one ran, mixing the sweep's files into the folder (a run then listed as a sweep)."""
    out = tmp_path / "out"
    _lay_out(out, layout)
    result = RUNNER.invoke(app, ["sweep", "alpha=0.1", "--duration", "1", "--jobs", "1", "--out", str(out), *args])
    if args:
        assert result.exit_code == 0, result.output
        assert json.loads((out / "sweep_spec.json").read_text()) == _spec("alpha=0.1").as_dict()
    else:
        assert isinstance(result.exception, RunDirError) and error_line(result.exception)[1] == 2, result.output
    assert sorted(p.name for p in out.iterdir()) == left


@pytest.mark.parametrize("under_runs", [True, False])
def test_an_interrupted_sweep_says_how_far_it_got_and_the_resume_it_prints_works(tmp_path, monkeypatch, under_runs):
    """Before: only 'interrupted by signal 2 (SIGINT, Ctrl-C): the sweep was stopped'."""
    from ncs.core.errors import Interrupted
    from ncs.experiments import sweep

    monkeypatch.chdir(tmp_path)
    spec = _spec("alpha=0.1,0.2,0.3")
    directory = spec.default_dir() if under_runs else tmp_path / "elsewhere" / "sw"
    real, calls = sweep.execute_point, []

    def ctrl_c_in_the_second(*args):
        calls.append(args)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*args)

    monkeypatch.setattr(sweep, "execute_point", ctrl_c_in_the_second)
    with pytest.raises(Interrupted) as stopped:
        sweep.run_sweep(spec, directory, jobs=1)
    ref = str(directory) if not under_runs else directory.name
    assert str(stopped.value) == (f"interrupted by signal 2 (SIGINT, Ctrl-C): the sweep was stopped with 1 of 3 runs "
                                  f"finished; what it wrote is in {directory} (ncs sweep --resume {ref} runs the rest)")
    monkeypatch.setattr(sweep, "execute_point", real)
    resumed = _sweep("--resume", ref, "--jobs", "1")
    assert len(resumed["ran"]) == 2 and resumed["skipped"] == [calls[0][3].name]


@pytest.mark.slow
def test_sweep_in_spawned_workers_with_both_triggers_and_a_pareto_figure(tmp_path):
    out = tmp_path / "sw"
    payload = _sweep("alpha=0.1,0.3", "--trigger", "both", "--duration", "1", "--jobs", "2", "--out", out,
                     "--plot", "--format", "png")
    assert sorted({r["trigger"] for r in payload["runs"]}) == ["event", "time"]
    assert all(r["n_updates"] == 101 for r in payload["runs"] if r["trigger"] == "time")
    assert (out / "pareto.png").read_bytes()[:4] == b"\x89PNG"
    points = payload["points"]
    best_iae = min(p["iae_ss"] for p in points)
    fewest = min(p["n_updates"] for p in points)
    # The point with the fewest updates and the one with the lowest error are always on the front.
    assert any(p["pareto"] and p["n_updates"] == fewest for p in points)
    assert any(p["pareto"] and p["iae_ss"] == best_iae for p in points)


def test_periodic_trigger_with_period_one_is_the_time_trigger_bit_for_bit():
    time_config = load_config(overrides=['trigger.kind="time"', "duration=2.0"])
    periodic = load_config(overrides=['trigger.kind="periodic"', "trigger.period=1", "duration=2.0"])
    assert simulate(time_config, 3).trace.max_abs_difference(simulate(periodic, 3).trace) == 0.0


def test_periodic_trigger_transmits_at_multiples_of_its_period():
    config = load_config(overrides=['trigger.kind="periodic"', "trigger.period=7", "duration=2.0"])
    trace = simulate(config, 0).trace
    np.testing.assert_array_equal(np.flatnonzero(trace.transmit), np.arange(0, 201, 7))
    with pytest.raises(ConfigError, match=r"trigger\.period: expected an integer ≥ 1, got 0"):
        load_config(overrides=["trigger.period=0"])
    with pytest.raises(ConfigError, match=r"trigger\.period"):
        PeriodicTrigger(0)


def test_baseline_scans_periods_and_keeps_the_longest_no_worse_one():
    # A coarse threshold makes event triggering track worse than sampling every dt, so a baseline exists.
    config = load_config(overrides=["duration=2.0", "trigger.alpha=0.6"])
    result = find_baseline(config, 0, jobs=1, max_period=8, patience=3)
    event = metrics_of(with_trigger(config, "event"), 0)
    assert result.event["n_updates"] == event["n_updates"]
    periods = [p.period for p in result.curve]
    assert periods == list(range(1, len(periods) + 1))
    for point in result.curve:
        direct = metrics_of(with_trigger(config, "periodic", point.period), 0)
        assert point.n_updates == direct["n_updates"] == len(range(0, 201, point.period))
        assert point.no_worse == (direct["iae_ss"] <= event["iae_ss"])
    good = [p.period for p in result.curve if p.no_worse]
    assert result.best is not None and result.best.period == max(good)
    np.testing.assert_allclose(result.reduction_vs_baseline, 1 - event["n_updates"] / result.best.n_updates,
                               rtol=1e-15, atol=0)
    np.testing.assert_allclose(result.reduction_vs_dt, 1 - event["n_updates"] / 201, rtol=1e-15, atol=0)


def test_baseline_command_json_and_files(tmp_path: Path):
    result = RUNNER.invoke(app, ["baseline", "--duration", "1", "--max-period", "4", "--jobs", "1", "--out",
                                 str(tmp_path), "--json"])
    assert result.exit_code == 0, result.output
    payload = json.loads(result.stdout)
    with open(tmp_path / "baseline.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert [int(r["period"]) for r in rows] == [p["period"] for p in payload["curve"]]
    np.testing.assert_allclose([float(r["iae_ss"]) for r in rows], [p["iae_ss"] for p in payload["curve"]],
                               rtol=0, atol=0)
    assert payload["stopped_by"] in ("max_period", "patience")


@pytest.mark.integration
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_stops_a_sweep_and_its_workers_at_once_as_one_line(tmp_path, signum):
    """Ctrl-C reaches the whole process group (the sweep and its workers); SIGTERM only the sweep."""
    out = tmp_path / "sweep"
    sweep = subprocess.Popen([sys.executable, "-m", "ncs.cli.entry", "sweep", "alpha=0.1,0.2,0.3,0.4", "--seeds", "4",
                              "--duration", "400", "--jobs", "2", "--out", str(out)],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    deadline = time.monotonic() + 60
    while len(list(out.glob("*/status.json"))) < 2:  # both workers are past their start-up, in a point
        assert time.monotonic() < deadline and sweep.poll() is None, sweep.communicate()
        time.sleep(0.05)
    if signum == signal.SIGINT:
        os.killpg(sweep.pid, signum)
    else:
        os.kill(sweep.pid, signum)
    _, stderr = sweep.communicate(timeout=30)  # a 400-s point takes minutes: only the signal ends it sooner
    assert sweep.returncode == 128 + signum, stderr
    assert re.fullmatch(rf"error: interrupted by signal {int(signum)} \(.*\): the sweep was stopped with [0-2] of 16 "
                        rf"runs finished; what it wrote is in {re.escape(str(out))} \(ncs sweep --resume "
                        rf"{re.escape(str(out))} runs the rest\)", stderr.strip().splitlines()[-1]), stderr
    assert "Traceback" not in stderr
    states = [json.loads(p.read_text())["state"] for p in out.glob("*/status.json")]
    assert "interrupted" in states and "running" not in states, states
    deadline = time.monotonic() + 10.0  # the workers and multiprocessing's resource tracker leave on their own
    with contextlib.suppress(ProcessLookupError):
        while time.monotonic() < deadline:
            os.killpg(sweep.pid, 0)
            time.sleep(0.1)
        pytest.fail("a worker of the sweep outlived it by 10 s")


def test_a_workers_first_sigterm_interrupts_its_point_and_a_second_is_ignored(tmp_path):
    """The pool terminates every worker again once one has left (a broken pool): that second SIGTERM
    must not interrupt the worker while it writes its point's status as interrupted."""
    from ncs.core.errors import Interrupted
    from ncs.experiments import sweep
    from ncs.experiments.rundir import read_status, recording_status

    previous = signal.signal(signal.SIGTERM, sweep._interrupt_once)
    try:
        with pytest.raises(Interrupted, match="the sweep was stopped"), recording_status(tmp_path / "p", kind="run"):
            signal.raise_signal(signal.SIGTERM)
            pytest.fail("the first SIGTERM did not interrupt")
        assert signal.getsignal(signal.SIGTERM) == signal.SIG_IGN
        signal.raise_signal(signal.SIGTERM)  # ignored now
    finally:
        signal.signal(signal.SIGTERM, previous)
    assert read_status(tmp_path / "p")["state"] == "interrupted"


POINT_CHILD = """
import os, pathlib, signal, sys
out = pathlib.Path(sys.argv[1])
def stop(signum, frame):
    out.write_text(f"{signum} {os.getsid(0) == os.getpid()}")  # what a run records as interrupted
    sys.exit(130)
signal.signal(signal.SIGINT, stop)
os.kill(os.getppid(), signal.SIGUSR1)  # the sweep is interrupted while it waits for this point
signal.pause()
"""


def test_an_interrupted_distributed_point_is_told_and_given_the_time_to_record_it(tmp_path):
    """Before: the wait's end killed ``ncs run`` at once (its status.json kept saying running)."""
    from ncs.core.errors import Interrupted
    from ncs.experiments.sweep import run_point_process

    def interrupt(signum, _frame):
        raise Interrupted(signum)

    previous = signal.signal(signal.SIGUSR1, interrupt)
    try:
        with pytest.raises(Interrupted, match=f"signal {int(signal.SIGUSR1)}"):
            run_point_process([sys.executable, "-c", POINT_CHILD, str(tmp_path / "said")], dict(os.environ))
    finally:
        signal.signal(signal.SIGUSR1, previous)
    # Told once, with SIGINT, in a session of its own (a Ctrl-C at the terminal reaches the sweep only).
    assert (tmp_path / "said").read_text() == f"{int(signal.SIGINT)} True"


@pytest.mark.integration
@pytest.mark.lockstep
def test_a_distributed_sweep_of_fleets_is_the_simulated_sweep(tmp_path):
    """Each fleet point of ``--backend distributed`` runs the fleet's processes (as ``ncs run --robots N``),
    and its results and every robot's trace equal the in-process backend's. (Before, such a point was refused.)"""
    runs = {}
    for backend in ("simulate", "distributed"):
        payload = json.loads(invoke_ok("sweep", "robots=1,2", "--duration", "2", "--backend", backend, "--jobs", "1",
                                       "--out", tmp_path / backend, "--json").stdout)
        runs[backend] = payload["runs"]
    key = ("fleet.robots", "n_updates", "iae_ss", "iac_ss")
    assert [[r[k] for k in key] for r in runs["distributed"]] == [[r[k] for k in key] for r in runs["simulate"]]
    fleet = {b: next(r["run_id"] for r in runs[b] if r["fleet.robots"] == 2) for b in runs}
    for robot in ("r0", "r1"):
        simulated, distributed = (tmp_path / b / fleet[b] / "robots" / robot / "trace.csv" for b in runs)
        assert distributed.read_bytes() == simulated.read_bytes(), robot
    assert json.loads((tmp_path / "distributed" / fleet["distributed"] / "summary.json").read_text())["clock"] \
        == "lockstep"
