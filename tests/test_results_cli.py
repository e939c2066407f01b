"""Run directories of ``ncs simulate --out``, ``ncs show``, ``ncs ls``, ``ncs table --out`` and a killed run."""

from __future__ import annotations

import csv
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from ncs.cli.app import app
from ncs.config.loading import config_to_dict, load_config
from ncs.experiments.table import LAW_LABELS, PAPER_TABLE_I, TABLE_METRICS
from ncs.loop.metrics import compute_metrics
from ncs.loop.simulation import simulate
from ncs.loop.tracefile import read_csv
from tests.cli_helpers import ROOT, RUNNER
from tests.cli_helpers import invoke_ok as _invoke


def _simulate_dir(out: Path, *args: str) -> dict:
    return json.loads(_invoke("simulate", "--json", "--out", out, *args).stdout)


def test_simulate_out_writes_a_run_directory_equal_to_the_in_memory_run(tmp_path):
    out = tmp_path / "sim"
    payload = _simulate_dir(out, "--duration", "2", "--seed", "4")
    assert sorted(p.name for p in out.iterdir()) == ["config.toml", "status.json", "summary.json", "trace.csv"]
    config = load_config(overrides=["duration=2.0"])
    assert config_to_dict(load_config(out / "config.toml")) == config_to_dict(config)
    trace = simulate(config, 4).trace
    columns = read_csv(out / "trace.csv")
    expected = {"t": trace.t, "x": trace.q[:, 0], "theta_r": trace.q_r[:, 2], "x_e": trace.e[:, 0],
                "s1": trace.s[:, 0], "s2": trace.s[:, 1], "v": trace.u[:, 0], "omega": trace.u[:, 1],
                "lam": trace.lam, "w_norm": trace.w_norm, "rho": trace.rho, "omega_r": trace.omega_r}
    for name, values in expected.items():
        # repr floats round-trip: the file holds the run's own bits.
        np.testing.assert_allclose(columns[name], values, rtol=0, atol=0, err_msg=name)
    np.testing.assert_array_equal(columns["transmit"], trace.transmit)
    summary = json.loads((out / "summary.json").read_text())
    metrics = compute_metrics(trace, config)
    assert summary["kind"] == "simulate" and summary["seed"] == 4 and summary["trigger"] == "event"
    assert summary["n_updates"] == metrics.n_updates == payload["n_updates"]
    np.testing.assert_allclose([summary["iae_ss"], summary["iac_ss"]], [metrics.iae_ss, metrics.iac_ss],
                               rtol=0, atol=0)
    assert payload["out"] == str(out)


def test_show_json_is_the_summary_and_ls_lists_every_kind(tmp_path):
    _simulate_dir(tmp_path / "one", "--duration", "1")
    _simulate_dir(tmp_path / "cmp" / "event", "--duration", "1", "--trigger", "event")
    _simulate_dir(tmp_path / "cmp" / "time", "--duration", "1", "--trigger", "time")
    (tmp_path / "not-a-run").mkdir()
    summary = json.loads((tmp_path / "one" / "summary.json").read_text())
    shown = json.loads(_invoke("show", tmp_path / "one", "--json").stdout)
    assert {k: shown[k] for k in summary} == summary
    compare = json.loads(_invoke("show", tmp_path / "cmp", "--json").stdout)
    assert compare["kind"] == "compare"
    assert compare["time"]["n_updates"] == 101
    np.testing.assert_allclose(compare["update_reduction"], 1 - compare["event"]["n_updates"] / 101,
                               rtol=1e-15, atol=0)
    listing = json.loads(_invoke("ls", tmp_path, "--json").stdout)["runs"]
    by_id = {entry["id"]: entry for entry in listing}
    assert set(by_id) == {"one", "cmp/event", "cmp/time"}
    assert by_id["cmp/time"]["kind"] == "compare/time" and by_id["cmp/time"]["trigger"] == "time"
    assert by_id["one"]["n_updates"] == summary["n_updates"]
    assert by_id["one"]["iae_ss"] == summary["iae_ss"] and by_id["one"]["clock"] == "in-process"
    human = _invoke("ls", tmp_path).output
    assert "cmp/time" in human and "N_up" in human
    assert "iae_ss" in _invoke("show", tmp_path / "one").output
    # A compare's table names the network as a run's does: the profile, else ideal or custom.
    compared = _invoke("show", tmp_path / "cmp").output
    assert re.search(r"network\s*│\s*│\s*ideal\s*│\s*ideal", compared) and "network_profile" not in compared


