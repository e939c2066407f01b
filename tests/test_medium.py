"""Contention channels (network/medium.py) against closed forms, and driven by the event queue.

CSMA/CA: one saturated station against the renewal closed form, one sparse station's access
delay bounded frame by frame, n saturated stations against Bianchi's (2000) saturation model.
Slotted ALOHA: the share of attempts that succeed against e^{−G} (Poisson attempts, many
stations). All seeded: every number below is the same on every run.
"""

from __future__ import annotations

import heapq
import itertools
import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from ncs.core.errors import ConfigError, NetworkEmulationError
from ncs.core.seeding import NETWORK, stream
from ncs.network.eventqueue import EventQueue
from ncs.network.linkconfig import ChannelConfig, LinkConfig, NetworkConfig
from ncs.network.links import FateLog, LinkEmulator, RecordingLink, SharedChannel, make_channels
from ncs.network.medium import (
    ACCESS_POINT,
    UPLINK_STATION,
    AlohaChannel,
    CsmaChannel,
    bianchi_saturation,
    slotted_aloha_throughput,
    station_of,
)

SIZE = 100  # bytes per frame
DCF = ChannelConfig("air", 1e6, 64, access="csma", preamble=192e-6, max_attempts=10**6)


def drive(medium, arrivals=(), t_end=1.0, saturated=(), size=SIZE):
    """A minimal event loop: arrivals (t, station), saturated stations kept at two frames; the completions."""
    heap: list = []
    order = itertools.count()
    medium.bind(lambda t, _medium, version: heapq.heappush(heap, (t, next(order), "fire", version)))
    for t, station in arrivals:
        heapq.heappush(heap, (t, next(order), "arrive", station))
    for station in saturated:
        for _ in range(2):
            medium.enqueue(0.0, station, size, 1, ("saturated", station, 0.0))
    done = []
    while heap and heap[0][0] < t_end:
        t, _, kind, payload = heapq.heappop(heap)
        if kind == "arrive":
            medium.enqueue(t, payload, size, 1, ("arrival", payload, t))
            continue
        for token, departures, cause in medium.fire(t, payload):
            done.append((token, departures, cause))
            if token[0] == "saturated":
                medium.enqueue(t, token[1], size, 1, token)
    return done


def stations(n: int) -> list[tuple[int, int]]:
    return [(UPLINK_STATION, i) for i in range(n)]


# -- CSMA/CA ---------------------------------------------------------------------------------------
def test_one_saturated_station_never_collides_and_meets_the_renewal_closed_form():
    medium = CsmaChannel(DCF, seed=1, index=0)
    duration = 30.0
    drive(medium, t_end=duration, saturated=stations(1))
    report = medium.report(duration)
    assert report["collisions"] == 0 and report["attempts"] == report["delivered"] and report["dropped"] == 0
    # A cycle: DIFS, a backoff of mean CWmin/2 slots, the frame, SIFS, the ACK.
    cycle = DCF.difs + DCF.cw_min / 2 * DCF.slot + DCF.airtime(SIZE) + DCF.sifs + DCF.ack_airtime
    assert_allclose(report["delivered"] / duration, 1.0 / cycle, rtol=0.005, atol=0)
    # Bianchi's model with one station is the same closed form.
    assert_allclose(bianchi_saturation(DCF, 1, SIZE)["frames_per_s"], 1.0 / cycle, rtol=1e-12, atol=0)


def test_a_sparse_station_waits_difs_its_backoff_and_one_slot_of_alignment_at_most():
    generator = np.random.default_rng(7)
    arrivals = np.cumsum(generator.exponential(0.05, 2000))  # 20 frames/s, the medium idle in between
    medium = CsmaChannel(DCF, seed=3, index=0)
    done = drive(medium, [(float(t), (0, 0)) for t in arrivals], t_end=arrivals[-1] + 1.0)
    assert len(done) == arrivals.size and all(cause == "" for _, _, cause in done)
    # Frames that found the medium idle: they arrived after the previous frame's ACK.
    busy_ends = [0.0] + [departures[0] + DCF.sifs + DCF.ack_airtime for _, departures, _ in done[:-1]]
    waits = np.array([departures[0] - token[2] - DCF.airtime(SIZE) - DCF.difs
                      for (token, departures, _), end in zip(done, busy_ends, strict=True) if token[2] >= end])
    assert waits.size > 1900
    # The backoff (0 … CWmin slots) plus the wait for the next slot boundary (under one slot).
    assert waits.min() >= -1e-12 and waits.max() < (DCF.cw_min + 1) * DCF.slot + 1e-12
    assert_allclose(waits.mean(), (DCF.cw_min / 2 + 0.5) * DCF.slot, rtol=0.05, atol=0)


