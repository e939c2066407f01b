"""One summary schema (loop/summary.py, docs/summary.md): every kind of run's summary.json and --json validate."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest
from pydantic import ValidationError

from ncs.config.loading import load_config
from ncs.loop.metrics import compute_metrics
from ncs.loop.simulation import simulate
from ncs.loop.summary import (
    CompareSummary,
    DistributedSummary,
    SimulateSummary,
    json_schema,
    json_schema_text,
    parse_summary,
)
from ncs.runtime.supervisor import distributed_summary, monitor_counts
from tests.cli_helpers import ROOT
from tests.cli_helpers import invoke_ok as _invoke

SCHEMA_FILE = ROOT / "docs" / "summary.schema.json"
DOC = ROOT / "docs" / "summary.md"
NASTY_NETWORK_SETS = ('network.profile="wifi-congested"', "network.corrupt=0.05", "network.duplicate=0.05")
#: The same run's command-line arguments.
NASTY_RUN = ("--duration", "3", "--seed", "3", "--trigger", "time", "--profile", "wifi-congested",
             "--set", "network.corrupt=0.05", "--set", "network.duplicate=0.05")


def _validated(text: str, kind: type) -> dict:
    """The JSON object in ``text``, after checking (strictly) that it is a summary of ``kind``."""
    assert isinstance(parse_summary(text), kind)
    return json.loads(text)


def test_the_committed_json_schema_is_the_models_schema() -> None:
    # Regenerate with: python -m ncs.loop.summary docs/summary.schema.json
    assert SCHEMA_FILE.read_text() == json_schema_text()


def test_docs_document_every_field_of_the_schema() -> None:
    doc = DOC.read_text()
    names = {name for definition in json_schema()["$defs"].values() for name in definition.get("properties", {})}
    undocumented = sorted(n for n in names if not re.search(rf"`(?:[\w.]+\.)?{n}(?:\.[\w.]+)?`", doc))
    assert not undocumented


def test_simulate_json_without_out_is_a_simulate_summary() -> None:
    payload = _validated(_invoke("simulate", "--json", "--duration", "2").stdout, SimulateSummary)
    assert payload["kind"] == "simulate" and payload["clock"] == "in-process" and payload["schema_version"] == 1
    assert payload["run_id"] == "in-process" and "out" not in payload
    assert payload["duration_s"] == 2.0 and payload["dt"] == 0.01 and payload["network_profile"] is None


def test_simulate_out_writes_the_summary_it_prints(tmp_path: Path) -> None:
    out = tmp_path / "sim"
    printed = _validated(_invoke("simulate", "--json", "--duration", "2", "--profile", "satellite",
                                 "--out", out).stdout, SimulateSummary)
    written = _validated((out / "summary.json").read_text(), SimulateSummary)
    assert printed == {**written, "out": str(out)}
    assert written["run_id"] == "sim" and written["network_profile"] == "satellite"


def test_in_process_counters_are_the_emulators_and_the_receivers_add_up() -> None:
    # Time-triggered over a congested link that also corrupts and duplicates: every counter moves.
    config = load_config(overrides=['trigger.kind="time"', *NASTY_NETWORK_SETS, "duration=3.0"])
    reference = simulate(config, 3)
    summary = _invoke("simulate", "--json", *NASTY_RUN).stdout
    payload = _validated(summary, SimulateSummary)
    for direction in ("uplink", "downlink"):
        assert set(payload["links"][direction]) == {"emulator"}  # no relay ran
        assert payload["links"][direction]["emulator"] == reference.links[direction]
        assert payload["messages"][direction] == reference.links[direction]["sent"]
    assert payload["messages"]["total"] == payload["messages"]["uplink"] + payload["messages"]["downlink"]
    controller, plant = payload["receivers"]["controller"], payload["receivers"]["plant"]
    assert payload["receivers"] == reference.receivers
    # One command per measurement used.
    assert controller["used"] == controller["received"] - controller["stale"] == payload["messages"]["downlink"]
    assert controller["received"] + controller["rejected"] == payload["links"]["uplink"]["emulator"]["delivered"]
    assert plant["received"] + plant["rejected"] == payload["links"]["downlink"]["emulator"]["delivered"]
    assert plant["applied"] + plant["stale"] <= plant["received"]
    for counter in ("dropped", "corrupted", "duplicated", "reordered"):
        assert payload["links"]["uplink"]["emulator"][counter] > 0, counter
    assert min(controller["stale"], controller["rejected"], plant["stale"], plant["rejected"]) > 0


def _fake_reports() -> dict[str, dict]:
    link = {"sent": 5, "delivered": 4, "dropped": 1, "duplicated": 0, "reordered": 0, "corrupted": 0, "rejected": 0,
            "bytes": 500, "in_flight": 0, "bytes_delivered": 400, "drops_by_cause": {"loss": 1},
            "queue_delay_ms": {"mean": 0.0, "max": 0.0}}
    stats = {"p50": 1.0, "p99": 2.0, "max": 2.0, "mean": 1.2, "n": 4}
    return {
        "relay": {"links": {"uplink": link, "downlink": {**link, "sent": 4, "delivered": 4, "dropped": 0,
                                                         "drops_by_cause": {}}}},
        "monitor": {"keys": {"r0/uplink/tx": {"messages": 5, "bytes": 500},
                             "r0/uplink/rx": {"messages": 4, "bytes": 400},
                             "r0/downlink/tx": {"messages": 4, "bytes": 400},
                             "r0/downlink/rx": {"messages": 4, "bytes": 400}}},
        "controller": {"counters": {"commands_sent": 4, "bytes_sent": 400, "acks_sent": 0},
                       "receiver": {"received": 4, "used": 4, "stale": 0, "rejected": 0}},
        "plant": {"counters": {"measurements_sent": 5, "bytes_sent": 500, "advances": 0},
                  "receiver": {"received": 4, "applied": 3, "stale": 1, "rejected": 0},
                  "latency_ms": stats, "tick_lateness_ms": stats},
    }


def test_a_distributed_summary_maps_the_processes_counters() -> None:
    config = load_config(overrides=["duration=1.0"])
    metrics = compute_metrics(simulate(config, 0).trace, config)
    summary = distributed_summary("r", config, 0, "realtime", 1.5, metrics, _fake_reports())
    assert summary.messages.model_dump() == {"uplink": 5, "downlink": 4, "total": 9}
    assert summary.receivers.model_dump() == {"controller": {"received": 4, "used": 4, "stale": 0, "rejected": 0},
                                              "plant": {"received": 4, "applied": 3, "stale": 1, "rejected": 0}}
    assert summary.links.uplink.monitor.dropped == 1 and summary.links.uplink.relay.drops_by_cause == {"loss": 1}
    assert summary.tick_lateness_ms is not None and summary.tick_lateness_ms.n == 4
    assert isinstance(parse_summary(summary.model_dump_json()), DistributedSummary)


def test_the_monitors_dropped_is_sent_minus_delivered_even_below_zero() -> None:
    """More delivered than sent (an outsider's frames on an rx key under --insecure) must show, not be hidden."""
    counts = monitor_counts({"r0/uplink/tx": {"messages": 10, "bytes": 1400},
                             "r0/uplink/rx": {"messages": 12, "bytes": 1700}}, "r0")
    assert counts["uplink"] == {"sent": 10, "delivered": 12, "dropped": -2, "bytes": 1400, "bytes_delivered": 1700}
    assert counts["downlink"] == {"sent": 0, "delivered": 0, "dropped": 0, "bytes": 0, "bytes_delivered": 0}


def test_the_schema_refuses_what_it_does_not_document() -> None:
    summary = json.loads(_invoke("simulate", "--json", "--duration", "1").stdout)
    parse_summary(json.dumps(summary))
    relay = {**summary, "links": {d: {"relay": c["emulator"]} for d, c in summary["links"].items()}}
    old_messages = {**summary, "messages": 22}
    unknown = {**summary, "surprise": 1}
    wrong_clock = {**summary, "clock": "lockstep"}
    naive_date = {**summary, "created": "2025-01-31T14:05:09"}
    for bad in (relay, old_messages, unknown, wrong_clock, naive_date, {k: v for k, v in summary.items()
                                                                        if k != "schema_version"}):
        with pytest.raises(ValidationError):
            parse_summary(json.dumps(bad))


def test_the_schema_module_writes_the_schema(tmp_path: Path) -> None:
    target = tmp_path / "schema.json"
    done = subprocess.run([sys.executable, "-m", "ncs.loop.summary", str(target)], cwd=ROOT, capture_output=True,
                          text=True, check=False)
    assert done.returncode == 0, done.stderr
    assert target.read_text() == json_schema_text()


# -- distributed runs: real processes ---------------------------------------------------------------
def _ncs(*args: str, timeout: float = 180.0) -> str:
    done = subprocess.run([sys.executable, "-m", "ncs.cli.app", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout, check=False)
    assert done.returncode == 0, done.stdout + done.stderr
    return done.stdout


@pytest.mark.integration
@pytest.mark.lockstep
def test_lockstep_run_summary_and_json_validate_and_equal_the_in_process_counts(tmp_path: Path) -> None:
    out = tmp_path / "run"
    printed = _validated(_ncs("run", "--json", *NASTY_RUN, "--out", str(out)), DistributedSummary)
    written = _validated((out / "summary.json").read_text(), DistributedSummary)
    assert printed == {**written, "out": str(out)}
    assert printed["clock"] == "lockstep" and printed["tick_lateness_ms"] is None and printed["kept_up"] is None
    assert printed["latency_ms"]["n"] > 0 and set(printed["processes"]) == {"plant", "controller", "relay", "monitor",
                                                                                  "orchestrator"}
    for direction in ("uplink", "downlink"):
        assert set(printed["links"][direction]) == {"relay", "monitor"}
        assert printed["messages"][direction] == printed["links"][direction]["monitor"]["sent"]
    # In lockstep the processes count what the in-process run counts, event for event.
    reference = json.loads(_invoke("simulate", "--json", *NASTY_RUN).stdout)
    assert printed["receivers"] == reference["receivers"]
    assert printed["messages"] == reference["messages"]
    assert {d: c["relay"] for d, c in printed["links"].items()} == {d: c["emulator"]
                                                                    for d, c in reference["links"].items()}


@pytest.mark.integration
def test_realtime_run_summary_validates(tmp_path: Path) -> None:
    out = tmp_path / "rt"
    printed = _validated(_ncs("run", "--json", "--clock", "realtime", "--duration", "2", "--out", str(out)),
                         DistributedSummary)
    _validated((out / "summary.json").read_text(), DistributedSummary)
    assert printed["clock"] == "realtime" and printed["tick_lateness_ms"]["n"] == printed["n_samples"]
    assert printed["kept_up"] is (printed["tick_lateness_ms"]["p99"] <= 1e3 * printed["dt"])


@pytest.mark.integration
@pytest.mark.lockstep
def test_compare_json_and_compare_file_validate(tmp_path: Path) -> None:
    out = tmp_path / "cmp"
    printed = _validated(_ncs("compare", "--json", "--duration", "2", "--out", str(out)), CompareSummary)
    written = _validated((out / "compare.json").read_text(), CompareSummary)
    assert printed == written
    for side in ("event", "time"):
        summary = _validated((out / side / "summary.json").read_text(), DistributedSummary)
        assert printed[side] == {**summary, "out": str(out / side)}
    assert printed["time"]["messages"]["total"] == 2 * 201
    assert printed["reduction"] == 1 - printed["event"]["messages"]["total"] / printed["time"]["messages"]["total"]
    shown = json.loads(_invoke("show", out, "--json").stdout)
    assert shown["reduction"] == printed["reduction"]