def test_ls_marks_a_fleets_figures_as_means_over_its_robots(tmp_path):
    fleet = _simulate_dir(tmp_path / "fleet", "--duration", "1", "--robots", "3")
    _simulate_dir(tmp_path / "one", "--duration", "1")
    by_id = {entry["id"]: entry for entry in json.loads(_invoke("ls", tmp_path, "--json").stdout)["runs"]}
    assert (by_id["fleet"]["robots"], by_id["one"]["robots"]) == (3, 1)
    assert by_id["fleet"]["n_updates"] == fleet["fleet"]["mean"]["n_updates"]
    human = " ".join(_invoke("ls", tmp_path).output.split())
    assert "fleet (3 robots)" in human and "a fleet's N_up, IAE_ss and IAC_ss: means over its robots" in human
    alone = " ".join(_invoke("ls", tmp_path / "one").output.split())
    assert "robots" not in alone  # one robot: no note


def test_ls_lists_the_runs_around_a_damaged_one_and_shows_it_with_all(tmp_path):
    """Before: the first damaged summary.json or sweep.json ended the whole listing, exit 2."""
    _simulate_dir(tmp_path / "good", "--duration", "1")
    shutil.copytree(tmp_path / "good", tmp_path / "empty")
    (tmp_path / "empty" / "summary.json").write_text("")
    shutil.copytree(tmp_path / "good", tmp_path / "listed")
    (tmp_path / "listed" / "summary.json").write_text("[1, 2]")
    (tmp_path / "sw").mkdir()
    (tmp_path / "sw" / "sweep.json").write_text("{")
    listing = json.loads(_invoke("ls", tmp_path, "--json").stdout)["runs"]
    assert [r["id"] for r in listing] == ["good"]
    assert "3 run(s) without a summary (failed, interrupted, running or damaged) not shown" in \
        _invoke("ls", tmp_path).output
    every = {r["id"]: r for r in json.loads(_invoke("ls", tmp_path, "--all", "--json").stdout)["runs"]}
    assert sorted(every) == ["empty", "good", "listed", "sw"]
    assert [every[name]["state"] for name in ("empty", "listed", "sw")] == ["damaged"] * 3
    assert every["empty"]["detail"].endswith("empty/summary.json: expected JSON, got unreadable text (Expecting "
                                             "value: line 1 column 1 (char 0))")
    assert every["listed"]["detail"].endswith("listed/summary.json: expected a JSON object, got list")
    assert "sw/sweep.json: expected JSON" in every["sw"]["detail"]


def test_a_compare_is_listed_once_and_shown_with_a_side_gone(tmp_path):
    """ncs ls COMPARE listed each side twice (as its side and as a run); with a side's folder removed, the
    compare was taken for a run, and ncs show failed with "unexpected KeyError" (a careless-input helper)."""
    for trigger in ("event", "time"):
        _simulate_dir(tmp_path / "cmp" / trigger, "--duration", "1", "--trigger", trigger)
    listing = json.loads(_invoke("ls", tmp_path / "cmp", "--json").stdout)["runs"]
    assert sorted((entry["id"], entry["kind"]) for entry in listing) == [("event", "compare/event"),
                                                                          ("time", "compare/time")]
    shutil.rmtree(tmp_path / "cmp" / "time")
    shown = json.loads(_invoke("show", tmp_path / "cmp", "--json").stdout)
    assert shown["kind"] == "compare" and shown["finished"] is False and shown["event"]["n_updates"] == 11
    assert f"time: no folder {tmp_path / 'cmp' / 'time'}" in _invoke("show", tmp_path / "cmp").output
    assert [entry["id"] for entry in json.loads(_invoke("ls", tmp_path, "--json").stdout)["runs"]] == ["cmp/event"]


def test_force_takes_an_earlier_runs_failure_record_too(tmp_path):
    """A failed or interrupted run's failure.json stayed beside the new run's files after --force, and
    ncs show then read the finished run as the failure (found by a careless-input helper)."""
    _simulate_dir(tmp_path / "d", "--duration", "1")
    (tmp_path / "d" / "failure.json").write_text(json.dumps({"error": "interrupted by signal 2"}))
    _simulate_dir(tmp_path / "d", "--duration", "1", "--force")
    assert not (tmp_path / "d" / "failure.json").exists()
    assert json.loads(_invoke("show", tmp_path / "d", "--json").stdout)["state"] == "finished"