@pytest.mark.parametrize("n", [2, 5, 10, 20])
@pytest.mark.slow
def test_saturated_stations_meet_bianchis_saturation_model(n):
    medium = CsmaChannel(DCF, seed=11, index=0)
    duration = 40.0
    drive(medium, t_end=duration, saturated=stations(n))
    report = medium.report(duration)
    model = bianchi_saturation(DCF, n, SIZE)
    # Measured here: 0.1–0.9 % below the model's throughput for n = 2 … 50, p within 0.0065.
    assert_allclose(report["delivered"] / duration, model["frames_per_s"], rtol=0.02, atol=0)
    assert_allclose(report["collided"] / report["attempts"], model["p"], rtol=0, atol=0.015)


def test_bianchis_model_at_the_stage_limit_is_continuous():
    # p = 1/2 is where (7)'s own form divides 0 by 0; the solver uses the regular form.
    taus = [bianchi_saturation(DCF, n, SIZE)["tau"] for n in (30, 40, 50, 60)]
    assert all(a > b for a, b in itertools.pairwise(taus))
    assert 0.5 < bianchi_saturation(DCF, 50, SIZE)["p"] < 0.55


def test_the_retry_limit_drops_a_frame_after_max_attempts_collisions():
    config = DCF.replace(max_attempts=1)
    medium = CsmaChannel(config, seed=5, index=0)
    duration = 5.0
    done = drive(medium, t_end=duration, saturated=stations(5))
    report = medium.report(duration)
    assert report["collided"] > 0
    assert report["drops_by_cause"] == {"collision": report["collided"]}
    assert sum(1 for _, departures, cause in done if cause == "collision" and not departures) == report["collided"]


def test_a_full_station_queue_tail_drops():
    medium = CsmaChannel(DCF.replace(queue_limit=3), seed=0, index=0)
    medium.bind(lambda *_: None)
    accepted = [medium.enqueue(0.0, (0, 0), SIZE, 1, i) for i in range(10)]
    assert accepted == [True] * 3 + [False] * 7
    assert medium.stats.drops_by_cause == {"queue": 7} and medium.stats.queue_max == 3


def test_a_rerun_is_identical_and_another_seed_is_not():
    def once(seed):
        return drive(CsmaChannel(DCF, seed=seed, index=0), t_end=2.0, saturated=stations(6))

    assert once(2) == once(2)
    assert once(2) != once(3)


def test_a_stations_backoffs_come_from_its_own_stream():
    medium = CsmaChannel(DCF, seed=9, index=2)
    medium.bind(lambda *_: None)
    medium.enqueue(0.0, (UPLINK_STATION, 4), SIZE, 1, "x")
    station = medium._stations[(UPLINK_STATION, 4)]
    first = stream(9, NETWORK, 0, 2, UPLINK_STATION, 4, 0).random(4096)
    assert station.due - station.start == int(first[0] * (DCF.cw_min + 1))
    assert [station.uniform() for _ in range(3)] == first[1:4].tolist()


def test_stations_of_links_uplinks_own_downlinks_from_the_access_point():
    assert station_of(DCF, (3, 0)) == (UPLINK_STATION, 3)
    assert station_of(DCF, (3, 1)) == (ACCESS_POINT, 0)
    assert station_of(DCF.replace(access_point=False), (3, 1)) == (1, 3)
    with pytest.raises(NetworkEmulationError, match=r"expected a link id \(robot, direction\)"):
        station_of(DCF, (1, 2, 3))


# -- slotted ALOHA -----------------------------------------------------------------------------------
ALOHA = ChannelConfig("air", 1e6, 0, access="aloha", aloha_slot=SIZE * 8 / 1e6, persistence=0.05,
                      max_attempts=10**6)


