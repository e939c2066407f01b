"""The closed loop's counters (per link, per receiver, per cause) against independent counts, in process.

Two expectations, neither taken from the code under test:

- a short scripted run (:data:`UPLINK`, :data:`DOWNLINK`) whose every delivery, stale copy and
  counter is counted by hand below;
- a seeded run over a link with duplication, reordering, loss, corruption, outages and a rate
  limit that overflows its queue, whose fates are logged with their send times and walked by
  :func:`count_by_walking`, a deliberately simple re-implementation that phrases each rule as
  "is there an earlier copy that …" rather than keeping the receivers' running state.

The script, time-triggered, dt = 10 ms, 9 samples (t = 0 … 0.08 s; the loop ends at t_N = 0.09):

    uplink (measurement m_i sent at t = 0.01 i)      delivered at
    m0  delay 0                                       0.000   used -> c0
    m1  duplicated, 2 ms and 4 ms, 1 ms in a queue    0.012   used -> c1;  0.014 stale (a duplicate)
    m2  delay 25 ms                                   0.045   stale (m4 came first): reordered
    m3  lost                                          –
    m4  delay 0                                       0.040   used -> c2
    m5  delay 0, one bit flipped                      0.050   rejected
    m6  delay 1 ms                                    0.061   used -> c3
    m7  delay 0                                       0.070   used -> c4
    m8  delay 1 s                                     (1.08: still in flight at the end)

    downlink (command c_j sent when its measurement arrives)
    c0  (m0, at 0.000) duplicated, 1 ms and 3 ms      0.001   applied;  0.003 stale (a duplicate)
    c1  (m1, at 0.012) delay 30 ms                    0.042   stale (c2, for m4, applied first): reordered
    c2  (m4, at 0.040) delay 0                        0.040   applied
    c3  (m6, at 0.061) delay 0, one bit flipped       0.061   rejected
    c4  (m7, at 0.070) delay 15 ms                    0.085   received after the last sample: neither
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import pytest

from ncs.config.build import make_links
from ncs.config.loading import load_config
from ncs.experiments.rundir import simulate_to_dir
from ncs.loop.simulation import simulate
from ncs.network.links import Fate

SCRIPT_CONFIG = load_config(None, ["duration=0.08", 'trigger.kind="time"'])

UPLINK = [
    Fate(0, (0.0,)),
    Fate(1, (0.002, 0.004), queue_delay=0.001, duplicated=True),
    Fate(2, (0.025,)),
    Fate(3, (), cause="loss"),
    Fate(4, (0.0,)),
    Fate(5, (0.0,), corrupt_bits=(17,)),
    Fate(6, (0.001,)),
    Fate(7, (0.0,)),
    Fate(8, (1.0,)),
]
DOWNLINK = [
    Fate(0, (0.001, 0.003), duplicated=True),
    Fate(1, (0.03,)),
    Fate(2, (0.0,), queue_delay=0.004),
    Fate(3, (0.0,), corrupt_bits=(40,)),
    Fate(4, (0.015,)),
]


class Offer(NamedTuple):
    t_send: float
    size: int
    fate: Fate


class LoggingLink:
    """Gives each offer the next scripted fate (or the wrapped model's) and logs it with its send time."""

    def __init__(self, fates: list[Fate] | None = None, model: Any = None) -> None:
        self.fates = list(fates or [])
        self.model = model
        self.offers: list[Offer] = []

    def offer(self, t_send: float, size: int) -> Fate:
        index = len(self.offers)
        if self.model is not None:
            fate = self.model.offer(t_send, size)
        else:  # past the script (a loop that sends more than it should): lost
            fate = self.fates[index] if index < len(self.fates) else Fate(index, (), "loss")
        self.offers.append(Offer(t_send, size, fate))
        return fate

    def describe(self) -> str:
        return "logging"


@pytest.fixture(scope="module")
def scripted():
    links = {"uplink": LoggingLink(UPLINK), "downlink": LoggingLink(DOWNLINK)}
    return simulate(SCRIPT_CONFIG, 0, links=links), links


def test_the_script_is_offered_at_the_instants_counted_by_hand(scripted) -> None:
    _, links = scripted
    np.testing.assert_allclose([o.t_send for o in links["uplink"].offers], np.arange(9) * 0.01, rtol=0, atol=1e-12)
    # A command leaves when its measurement arrives: m0, m1 (first copy), m4, m6, m7.
    np.testing.assert_allclose([o.t_send for o in links["downlink"].offers], [0.0, 0.012, 0.04, 0.061, 0.07],
                               rtol=0, atol=1e-12)


def test_every_receiver_counter_of_the_script_equals_the_hand_count(scripted) -> None:
    run, _ = scripted
    assert run.receivers == {
        "controller": {"received": 7, "used": 5, "stale": 2, "rejected": 1},
        "plant": {"received": 5, "applied": 2, "stale": 2, "rejected": 1},
    }


def test_every_link_counter_of_the_script_equals_the_hand_count(scripted) -> None:
    run, links = scripted
    up_sizes = [o.size for o in links["uplink"].offers]
    down_sizes = [o.size for o in links["downlink"].offers]
    uplink, downlink = run.links["uplink"], run.links["downlink"]
    assert {k: v for k, v in uplink.items() if k != "queue_delay_ms"} == {
        "sent": 9, "delivered": 8, "dropped": 1, "duplicated": 1, "reordered": 1, "corrupted": 1,
        "rejected": 0, "in_flight": 1, "drops_by_cause": {"loss": 1, "corruption": 1},
        "bytes": sum(up_sizes),
        # every copy but m3's (lost) and m8's (in flight), m1's twice
        "bytes_delivered": sum(up_sizes) - up_sizes[3] - up_sizes[8] + up_sizes[1],
    }
    assert {k: v for k, v in downlink.items() if k != "queue_delay_ms"} == {
        "sent": 5, "delivered": 6, "dropped": 0, "duplicated": 1, "reordered": 1, "corrupted": 1,
        "rejected": 0, "in_flight": 0, "drops_by_cause": {"corruption": 1},
        "bytes": sum(down_sizes), "bytes_delivered": sum(down_sizes) + down_sizes[0],
    }
    np.testing.assert_allclose([uplink["queue_delay_ms"]["mean"], uplink["queue_delay_ms"]["max"]],
                               [1.0 / 9, 1.0], rtol=1e-12, atol=0)
    np.testing.assert_allclose([downlink["queue_delay_ms"]["mean"], downlink["queue_delay_ms"]["max"]],
                               [4.0 / 5, 4.0], rtol=1e-12, atol=0)


# -- a seeded run over a link that duplicates, reorders, loses and corrupts ---------------------------
NOISY = load_config(None, ["duration=3.0", 'trigger.kind="time"', "network.duplicate=0.3",
                           'network.delay="15ms"', 'network.jitter="10ms"', "network.reorder=0.1",
                           "network.loss=0.05", "network.corrupt=0.05",
                           # outages of 0.2 s every second, and a rate limit that the uplink overflows
                           'network.outages=[["1s", "1.2s"]]', 'network.outage_period="1s"',
                           'network.rate="120kbit"', "network.queue_limit=1"])


class Copy(NamedTuple):
    t: float
    seq: int       # the message's number on its link (its offer index)
    answers: int   # for a command, the measurement it answers
    size: int
    corrupt: bool


def copies_of(offers: list[Offer], answers: list[int] | None = None) -> list[Copy]:
    """Every delivered or in-flight copy, in delivery order (a stable sort keeps copies of one message in order)."""
    answers = list(range(len(offers))) if answers is None else answers + [-1] * (len(offers) - len(answers))
    out = [Copy(o.t_send + delay, i, answers[i], o.size, bool(o.fate.corrupt_bits))
           for i, o in enumerate(offers) for delay in o.fate.delays]
    return sorted(out, key=lambda c: c.t)


def newer_before(copies: list[Copy], i: int, key: str) -> bool:
    """Whether a valid copy delivered before copy ``i`` is at least as new (by ``key``)."""
    return any(not c.corrupt and getattr(c, key) >= getattr(copies[i], key) for c in copies[:i])


def link_counts(offers: list[Offer], copies: list[Copy], t_end: float) -> dict[str, Any]:
    arrived = [c for c in copies if c.t < t_end]
    causes: dict[str, int] = {}
    for o in offers:
        cause = o.fate.cause if not o.fate.delays else "corruption" if o.fate.corrupt_bits else ""
        if cause:
            causes[cause] = causes.get(cause, 0) + 1
    queued = [o.fate.queue_delay for o in offers]
    return {
        "sent": len(offers), "delivered": len(arrived),
        "dropped": sum(not o.fate.delays for o in offers),
        "duplicated": sum(len(o.fate.delays) - 1 for o in offers if o.fate.delays),
        "reordered": sum(any(c.seq > arrived[i].seq for c in arrived[:i]) for i in range(len(arrived))),
        "corrupted": sum(bool(o.fate.delays) and bool(o.fate.corrupt_bits) for o in offers),
        "rejected": 0, "bytes": sum(o.size for o in offers), "bytes_delivered": sum(c.size for c in arrived),
        "in_flight": len(copies) - len(arrived), "drops_by_cause": causes,
        "queue_delay_ms": {"mean": 1e3 * sum(queued) / len(queued), "max": 1e3 * max(queued)},
    }


def count_by_walking(uplink: list[Offer], downlink: list[Offer], t_last: float, t_end: float) -> dict[str, Any]:
    """Every counter of the summary, from the two fate logs alone."""
    up = [c for c in copies_of(uplink) if c.t < t_end]
    stale_up = [not c.corrupt and newer_before(up, i, "seq") for i, c in enumerate(up)]
    used = [c for c, stale in zip(up, stale_up, strict=True) if not c.corrupt and not stale]
    # The j-th command answers the j-th measurement used (and leaves when it arrives: checked below).
    down = [c for c in copies_of(downlink, [c.seq for c in used]) if c.t < t_end]
    due = [c for c in down if c.t <= t_last]  # only commands due by the last sample apply or go stale
    stale_down = [not c.corrupt and newer_before(due, i, "answers") for i, c in enumerate(due)]
    return {
        "commands_leave_at": [c.t for c in used],
        "links": {"uplink": link_counts(uplink, copies_of(uplink), t_end),
                  "downlink": link_counts(downlink, copies_of(downlink, [c.seq for c in used]), t_end)},
        "receivers": {
            "controller": {"received": sum(not c.corrupt for c in up), "used": len(used),
                           "stale": sum(stale_up), "rejected": sum(c.corrupt for c in up)},
            "plant": {"received": sum(not c.corrupt for c in down),
                      "applied": sum(not c.corrupt and not s for c, s in zip(due, stale_down, strict=True)),
                      "stale": sum(stale_down), "rejected": sum(c.corrupt for c in down)},
        },
    }


@pytest.fixture(scope="module")
def noisy():
    _, summary = simulate_to_dir(NOISY, 3, None)
    # The same seed draws the same fates: log them, with their send times, on a second run.
    logged = {d: LoggingLink(model=m) for d, m in make_links(NOISY.network, 3, 0).items()}
    simulate(NOISY, 3, links=logged)
    dt = NOISY.dt
    expected = count_by_walking(logged["uplink"].offers, logged["downlink"].offers,
                                t_last=(NOISY.n_samples - 1) * dt, t_end=NOISY.n_samples * dt)
    return summary, expected, [o.t_send for o in logged["downlink"].offers]


def test_each_command_leaves_when_the_measurement_it_answers_arrives(noisy) -> None:
    _, expected, sent_at = noisy
    assert sent_at == expected["commands_leave_at"]


def test_the_noisy_run_exercises_every_rule(noisy) -> None:
    _, expected, _ = noisy
    for direction in ("uplink", "downlink"):
        counts = expected["links"][direction]
        assert min(counts["duplicated"], counts["reordered"], counts["dropped"], counts["corrupted"],
                   counts["in_flight"], counts["queue_delay_ms"]["max"]) > 0, counts
    assert set(expected["links"]["uplink"]["drops_by_cause"]) == {"loss", "queue", "outage", "corruption"}
    for side in ("controller", "plant"):
        assert min(expected["receivers"][side].values()) > 0, expected["receivers"]


def test_the_summarys_receivers_equal_the_walk_of_the_fate_log(noisy) -> None:
    summary, expected, _ = noisy
    assert summary["receivers"] == expected["receivers"]
    for side in ("controller", "plant"):  # the summary's own identity: what arrived was received or rejected
        direction = "uplink" if side == "controller" else "downlink"
        assert summary["links"][direction]["emulator"]["delivered"] == \
            expected["receivers"][side]["received"] + expected["receivers"][side]["rejected"]


@pytest.mark.parametrize("direction", ["uplink", "downlink"])
def test_the_summarys_link_counters_equal_the_walk_of_the_fate_log(noisy, direction: str) -> None:
    summary, expected, _ = noisy
    got, want = dict(summary["links"][direction]["emulator"]), dict(expected["links"][direction])
    got_queue, want_queue = got.pop("queue_delay_ms"), want.pop("queue_delay_ms")
    assert got == want
    np.testing.assert_allclose([got_queue["mean"], got_queue["max"]], [want_queue["mean"], want_queue["max"]],
                               rtol=1e-12, atol=1e-15)
    assert summary["messages"][direction] == want["sent"]