def test_an_unfinished_sweep_outside_runs_is_resumed_by_its_path(tmp_path):
    """ncs show's hint said ncs sweep --resume NAME, which looks under runs/ only (a careless-input helper)."""
    _invoke("sweep", "alpha=0.1", "--duration", "0.5", "--out", tmp_path / "done", "--json")
    (tmp_path / "cut").mkdir()
    shutil.copy(tmp_path / "done" / "sweep_spec.json", tmp_path / "cut")
    assert f"ncs sweep --resume {tmp_path / 'cut'} runs what is missing" in " ".join(
        _invoke("show", tmp_path / "cut").output.split())


def test_an_interrupted_sweep_shows_and_lists_the_points_it_finished(tmp_path):
    """ncs show of an interrupted sweep printed an empty table (a careless-input helper)."""
    done = json.loads(_invoke("sweep", "alpha=0.1,0.2", "--duration", "0.5", "--out", tmp_path / "sw",
                              "--json").stdout)
    (tmp_path / "sw" / "sweep.json").unlink()  # as a sweep stopped after its first point leaves it
    second = next(run for run in done["runs"] if run["trigger.alpha"] == 0.2)
    shutil.rmtree(tmp_path / "sw" / second["run_id"])
    shown = json.loads(_invoke("show", tmp_path / "sw", "--json").stdout)
    assert shown["finished"] is False and shown["runs_total"] == 2
    first = next(point for point in done["points"] if point["trigger.alpha"] == 0.1)
    assert shown["points"] == [first]
    assert "1 of 2 runs finished" in _invoke("show", tmp_path / "sw").output
    [entry] = json.loads(_invoke("ls", tmp_path, "--json").stdout)["runs"]
    assert (entry["kind"], entry["runs"], entry["runs_total"], entry["state"]) == ("sweep", 1, 2, "unfinished")
    assert (entry["clock"], entry["backend"], entry["robots"]) == ("in-process", "simulate", None)
    assert entry["date"].endswith("Z")  # UTC, as a run's
    assert "sweep (1 of 2 runs)" in _invoke("ls", tmp_path).output


def test_the_tables_heading_names_both_of_its_laws_whatever_the_scenarios():
    """Its rows are smc and cl_smc; the heading named the scenario's own law (kanayama was run as both)."""
    text = " ".join(_invoke("table", "--seeds", "1", "--duration", "0.5", "--set", "controller.law=smc").output.split())
    assert text.startswith("Table I in simulation: event trigger, smc and cl_smc, 0.5 s, seed 0,")


def test_show_refuses_a_directory_that_is_no_run(tmp_path):
    result = RUNNER.invoke(app, ["show", str(tmp_path)])
    assert result.exit_code != 0
    assert "expected a run, compare or sweep directory" in str(result.exception)


def test_table_out_files_equal_the_per_seed_runs(tmp_path):
    payload = json.loads(_invoke("table", "--seeds", "3", "--duration", "2", "--out", tmp_path, "--json").stdout)
    with open(tmp_path / "table_runs.csv", newline="") as handle:
        runs = list(csv.DictReader(handle))
    with open(tmp_path / "table.csv", newline="") as handle:
        table = {(r["law"], r["metric"]): r for r in csv.DictReader(handle)}
    markdown = (tmp_path / "table.md").read_text()
    for law in ("smc", "cl_smc"):
        config = load_config(overrides=[f'controller.law="{law}"', "duration=2.0"])
        direct = [compute_metrics(simulate(config, seed).trace, config) for seed in range(3)]
        law_runs = [r for r in runs if r["law"] == law]
        assert [int(r["seed"]) for r in law_runs] == [0, 1, 2]
        md_row = next(line for line in markdown.splitlines() if line.startswith(f"| {LAW_LABELS[law]} |"))
        md_cells = [c.strip() for c in md_row.strip("|").split("|")][1:]
        for metric, cell in zip(TABLE_METRICS, md_cells, strict=True):
            values = np.array([getattr(m, metric) for m in direct], dtype=float)
            np.testing.assert_allclose([float(r[metric]) for r in law_runs], values, rtol=0, atol=0)
            row = table[(law, metric)]
            np.testing.assert_allclose(float(row["mean"]), values.mean(), rtol=1e-15, atol=0)
            np.testing.assert_allclose(float(row["std"]), values.std(ddof=1), rtol=1e-12, atol=1e-15)
            assert float(row["paper"]) == PAPER_TABLE_I[law][metric]
            np.testing.assert_allclose(float(row["mean"]), payload["rows"][law][metric]["mean"], rtol=0, atol=0)
            mean_md, std_md, paper_md = re.fullmatch(r"(\S+) ± (\S+) \[(\S+)\]", cell).groups()
            # The Markdown shows 4 significant digits of the mean and 2 of the std.
            np.testing.assert_allclose(float(mean_md), float(row["mean"]), rtol=5e-4, atol=0)
            np.testing.assert_allclose(float(std_md), float(row["std"]), rtol=5e-2, atol=1e-12)
            assert float(paper_md) == PAPER_TABLE_I[law][metric]