@pytest.mark.parametrize("load", [0.1, 0.2, 0.3])
@pytest.mark.slow
def test_slotted_aloha_successes_per_attempt_are_e_to_the_minus_g(load):
    # Poisson arrivals of `load` frames per slot spread over many stations, one-slot frames.
    slot, n_slots, n_stations = ALOHA.aloha_slot, 20000, 2000
    generator = np.random.default_rng(1)
    n = generator.poisson(load * n_slots)
    times = np.sort(generator.uniform(0.0, n_slots * slot, n))
    owners = generator.integers(0, n_stations, n)
    medium = AlohaChannel(ALOHA, seed=4, index=0)
    drive(medium, [(float(t), (0, int(s))) for t, s in zip(times, owners, strict=True)], t_end=n_slots * slot)
    report = medium.report(n_slots * slot)
    G = report["attempts"] / n_slots
    S = (report["attempts"] - report["collided"]) / n_slots
    # Measured here: S within 1.5 % of G·e^{-G} at these loads (stable: below 1/e).
    assert_allclose(S, slotted_aloha_throughput(G), rtol=0.03, atol=0)
    assert_allclose(S, load, rtol=0.05, atol=0)  # stable: what is offered gets through


def test_one_aloha_station_sends_at_the_next_slot_boundary_without_collisions():
    medium = AlohaChannel(ALOHA, seed=0, index=0)
    slot = ALOHA.aloha_slot
    arrivals = [(0.25 * slot, (0, 0)), (7.5 * slot, (0, 0)), (20.0 * slot, (0, 0))]
    done = drive(medium, arrivals, t_end=1.0)
    assert [round(d[0] / slot, 9) for _, d, _ in done] == [2.0, 9.0, 21.0]  # boundary + one slot of airtime
    assert medium.report(1.0)["collisions"] == 0


def test_a_channel_refuses_inconsistent_parameters():
    with pytest.raises(ConfigError, match=r"aloha_slot: expected a slot > 0 s"):
        ChannelConfig("a", 1e6, access="aloha")
    with pytest.raises(ConfigError, match=r"cw_max: expected ≥ cw_min \(31\), got 15"):
        ChannelConfig("a", 1e6, access="csma", cw_max=15)
    with pytest.raises(ConfigError, match=r"expected access fifo for a SharedChannel"):
        SharedChannel(DCF)


# -- in the event queue ------------------------------------------------------------------------------
class Message:
    def __init__(self, seq: int) -> None:
        self.seq = seq


def csma_network(n_robots: int, **channel) -> NetworkConfig:
    return NetworkConfig(uplink=LinkConfig(channel="air", delay=0.001), downlink=LinkConfig(channel="air"),
                         channels=(DCF.replace(max_attempts=7, **channel),))


def test_the_event_queue_drives_a_contention_channel_for_many_robots():
    network = csma_network(4)
    channels = make_channels(network, 3)
    queue = EventQueue()
    for robot in range(4):
        queue.add_robot(robot, {d: LinkEmulator(getattr(network, d), 3, (robot, i), channels["air"])
                                for i, d in enumerate(("uplink", "downlink"))})
    for k in range(200):  # every robot sends at every 10 ms: 4 × 100 frames/s, about 70 % of the channel
        for robot in range(4):
            queue.offer("uplink", 0.01 * k, Message(k), SIZE, robot)
    deliveries = []
    while (delivery := queue.next_delivery(3.0)) is not None:
        deliveries.append(delivery)
    times = [d.t_deliver for d in deliveries]
    assert times == sorted(times)
    report = queue.channel_report(2.0)["air"]
    links = [queue.robot_report(robot)["uplink"] for robot in range(4)]
    assert sum(link["sent"] for link in links) == 800 == report["frames"]
    assert sum(link["delivered"] for link in links) == report["delivered"] == len(deliveries)
    assert report["collisions"] > 0 and 0.3 < report["utilization"] < 0.95
    for d in deliveries:  # the link's own delay comes after the channel
        assert d.t_deliver >= 0.01 * d.message.seq + DCF.difs + DCF.airtime(SIZE) + 0.001 - 1e-12


