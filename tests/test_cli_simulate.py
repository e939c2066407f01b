"""The ``ncs simulate`` and ``ncs table`` commands through Typer's test runner."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from ncs.cli.app import app
from ncs.config.loading import load_config
from ncs.core.errors import ConstraintViolation
from ncs.experiments.table import PAPER_TABLE_I, TABLE_METRICS
from ncs.loop.metrics import compute_metrics
from ncs.loop.simulation import simulate

RUNNER = CliRunner()
KEYS = ("n_updates", "iae_ss", "iac_ss", "min_inter_event_s", "in_ultimate_set")


def _invoke(*args: str):
    return RUNNER.invoke(app, list(args))


def test_simulate_json_matches_a_direct_run():
    result = _invoke("simulate", "--json", "--duration", "5")
    assert result.exit_code == 0, result.output
    payload = json.loads(result.stdout)  # exactly one JSON object
    assert isinstance(payload, dict)
    assert set(KEYS) <= set(payload)
    config = load_config(overrides=["duration=5.0"])
    metrics = compute_metrics(simulate(config, 0).trace, config)
    assert payload["n_updates"] == metrics.n_updates
    assert payload["in_ultimate_set"] == metrics.in_ultimate_set
    np.testing.assert_allclose(
        [payload["iae_ss"], payload["iac_ss"], payload["min_inter_event_s"]],
        [metrics.iae_ss, metrics.iac_ss, metrics.min_inter_event_s],
        rtol=1e-12,
        atol=0,
    )
    assert payload["n_samples"] == 501
    assert payload["seed"] == 0 and payload["trigger"] == "event" and payload["law"] == "cl_smc"


def test_simulate_flags_reach_the_config():
    result = _invoke(
        "simulate", "--json", "--duration", "5", "--trigger", "time", "--law", "smc", "--seed", "3"
    )
    assert result.exit_code == 0, result.output
    payload = json.loads(result.stdout)
    assert payload["n_updates"] == 501  # every sample, both ends
    assert payload["trigger"] == "time" and payload["law"] == "smc" and payload["seed"] == 3
    config = load_config(overrides=['trigger.kind="time"', 'controller.law="smc"', "duration=5.0"])
    metrics = compute_metrics(simulate(config, 3).trace, config)
    np.testing.assert_allclose(payload["iae_ss"], metrics.iae_ss, rtol=1e-12, atol=0)


def test_simulate_set_override_reaches_the_config():
    result = _invoke(
        "simulate",
        "--json",
        "--duration",
        "5",
        "--set",
        "trigger.alpha=0.3",
        "--set",
        "trigger.c1=2.2",
    )
    assert result.exit_code == 0, result.output
    config = load_config(overrides=["trigger.alpha=0.3", "trigger.c1=2.2", "duration=5.0"])
    metrics = compute_metrics(simulate(config, 0).trace, config)
    assert json.loads(result.stdout)["n_updates"] == metrics.n_updates


def test_simulate_refuses_a_config_violating_19():
    result = _invoke("simulate", "--set", "trigger.c1=1.0")
    assert result.exit_code != 0
    assert isinstance(result.exception, ConstraintViolation)
    assert "(19)" in str(result.exception)
    assert "trigger.c1" in str(result.exception)


def test_simulate_allow_violations_runs_anyway():
    result = _invoke(
        "simulate", "--json", "--duration", "1", "--set", "trigger.c1=1.0", "--allow-violations"
    )
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["n_samples"] == 101


def test_simulate_refuses_an_unknown_trigger_alias():
    result = _invoke("simulate", "--trigger", "sometimes", "--duration", "1")
    assert result.exit_code != 0
    assert "sometimes" in result.output


def test_table_json_rows():
    result = _invoke("table", "--seeds", "2", "--duration", "5", "--json")
    assert result.exit_code == 0, result.output
    payload = json.loads(result.stdout)
    assert payload["seeds"] == 2
    assert set(payload["rows"]) == {"smc", "cl_smc"}
    for law, row in payload["rows"].items():
        config = load_config(overrides=[f'controller.law="{law}"', "duration=5.0"])
        runs = [compute_metrics(simulate(config, seed).trace, config) for seed in (0, 1)]
        assert set(row) == set(TABLE_METRICS)
        for metric in TABLE_METRICS:
            values = np.array([getattr(m, metric) for m in runs], dtype=float)
            assert set(row[metric]) == {"mean", "std", "paper"}
            np.testing.assert_allclose(row[metric]["mean"], values.mean(), rtol=1e-12, atol=0)
            np.testing.assert_allclose(
                row[metric]["std"], values.std(ddof=1), rtol=1e-12, atol=1e-15
            )
            assert row[metric]["paper"] == PAPER_TABLE_I[law][metric]
    assert set(payload["concurrent_learning_improves"]) == set(TABLE_METRICS)


@pytest.mark.parametrize(
    "args", [["simulate", "--duration", "1"], ["table", "--seeds", "1", "--duration", "1"]]
)
def test_human_readable_output(args):
    result = _invoke(*args)
    assert result.exit_code == 0, result.output
    assert "n_updates" in result.output or "N_up" in result.output


@pytest.mark.parametrize(("clocks", "notes"), [
    (("lockstep",), ["lockstep latency"]),
    (("realtime",), ["tick lateness"]),
    (("lockstep", "realtime"), ["tick lateness", "lockstep latency"]),
])
def test_the_timing_table_says_what_its_wall_clock_figures_are(clocks, notes) -> None:
    from ncs.cli.app import _timing_table

    stats = {"n": 3, "p50": 1.0, "p99": 2.0, "max": 3.0}
    runs = {clock: {"clock": clock, "latency_ms": stats, **({"tick_lateness_ms": stats} if clock == "realtime" else {})}
            for clock in clocks}
    caption = _timing_table(runs).caption
    assert [note.split(":")[0] for note in caption.split("; ")] == notes
    if "lockstep latency" in notes:
        assert "not these" in caption  # the simulated delays are the link model's
