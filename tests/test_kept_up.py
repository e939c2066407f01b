"""Whether a realtime run kept its loop's pace, and what ``ncs`` says when it did not."""

from __future__ import annotations

import pytest

from ncs.cli.output import warn_if_behind
from ncs.experiments.fleet import worst_timing
from ncs.loop.summary import kept_up


@pytest.mark.parametrize(("lateness", "dt", "expected"), [
    ({"p50": 0.01, "p99": 0.4}, 0.01, True),
    ({"p50": 2.0, "p99": 10.0}, 0.01, True),  # a whole period late at p99, no more
    ({"p50": 2.0, "p99": 10.001}, 0.01, False),
    ({"p50": 500.0, "p99": 2760.0}, 0.01, False),
    ({"p50": 50.0, "p99": 90.0}, 0.1, True),  # the period sets the bound
    ({"p50": None, "p99": None}, 0.01, None),  # no sample
    (None, 0.01, None),  # lockstep, in process
])
def test_a_run_kept_up_when_its_p99_tick_lateness_is_within_one_period(lateness, dt, expected) -> None:
    assert kept_up(lateness, dt) is expected


def _single(p99: float, kept: bool | None) -> dict:
    return {"kind": "run", "dt": 0.01, "tick_lateness_ms": {"p50": 1.0, "p99": p99}, "kept_up": kept}


def test_a_run_that_fell_behind_says_so_in_one_line_and_one_that_kept_up_says_nothing(capsys) -> None:
    line = warn_if_behind(_single(27.25, False), "the time-triggered run")
    assert line is not None and "\n" not in line
    assert line.startswith("warning: the time-triggered run: this machine did not keep the realtime loop's pace")
    assert "the plant's tick lateness p99 27.2 ms against a sample period of 10 ms" in line
    assert line in capsys.readouterr().err.replace("\n", "")
    assert warn_if_behind(_single(0.5, True)) is None
    assert warn_if_behind({"kind": "run", "dt": 0.01, "tick_lateness_ms": None, "kept_up": None}) is None
    assert capsys.readouterr().err == ""


def test_a_fleet_is_behind_when_its_latest_robot_is_and_the_warning_names_that_robot() -> None:
    records = [{"robot": r, "tick_lateness_ms": {"p50": 1.0, "p99": p99}, "latency_ms": {"p50": 2.0, "p99": 4.0}}
               for r, p99 in enumerate((3.0, 14.5, 9.0))]
    timing = worst_timing(records, 0.01)
    assert timing["tick_lateness_ms"]["robot"] == 1 and timing["kept_up"] is False
    assert worst_timing(records, 0.02)["kept_up"] is True
    line = warn_if_behind({"kind": "fleet", "dt": 0.01, "fleet": {"timing": timing}})
    assert line is not None and "robot 1's tick lateness p99 14.5 ms" in line


def test_ncs_run_warns_on_stderr_after_its_json_when_the_machine_fell_behind(monkeypatch, tmp_path) -> None:
    import json

    import ncs.cli.app as cli
    from tests.cli_helpers import RUNNER

    behind = {**_single(27.25, False), "kind": "run", "clock": "realtime"}
    monkeypatch.setattr(cli, "_run_once", lambda *args, **kwargs: behind)
    result = RUNNER.invoke(cli.app, ["run", "--clock", "realtime", "--json", "--out", str(tmp_path / "rt")])
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["kept_up"] is False  # stdout holds the JSON object alone
    assert "this machine did not keep the realtime loop's pace" in result.stderr.replace("\n", " ")
    monkeypatch.setattr(cli, "_run_once", lambda *args, **kwargs: {**behind, "kept_up": True})
    result = RUNNER.invoke(cli.app, ["run", "--clock", "realtime", "--json", "--out", str(tmp_path / "rt2")])
    assert result.exit_code == 0 and "pace" not in result.stderr