def test_a_link_on_a_contention_channel_refuses_offer_and_records_in_message_order():
    network = csma_network(1)
    channels = make_channels(network, 0)
    link = LinkEmulator(network.uplink, 0, (0, 0), channels["air"])
    with pytest.raises(NetworkEmulationError, match=r"expected begin and finish from an event queue .* got offer"):
        link.offer(0.0, SIZE)
    recording = RecordingLink(LinkEmulator(network.uplink, 0, (0, 0), make_channels(network, 0)["air"]))
    queue = EventQueue({"uplink": recording, "downlink": LinkEmulator(LinkConfig(), 0, (0, 1))})
    for k in range(20):
        queue.offer("uplink", 0.0005 * k, Message(k), SIZE)
    while queue.next_delivery(1.0) is not None:
        pass
    records = recording.log.records
    assert [r["index"] for r in records] == list(range(20))
    assert FateLog(records).entries() == recording.log.entries()


def test_a_fifo_channel_counts_its_airtime_exactly():
    network = NetworkConfig(uplink=LinkConfig(channel="air"), channels=(ChannelConfig("air", 1e5, 25),))
    channel = make_channels(network)["air"]
    link = LinkEmulator(network.uplink, 0, (0, 0), channel)
    for k in range(50):
        link.offer(0.02 * k, SIZE)  # 10 ms of service every 20 ms
    report = channel.report(1.0)
    assert_allclose(report["busy_s"], 50 * (SIZE + 25) * 8 / 1e5, rtol=1e-12, atol=0)
    assert_allclose(report["utilization"], 0.5, rtol=1e-12, atol=0)
    assert report["queue_length"]["max"] == 1 and report["delivered"] == 50
    assert math.isclose(sum(report["utilization_series"]), 0.5, rel_tol=1e-12)


def test_a_recording_link_on_a_contention_channel_logs_each_fate_as_the_queue_met_it():
    # Lost by the link (decided at begin), tail-dropped at the station (begin too) and sent by the
    # channel (finish): each record holds the message's size and the delays the queue delivered at.
    network = NetworkConfig(uplink=LinkConfig(channel="air", delay=0.001, loss=0.3), downlink=LinkConfig(),
                            channels=(DCF.replace(max_attempts=7, queue_limit=2),))
    recording = RecordingLink(LinkEmulator(network.uplink, 0, (0, 0), make_channels(network, 0)["air"]))
    queue = EventQueue({"uplink": recording, "downlink": LinkEmulator(LinkConfig(), 0, (0, 1))})
    sizes = [SIZE + k for k in range(30)]
    for k, size in enumerate(sizes):
        queue.offer("uplink", 0.0001 * k, Message(k), size)
    arrived: dict[int, list[float]] = {}
    while (delivery := queue.next_delivery(1.0)) is not None:
        arrived.setdefault(delivery.message.seq, []).append(delivery.t_deliver)
    records = sorted(recording.log.records, key=lambda r: r["index"])
    assert [(r["index"], r["size"]) for r in records] == list(enumerate(sizes))
    causes = {r["cause"] for r in records if not r["delays"]}
    assert causes == {"loss", "queue"}  # one station: nothing collides
    assert any(r["delays"] for r in records)
    for record in records:
        k = record["index"]
        if record["delays"]:
            assert_allclose([0.0001 * k + d for d in record["delays"]], arrived[k], rtol=0, atol=1e-12)
        else:
            assert k not in arrived