@pytest.mark.integration
def test_a_simulation_killed_with_sigkill_leaves_a_readable_trace(tmp_path):
    out = tmp_path / "killed"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    child = subprocess.Popen([sys.executable, "-m", "ncs.cli.app", "simulate", "--out", str(out), "--duration", "5000",
                              "--json"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env,
                             start_new_session=True)
    trace = out / "trace.csv"
    deadline = time.monotonic() + 60.0
    try:
        while True:
            if trace.is_file() and trace.read_bytes().count(b"\n") > 600:
                break
            assert child.poll() is None, child.stderr.read().decode()
            assert time.monotonic() < deadline, "the trace never reached 600 rows"
            time.sleep(0.05)  # polling only: correctness does not depend on this interval
    finally:
        os.killpg(child.pid, signal.SIGKILL)
        child.wait()
    assert child.returncode == -signal.SIGKILL
    assert not (out / "summary.json").exists()
    raw = trace.read_bytes()
    complete_lines = raw.count(b"\n") - 1  # less the header
    columns = read_csv(trace)
    n = columns["t"].size
    assert n == complete_lines >= 600
    np.testing.assert_allclose(columns["t"], np.arange(n) * 0.01, rtol=0, atol=1e-12)
    assert np.all(np.diff(columns["t"]) > 0)
    assert all(np.all(np.isfinite(v)) for k, v in columns.items() if k != "transmit")


def test_cpus_for_the_loop_are_allowed_and_apart() -> None:
    import os

    from ncs.runtime.supervisor import choose_cpus

    loop, monitor = choose_cpus(0.01)
    allowed = os.sched_getaffinity(0)
    assert {loop, monitor} <= allowed
    assert (loop != monitor) == (len(allowed) > 1)


@pytest.mark.parametrize(("clock", "pin_loop", "pins"), [("lockstep", None, True), ("realtime", None, False),
                                                          ("lockstep", False, False), ("realtime", True, True)])
def test_the_loop_is_pinned_by_default_in_lockstep_only(clock: str, pin_loop: bool | None, pins: bool) -> None:
    from ncs.config.scenario import ScenarioConfig
    from ncs.runtime.session import ZenohOptions
    from ncs.runtime.supervisor import RunRequest

    assert RunRequest(ScenarioConfig(), 0, clock, Path("out"), ZenohOptions(), pin_loop=pin_loop).pins_loop is pins


def test_show_of_a_sweep_keeps_the_order_swept_and_its_heading(tmp_path):
    """sweep.json is written with sorted keys: show put network.delay before trigger.alpha, which the sweep's
    own table, sweep.csv and sweep.md have the other way round, and it had no heading (a careless-input helper)."""
    printed = _invoke("sweep", "alpha=0.1", "delay=0,25ms", "--duration", "0.5", "--out", tmp_path / "s").output
    shown = _invoke("show", tmp_path / "s").output
    for text in (printed, shown):
        header = next(line for line in text.splitlines() if "trigger.alpha" in line)
        assert header.index("trigger.alpha") < header.index("network.delay"), header
        assert "(means over 1 seed(s); bold: Pareto front of N_up and IAE_ss)" in " ".join(text.split())
    assert re.search(r"n_updates\s*│\s*control updates", _invoke("show", tmp_path / "s" / next(
        p.name for p in (tmp_path / "s").iterdir() if p.is_dir())).output)
