"""tools/capacity.py's arithmetic over hand-made summaries: per-run figures, per-(trigger, N) records, thresholds."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import pytest

_SPEC = importlib.util.spec_from_file_location("capacity", Path(__file__).resolve().parent.parent / "tools" /
                                               "capacity.py")
capacity = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(capacity)

DURATION = 50.0


def _channel(utilization: float) -> dict:
    return {"air": {"drops_by_cause": {"queue": 2}, "frames": 100, "utilization": utilization,
                    "access_delay_ms": {"mean": 1.0}, "collisions": 3}}


def _single(iae_ss: float, utilization: float) -> dict:
    """A single robot's summary (N = 1), in the set."""
    return {"kind": "simulate", "duration_s": DURATION, "channel": _channel(utilization), "n_updates": 40,
            "iae_ss": iae_ss, "in_ultimate_set": True, "ultimate_set_violation": 0.0,
            "messages": {"total": 100}, "links": {d: {"emulator": {"delivered": 45}} for d in ("uplink", "downlink")}}


def _fleet(robots: list[tuple[float, bool, bool]], utilization: float = 0.5, sent: int = 200) -> dict:
    """A fleet summary; per robot (IAE_ss, in the set, diverged): a diverged robot has no IAE_ss and is out."""
    records = [{"iae_ss": None if gone else iae, "in_ultimate_set": inside and not gone,
                "diverged_at_s": 7.5 if gone else None,
                "ultimate_set_violation": None if gone else (0.0 if inside else 0.01)} for iae, inside, gone in robots]
    return {"kind": "fleet", "duration_s": DURATION, "robots": records, "channel": _channel(utilization),
            "fleet": {"total": {"sent": {"total": sent}, "delivered": {"total": sent - 10}},
                      "mean": {"n_updates": 60.0}}}


def _rows(n: int, summaries: list[dict]) -> list[dict]:
    """The sweep's rows of ``n`` robots, seed by seed, for both triggers."""
    return [{"trigger": t, "fleet.robots": n, "seed": seed, "summary": s}
            for t in capacity.TRIGGERS for seed, s in enumerate(summaries)]


def test_thresholds_take_the_largest_n_in_the_set_below_the_first_n_out():
    """In the set at N = 1, 2, out at 3, in again at 5: the largest N before the first one out is 2, not 5."""
    records = [{"trigger": t, "robots": n, "all_in_set": ok} for t in capacity.TRIGGERS
               for n, ok in ((1, True), (2, True), (3, False), (5, True))]
    assert capacity.thresholds(records) == {t: {"last_all_in_set": 2, "first_out_of_set": 3}
                                            for t in capacity.TRIGGERS}
    never_out = [{"trigger": t, "robots": n, "all_in_set": True} for t in capacity.TRIGGERS for n in (1, 2, 5)]
    assert capacity.thresholds(never_out)["event"] == {"last_all_in_set": 5, "first_out_of_set": None}


def test_the_table_names_no_n_out_of_the_set_as_none_up_to_the_largest_n_swept():
    records = [{"trigger": t, "robots": n} for t in capacity.TRIGGERS for n in (1, 2, 3)]
    assert capacity._first_out({"first_out_of_set": None}, records, "event") == "none up to N = 3"
    assert capacity._first_out({"first_out_of_set": 2}, records, "time") == "2"


def test_a_size_is_in_the_set_only_if_every_robot_of_every_seed_is():
    """N = 2, seed 0 both robots in the set, seed 1 robot 1 out: not all in the set, 3 of 4 robots in it."""
    rows = _rows(1, [_single(0.1, 0.2), _single(0.3, 0.2)])
    rows += _rows(2, [_fleet([(0.1, True, False), (0.2, True, False)], 0.4, sent=200),
                      _fleet([(0.1, True, False), (0.3, False, False)], 0.6, sent=300)])
    records = capacity.statistics(rows, (1, 2))
    one, two = (next(r for r in records if r["trigger"] == "event" and r["robots"] == n) for n in (1, 2))
    assert one["all_in_set"] is True and one["in_set_share"] == 1.0 and one["n_seeds"] == 2
    assert two["all_in_set"] is False and two["in_set_share"] == pytest.approx(3 / 4)
    assert two["iae_ss_worst"] == pytest.approx(0.3) and two["iae_ss_mean"] == pytest.approx((0.15 + 0.2) / 2)
    assert two["excess_worst"] == pytest.approx(0.01) and two["diverged_share"] == 0
    assert two["utilization"] == pytest.approx(0.5) and two["sent_per_s"] == pytest.approx((200 + 300) / 2 / DURATION)
    assert two["demand"] == pytest.approx(2 * 0.2)  # N × one robot's utilization
    assert capacity.thresholds(records)["event"] == {"last_all_in_set": 1, "first_out_of_set": 2}


def test_a_diverged_robot_makes_the_worst_iae_ss_infinite():
    """Robot 1 diverges: the worst IAE_ss is inf (not robot 0's 0.1); the mean is over robot 0 alone."""
    summary = _fleet([(0.1, True, False), (0.9, True, True)])
    figures = capacity.figures_of(summary)
    assert figures["iae_worst"] == math.inf and figures["iae_mean"] == pytest.approx(0.1)
    assert figures["diverged"] == 1 and figures["in_set"] == 1 and figures["excess_worst"] == math.inf
    records = capacity.statistics(_rows(1, [_single(0.1, 0.2)]) + _rows(2, [summary]), (1, 2))
    two = next(r for r in records if r["trigger"] == "time" and r["robots"] == 2)
    assert two["iae_ss_worst"] == math.inf and two["diverged_share"] == pytest.approx(1 / 2)
    assert two["all_in_set"] is False