def test_every_counter_of_a_fifo_channel_offered_pairs_equals_the_hand_count():
    # 25 pairs of 100-byte frames (125 B with the overhead: 10 ms each at 100 kbit/s), one pair every
    # 40 ms: the first of a pair waits 10 ms for its last bit, the second 20 ms; the channel holds 2
    # frames for 10 ms and 1 for 10 ms of every 40 ms, over T = 1 s in bins of 0.5 s: 13 pairs start
    # in the first bin (busy 13 · 20 ms, 13 · 30 frame·ms held), 12 in the second.
    network = NetworkConfig(uplink=LinkConfig(channel="air"), channels=(ChannelConfig("air", 1e5, 25, window=0.5),))
    channel = make_channels(network)["air"]
    link = LinkEmulator(network.uplink, 0, (0, 0), channel)
    delays = [link.offer(0.04 * (k // 2), SIZE).delays for k in range(50)]
    assert_allclose(np.ravel(delays), [0.01, 0.02] * 25, rtol=1e-12, atol=1e-15)
    report = channel.report(1.0)
    floats = {"busy_s": 0.5, "utilization": 0.5, "throughput_bps": 50 * 125 * 8 / 1.0,
              "access_delay_ms.mean": 15.0, "access_delay_ms.max": 20.0, "queue_length.mean": 0.75}
    got = {name: report[name] if "." not in name else report[name.split(".")[0]][name.split(".")[1]] for name in floats}
    assert_allclose([got[n] for n in floats], list(floats.values()), rtol=1e-12, atol=0)
    assert_allclose(report["utilization_series"], [13 * 0.02 / 0.5, 12 * 0.02 / 0.5], rtol=1e-12, atol=0)
    assert_allclose(report["queue_length_series"], [13 * 0.03 / 0.5, 12 * 0.03 / 0.5], rtol=1e-12, atol=0)
    assert {k: report[k] for k in ("access", "rate_bps", "stations", "frames", "delivered", "dropped",
                                   "drops_by_cause", "attempts", "collisions", "collided", "window_s")} == {
        "access": "fifo", "rate_bps": 1e5, "stations": 0, "frames": 50, "delivered": 50, "dropped": 0,
        "drops_by_cause": {}, "attempts": 50, "collisions": 0, "collided": 0, "window_s": 0.5}
    assert report["queue_length"]["max"] == 2


def test_a_frame_that_collides_max_attempts_times_is_recorded_lost_to_collision():
    # Two saturated stations, one attempt each: a frame that collides is given
    # up at once, recorded with its index and size, no delays and cause "collision"; the others are
    # delivered. The link records and the channel count the same losses.
    network = NetworkConfig(uplink=LinkConfig(channel="air"), downlink=LinkConfig(),
                            channels=(DCF.replace(max_attempts=1),))
    channels = make_channels(network, 0)
    recordings = [RecordingLink(LinkEmulator(network.uplink, 0, (robot, 0), channels["air"])) for robot in (0, 1)]
    queue = EventQueue()
    for robot, recording in enumerate(recordings):
        queue.add_robot(robot, {"uplink": recording, "downlink": LinkEmulator(LinkConfig(), 0, (robot, 1))})
    for k in range(40):
        for robot in (0, 1):
            queue.offer("uplink", 0.0, Message(k), SIZE + robot, robot)  # both saturated
    arrived = set()
    while (delivery := queue.next_delivery(1.0)) is not None:
        arrived.add((delivery.robot, delivery.message.seq))
    lost = 0
    for robot, recording in enumerate(recordings):
        records = recording.log.records
        assert sorted((r["index"], r["size"]) for r in records) == [(k, SIZE + robot) for k in range(40)]
        for record in records:
            if (robot, record["index"]) in arrived:
                assert len(record["delays"]) == 1 and record["cause"] == ""
            else:
                assert (record["delays"], record["cause"]) == ([], "collision")
                lost += 1
    assert 0 < lost < 80
    assert queue.channel_report(1.0)["air"]["drops_by_cause"] == {"collision": lost}


def test_a_fifo_channel_tail_drops_past_its_limit_and_counts_every_copy_it_sends():
    # Three frames at once, every 40 ms, limit 1 waiting: the first is sent, the second waits, the
    # third finds one waiting and is dropped (cause "queue"). Alone on a second channel, a link that
    # duplicates everything sends two copies of each frame: both count in the throughput.
    limited = NetworkConfig(uplink=LinkConfig(channel="air"), channels=(ChannelConfig("air", 1e5, 25, queue_limit=1),))
    channel = make_channels(limited)["air"]
    link = LinkEmulator(limited.uplink, 0, (0, 0), channel)
    fates = [link.offer(0.04 * (k // 3), SIZE) for k in range(30)]
    assert [f.cause for f in fates] == ["", "", "queue"] * 10
    report = channel.report(1.0)
    assert (report["frames"], report["delivered"], report["dropped"], report["drops_by_cause"]) == \
        (30, 20, 10, {"queue": 10})
    twice = NetworkConfig(uplink=LinkConfig(channel="air", duplicate=1.0), channels=(ChannelConfig("air", 1e5, 25),))
    channel = make_channels(twice)["air"]
    link = LinkEmulator(twice.uplink, 0, (0, 0), channel)
    for k in range(10):
        assert len(link.offer(0.04 * k, SIZE).delays) == 2
    report = channel.report(1.0)
    assert_allclose([report["throughput_bps"], report["busy_s"]], [10 * 2 * 125 * 8 / 1.0, 10 * 2 * 0.01],
                    rtol=1e-12, atol=0)
