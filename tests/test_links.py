"""Link emulation (network.links): statistics of every model, common random numbers, replay.

Every statistical test uses a fixed seed and at least 10,000 messages, and compares against
a bound that a wrong model would break (3σ for proportions, KS p > 0.01, 2-5 % for rates).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy import stats

from ncs.config.build import make_links
from ncs.core.errors import ConfigError, NetworkEmulationError, WireError
from ncs.loop.tracefile import read_fates
from ncs.network.linkconfig import ChannelConfig, LinkConfig, NetworkConfig
from ncs.network.links import (
    BLOCK,
    Fate,
    FateLog,
    LinkEmulator,
    RateLimiter,
    RecordingLink,
    ReplayLink,
    SharedChannel,
    describe_link,
    flip_bits,
    jitter_cdf,
    make_channels,
    pareto_cdf,
)
from ncs.network.wire import Measurement, decode, encode

N = 20_000
SEED = 7


def offer_all(link: LinkEmulator, n: int = N, dt: float = 0.01, size: int = 100) -> list[Fate]:
    return [link.offer(i * dt, size) for i in range(n)]


def within_3_sigma(count: int, n: int, p: float) -> None:
    sigma = np.sqrt(n * p * (1 - p))
    assert abs(count - n * p) <= 3 * sigma, f"{count} of {n}, expected {n * p:.1f} ± {3 * sigma:.1f}"


# -- loss -----------------------------------------------------------------------------------------
def test_bernoulli_loss_rate_within_3_sigma():
    fates = offer_all(LinkEmulator(LinkConfig(loss=0.05), SEED, (0, 0)))
    lost = sum(f.cause == "loss" for f in fates)
    within_3_sigma(lost, N, 0.05)
    assert all(f.delays == () for f in fates if f.cause) and all(f.delays == (0.0,) for f in fates if not f.cause)


def _loss_runs(lost: np.ndarray) -> np.ndarray:
    """Lengths of the runs of consecutive losses."""
    padded = np.concatenate(([0], lost.astype(int), [0]))
    edges = np.flatnonzero(np.diff(padded))
    return edges[1::2] - edges[0::2]


@pytest.mark.slow
def test_gilbert_elliott_stationary_loss_matches_theory():
    """General 4-parameter chain: π_B = p/(p + r), loss = π_G(1 − k) + π_B(1 − h).

    The chain moves G → B with p and B → G with r once per message, so its stationary law solves
    π_B = π_G p + π_B (1 − r), i.e. π_B = p/(p + r); a message in state S is lost with that state's
    probability, so the long-run loss is π_G(1 − k) + π_B(1 − h).
    """
    p, r, loss_bad, loss_good = 0.05, 0.2, 0.7, 0.02
    config = LinkConfig(ge_p=p, ge_r=r, ge_loss_bad=loss_bad, ge_loss_good=loss_good)
    n = 100_000
    fates = offer_all(LinkEmulator(config, SEED, (0, 0)), n)
    lost = np.mean([f.cause == "loss" for f in fates])
    theory = r / (p + r) * loss_good + p / (p + r) * loss_bad
    np.testing.assert_allclose(config.ge_stationary_loss, theory, rtol=1e-12, atol=0)
    np.testing.assert_allclose(lost, theory, rtol=0.05, atol=0)


@pytest.mark.slow
def test_simple_gilbert_mean_burst_is_one_over_r():
    """1 − h = 1, 1 − k = 0: losses are exactly the bad state, which lasts Geometric(r): mean 1/r."""
    p, r = 0.05, 0.25
    n = 100_000
    fates = offer_all(LinkEmulator(LinkConfig(ge_p=p, ge_r=r), SEED, (0, 0)), n)
    lost = np.array([f.cause == "loss" for f in fates])
    runs = _loss_runs(lost)
    np.testing.assert_allclose(runs.mean(), 1 / r, rtol=0.05, atol=0)
    np.testing.assert_allclose(lost.mean(), p / (p + r), rtol=0.05, atol=0)
    # Bursty, unlike Bernoulli loss of the same rate, whose mean run is 1/(1 − loss) ≈ 1.2.
    assert runs.mean() > 3


# -- delay distributions --------------------------------------------------------------------------
DELAY, JITTER = 0.1, 0.01


def reference_cdf(distribution: str):
    """The configured delay's CDF, written from netem's definitions (not from network.links)."""
    normal = stats.norm(loc=DELAY, scale=JITTER)
    # netem's pareto: delay + jitter·(4/3)(X − 1.5), X ~ Pareto(1, 3) = (delay − 2 jitter) + (4 jitter/3)·X.
    pareto = stats.pareto(b=3.0, loc=DELAY - 2 * JITTER, scale=4 * JITTER / 3)
    return {
        "uniform": stats.uniform(loc=DELAY - JITTER, scale=2 * JITTER).cdf,
        "normal": normal.cdf,
        "pareto": pareto.cdf,
        "paretonormal": lambda x: 0.75 * normal.cdf(x) + 0.25 * pareto.cdf(x),
    }[distribution]


def delays_of(config: LinkConfig, n: int = N, seed: int = SEED) -> np.ndarray:
    return np.array([f.delays[0] for f in offer_all(LinkEmulator(config, seed, (0, 0)), n)])


@pytest.mark.parametrize("distribution", ["uniform", "normal", "pareto", "paretonormal"])
@pytest.mark.slow
def test_delay_distribution_passes_ks(distribution):
    delays = delays_of(LinkConfig(delay=DELAY, jitter=JITTER, distribution=distribution))
    result = stats.kstest(delays, reference_cdf(distribution))
    assert result.pvalue > 0.01, result
    np.testing.assert_allclose(delays.mean(), DELAY, rtol=0, atol=5 * JITTER / np.sqrt(N) * 3)


@pytest.mark.parametrize("drawn, reference", [("normal", "uniform"), ("paretonormal", "normal"),
                                              ("pareto", "paretonormal")])
@pytest.mark.slow
def test_ks_tells_the_distributions_apart(drawn, reference):
    delays = delays_of(LinkConfig(delay=DELAY, jitter=JITTER, distribution=drawn))
    assert stats.kstest(delays, reference_cdf(reference)).pvalue < 0.01


@pytest.mark.slow
def test_delays_are_clipped_at_zero():
    delays = delays_of(LinkConfig(delay=0.001, jitter=0.01, distribution="normal"))
    assert delays.min() == 0.0
    np.testing.assert_allclose(np.mean(delays == 0.0), stats.norm.cdf(-0.1), rtol=0, atol=0.02)


@pytest.mark.parametrize("distribution", ["uniform", "normal", "pareto", "paretonormal"])
@pytest.mark.slow
def test_correlation_keeps_the_marginal_and_correlates_successive_jitter(distribution):
    rho = 0.6
    n = 100_000
    delays = delays_of(LinkConfig(delay=DELAY, jitter=JITTER, distribution=distribution, correlation=rho), n)
    thinned = delays[::50]  # ρ^50 ≈ 1e-11: nearly independent, so KS applies
    assert stats.kstest(thinned, reference_cdf(distribution)).pvalue > 0.01
    lag1 = stats.spearmanr(delays[:-1], delays[1:]).statistic
    if distribution == "paretonormal":
        # The mixture's component is drawn independently per message, which weakens the rank correlation.
        assert 0.3 < lag1 < 6 / np.pi * np.arcsin(rho / 2)
    else:  # a monotone map of the Gaussian AR(1): Spearman's ρ_S = (6/π)·asin(ρ/2)
        np.testing.assert_allclose(lag1, 6 / np.pi * np.arcsin(rho / 2), rtol=0, atol=0.01)
    if distribution == "normal":
        np.testing.assert_allclose(np.corrcoef(delays[:-1], delays[1:])[0, 1], rho, rtol=0, atol=0.01)
    independent = delays_of(LinkConfig(delay=DELAY, jitter=JITTER, distribution=distribution), n)
    np.testing.assert_allclose(stats.spearmanr(independent[:-1], independent[1:]).statistic, 0.0, atol=0.01)


# -- rate and queue -------------------------------------------------------------------------------
def _departures(fates: list[Fate], times: np.ndarray) -> np.ndarray:
    return np.array([t + f.queue_delay for f, t in zip(fates, times, strict=True) if f.delivered])


@pytest.mark.slow
def test_throughput_is_the_rate_above_it_and_tail_drop_starts():
    rate, size = 64e3, 100  # 12.5 ms per message
    link = LinkEmulator(LinkConfig(rate=rate, queue_limit=20), SEED, (0, 0))
    times = np.arange(N) * 0.01  # 80 kbit/s offered, 1.25 × the rate
    fates = [link.offer(t, size) for t in times]
    departures = _departures(fates, times)
    throughput = (len(departures) - 1) * size * 8 / (departures[-1] - departures[0])
    np.testing.assert_allclose(throughput, rate, rtol=0.02, atol=0)
    drops = sum(f.cause == "queue" for f in fates)
    np.testing.assert_allclose(drops / N, 1 - 64 / 80, rtol=0, atol=0.01)
    waits = np.array([f.queue_delay for f in fates if f.delivered])
    assert waits.max() <= 21 * 0.0125 + 1e-9  # never more than the queue plus the one in service


@pytest.mark.slow
def test_no_queue_drops_below_the_rate_and_throughput_is_the_offered_load():
    rate, size = 64e3, 100
    generator = np.random.default_rng(SEED)
    times = np.cumsum(generator.exponential(0.025, N))  # Poisson, 32 kbit/s: load 0.5
    link = LinkEmulator(LinkConfig(rate=rate, overhead=0, queue_limit=20), SEED, (0, 0))
    fates = [link.offer(t, size) for t in times]
    assert not any(f.cause for f in fates)
    np.testing.assert_allclose(N * size * 8 / times[-1], rate / 2, rtol=0.03, atol=0)
    assert min(f.queue_delay for f in fates) == pytest.approx(0.0125, abs=1e-12)  # serialisation alone


def test_overhead_counts_towards_the_rate():
    link = LinkEmulator(LinkConfig(rate=8e3, overhead=25), SEED, (0, 0))
    np.testing.assert_allclose(link.offer(0.0, 75).queue_delay, 0.1, rtol=1e-12, atol=0)  # 100 B at 1 kB/s


@pytest.mark.slow
def test_shared_channel_gives_both_links_the_channel_rate_together():
    rate, size = 100e3, 125  # 10 ms per message on the channel
    network = NetworkConfig(uplink=LinkConfig(channel="air"), channels=(ChannelConfig("air", rate, queue_limit=30),))
    channels = make_channels(network)
    robots = [make_links(network, SEED, robot, channels)["uplink"] for robot in (0, 1)]
    assert robots[0].limiter is robots[1].limiter
    generator = np.random.default_rng(SEED)
    # Each robot offers 80 kbit/s as a Poisson stream (160 kbit/s together), merged in time order.
    times = [np.cumsum(generator.exponential(0.0125, N)) for _ in robots]
    arrivals = sorted((t, robot) for robot in (0, 1) for t in times[robot])
    fates: list[list[Fate]] = [[], []]
    for t, robot in arrivals:
        fates[robot].append(robots[robot].offer(t, size))
    departures = np.sort(np.concatenate([_departures(fates[robot], times[robot]) for robot in (0, 1)]))
    throughput = (len(departures) - 1) * size * 8 / (departures[-1] - departures[0])
    np.testing.assert_allclose(throughput, rate, rtol=0.02, atol=0)
    shares = [sum(f.delivered for f in robot_fates) for robot_fates in fates]
    np.testing.assert_allclose(shares[0] / sum(shares), 0.5, rtol=0, atol=0.02)
    alone = LinkEmulator(LinkConfig(rate=rate, queue_limit=30), SEED, (0, 0))
    assert not any(alone.offer(t, size).cause for t in times[0])  # one robot alone fits in the channel


def test_offers_must_not_go_back_in_time():
    link = LinkEmulator(LinkConfig(delay=0.01), SEED, (0, 0))
    link.offer(1.0, 10)
    with pytest.raises(NetworkEmulationError, match=r"non-decreasing t_send, got 0.5 after 1.0"):
        link.offer(0.5, 10)
    network = NetworkConfig(uplink=LinkConfig(channel="air"), downlink=LinkConfig(channel="air"),
                            channels=(ChannelConfig("air", 1e6),))
    links = make_links(network, SEED, 0)
    links["uplink"].offer(2.0, 10)
    with pytest.raises(NetworkEmulationError, match=r"channel air: offers must come in non-decreasing t_send"):
        links["downlink"].offer(1.0, 10)


# -- duplication, reordering, corruption ----------------------------------------------------------
@pytest.mark.slow
def test_duplicate_fraction_within_3_sigma_and_copies_get_their_own_jitter():
    fates = offer_all(LinkEmulator(LinkConfig(duplicate=0.1, delay=DELAY, jitter=JITTER), SEED, (0, 0)))
    duplicated = [f for f in fates if f.duplicated]
    within_3_sigma(len(duplicated), N, 0.1)
    assert all(len(f.delays) == 2 for f in duplicated) and all(len(f.delays) == 1 for f in fates if not f.duplicated)
    copies = np.array([f.delays[1] for f in duplicated])
    assert stats.kstest(copies, reference_cdf("uniform")).pvalue > 0.01
    assert not any(f.delays[0] == f.delays[1] for f in duplicated)


@pytest.mark.slow
def test_reorder_fraction_within_3_sigma_and_reordered_skip_the_delay():
    fates = offer_all(LinkEmulator(LinkConfig(reorder=0.1, delay=0.05), SEED, (0, 0)))
    reordered = [f for f in fates if f.reordered]
    within_3_sigma(len(reordered), N, 0.1)
    assert all(f.delays == (0.0,) for f in reordered)
    assert all(f.delays == (0.05,) for f in fates if not f.reordered)


@pytest.mark.slow
def test_preserve_order_never_lets_a_message_overtake():
    config = LinkConfig(delay=0.05, jitter=0.04, distribution="normal")
    times = np.arange(N) * 0.005
    unordered = np.array([f.delays[0] for f in offer_all(LinkEmulator(config, SEED, (0, 0)), dt=0.005)]) + times
    ordered_fates = offer_all(LinkEmulator(LinkConfig(delay=0.05, jitter=0.04, distribution="normal",
                                                      preserve_order=True), SEED, (0, 0)), dt=0.005)
    ordered = np.array([f.delays[0] for f in ordered_fates]) + times
    assert np.any(np.diff(unordered) < 0)  # without it, jitter reorders
    assert np.all(np.diff(ordered) >= 0)
    np.testing.assert_array_equal(ordered, np.maximum.accumulate(unordered))


@pytest.mark.slow
def test_corruption_fraction_and_bit_positions():
    size = 142
    fates = offer_all(LinkEmulator(LinkConfig(corrupt=0.05, duplicate=0.2), SEED, (0, 0)), size=size)
    corrupted = [f for f in fates if f.corrupt_bits]
    within_3_sigma(len(corrupted), N, 0.05)
    positions = np.array([bit for f in corrupted for bit in f.corrupt_bits])
    assert all(len(f.corrupt_bits) == 1 for f in corrupted)
    assert positions.min() >= 0 and positions.max() < size * 8
    # Spread uniformly over the frame's bits (KS on the continuous-ised positions).
    assert stats.kstest((positions + 0.5) / (size * 8), "uniform").pvalue > 0.01


def test_a_corrupted_frame_fails_the_receivers_crc():
    message = Measurement(0, 1, 2, 0.02, 0.0, 0, (0.1, 0.2, 0.3), (0.0, 0.0, 0.0), True, 0.4, 0.5, 0.0, (0.1, 0.2))
    frame = encode(message)
    link = LinkEmulator(LinkConfig(corrupt=1.0), SEED, (0, 0))
    for i in range(200):
        fate = link.offer(i * 0.01, len(frame))
        corrupted = flip_bits(frame, fate.corrupt_bits)
        assert corrupted != frame and len(corrupted) == len(frame)
        with pytest.raises(WireError):
            decode(corrupted, Measurement)
    assert decode(flip_bits(frame, ()), Measurement) == message


def test_flip_bits_counts_from_the_most_significant_bit():
    assert flip_bits(b"\x00\x00", [0]) == b"\x80\x00"
    assert flip_bits(b"\x00\x00", [15]) == b"\x00\x01"
    assert flip_bits(b"\xff", [0, 7]) == b"\x7e"


# -- outages --------------------------------------------------------------------------------------
def test_outage_windows_drop_everything_inside_and_nothing_outside():
    config = LinkConfig(outages=((1.0, 2.0), (3.5, 3.75)), outage_period=5.0)
    fates = offer_all(LinkEmulator(config, SEED, (0, 0)), dt=0.001)  # 20 s
    ms = np.arange(N)
    phase = ms % 5000
    inside = (phase >= 1000) & (phase < 2000) | (phase >= 3500) & (phase < 3750)
    causes = np.array([f.cause for f in fates])
    np.testing.assert_array_equal(causes == "outage", inside)
    assert set(causes[~inside]) == {""}
    assert inside.sum() == 4 * 1250


def test_outage_without_period_happens_once():
    fates = offer_all(LinkEmulator(LinkConfig(outages=((1.0, 2.0),)), SEED, (0, 0)), dt=0.001)
    down = np.flatnonzero([f.cause == "outage" for f in fates])
    assert down[0] == 1000 and down[-1] == 1999 and len(down) == 1000


# -- common random numbers and determinism --------------------------------------------------------
CRN_CONFIG = LinkConfig(delay=0.02, jitter=0.005, distribution="paretonormal", correlation=0.3, loss=0.05,
                        ge_p=0.02, ge_r=0.3, ge_loss_bad=0.8, duplicate=0.05, reorder=0.05, corrupt=0.05)


def random_part(fate: Fate) -> tuple:
    return fate.index, fate.delays, fate.cause, bool(fate.corrupt_bits), fate.duplicated, fate.reordered


@pytest.mark.slow
def test_same_index_same_network_whatever_the_times_sizes_and_counts():
    time_triggered = LinkEmulator(CRN_CONFIG, SEED, (0, 0))
    event_triggered = LinkEmulator(CRN_CONFIG, SEED, (0, 0))
    a = [time_triggered.offer(i * 0.01, 142) for i in range(N)]
    generator = np.random.default_rng(1)
    times = np.cumsum(generator.exponential(0.3, 6_000))
    sizes = generator.integers(20, 300, 6_000)
    b = [event_triggered.offer(t, int(s)) for t, s in zip(times, sizes, strict=True)]
    assert [random_part(f) for f in a[:6_000]] == [random_part(f) for f in b]
    assert len(b) > BLOCK  # crosses a block boundary


def test_other_components_do_not_shift_the_draws():
    base = offer_all(LinkEmulator(CRN_CONFIG, SEED, (0, 0)), 12_000)
    lossier = offer_all(LinkEmulator(CRN_CONFIG.replace(loss=0.3), SEED, (0, 0)), 12_000)
    both = [(x, y) for x, y in zip(base, lossier, strict=True) if x.delivered and y.delivered]
    assert len(both) > 5_000
    assert all(x == y for x, y in both)
    assert sum(not y.delivered for y in lossier) > sum(not x.delivered for x in base)


def test_different_link_ids_and_seeds_differ():
    reference = [f.delays for f in offer_all(LinkEmulator(CRN_CONFIG, SEED, (0, 0)), 2_000)]
    for seed, link in ((SEED, (0, 1)), (SEED, (1, 0)), (SEED + 1, (0, 0)), (SEED, (0, 0, 0))):
        other = [f.delays for f in offer_all(LinkEmulator(CRN_CONFIG, seed, link), 2_000)]
        assert sum(x == y for x, y in zip(reference, other, strict=True)) < 200, (seed, link)


def test_make_links_gives_robots_and_directions_their_own_streams():
    network = NetworkConfig(uplink=CRN_CONFIG, downlink=CRN_CONFIG)
    links = {robot: make_links(network, SEED, robot) for robot in (0, 1)}
    fates = {(robot, d): [f.delays for f in offer_all(link, 1_000)] for robot in links for d, link in
             links[robot].items()}
    values = list(fates.values())
    assert all(values[i] != values[j] for i in range(4) for j in range(i))
    assert links[1]["downlink"].link == (1, 1)


@pytest.mark.slow
def test_same_seed_twice_gives_identical_fates():
    config = CRN_CONFIG.replace(rate=64e3, queue_limit=5, outages=((10.0, 12.0),), outage_period=50.0)
    first = offer_all(LinkEmulator(config, SEED, (3, 1)), dt=0.01, size=100)
    second = offer_all(LinkEmulator(config, SEED, (3, 1)), dt=0.01, size=100)
    assert first == second
    assert {f.cause for f in first} == {"", "loss", "queue", "outage"}


# -- record and replay ----------------------------------------------------------------------------
@pytest.mark.slow
def test_replay_reproduces_a_recorded_log_exactly_through_json():
    config = CRN_CONFIG.replace(rate=64e3, queue_limit=5)
    recorder = RecordingLink(LinkEmulator(config, SEED, (0, 0)))
    sizes = np.random.default_rng(2).integers(10, 200, 5_000)
    recorded = [recorder.offer(i * 0.01, int(s)) for i, s in enumerate(sizes)]
    text = json.dumps(recorder.log.records)
    replay = ReplayLink(json.loads(text))
    assert [replay.offer(i * 0.01, int(s)) for i, s in enumerate(sizes)] == recorded
    assert "5000" in replay.describe()
    with pytest.raises(NetworkEmulationError, match=r"expected at most 5000 messages, as many as the log holds fates, "
                                                    r"got message 5001 \(a log of a shorter run"):
        replay.offer(100.0, 10)


def test_replay_refuses_mismatches():
    log = FateLog()
    log.append(Fate(0, (0.01,)), 100)
    log.append(Fate(1, (), "loss"), 50)
    with pytest.raises(NetworkEmulationError, match="message 0 is 99 bytes, the log recorded 100"):
        ReplayLink(log).offer(0.0, 99)
    swapped = ReplayLink(list(reversed(log.records)))
    with pytest.raises(NetworkEmulationError, match="record 0 is for message 1"):
        swapped.offer(0.0, 50)
    with pytest.raises(NetworkEmulationError, match="fate record: expected the keys"):
        ReplayLink([{"index": 0}])
    assert log.entries() == [(Fate(0, (0.01,)), 100), (Fate(1, (), "loss"), 50)]


def test_fate_records_are_plain_and_exact():
    fate = Fate(3, (0.1 + 0.2, 1 / 3), "", (17,), 2 / 7, True, False)
    record = FateLog.to_record(fate, 142)
    assert json.loads(json.dumps(record)) == record
    assert FateLog.from_record(json.loads(json.dumps(record))) == (fate, 142)


# -- describe and the legacy models ---------------------------------------------------------------
def test_describe_names_the_model_in_familiar_units():
    assert LinkEmulator(LinkConfig(), SEED, (0, 0)).describe() == "ideal (no delay, no loss)"
    text = LinkEmulator(LinkConfig(delay=0.02, jitter=0.005, distribution="normal", loss=0.02, rate=64e3,
                                   outages=((1.0, 2.0),), outage_period=60.0), SEED, (0, 0)).describe()
    assert text == ("delay 20ms ± 5ms normal, loss 2%, outages [1s, 2s) every 60s, rate 64kbit overhead 0B")


def test_emulator_checks_its_channel():
    with pytest.raises(ConfigError, match="link names 'air' but was given 'none'"):
        LinkEmulator(LinkConfig(channel="air"), SEED, (0, 0))




@pytest.mark.parametrize("seed", [0, 3, 11])
def test_an_ideal_link_gives_what_its_draws_would(seed: int) -> None:
    # The ideal link skips its draws; taking them must give the same fates.
    config = LinkConfig()
    fast, drawn = LinkEmulator(config, seed, (0, 1)), LinkEmulator(config, seed, (0, 1))
    assert fast._ideal
    drawn._ideal = False
    fates = [fast.offer(i * 0.01, 100) for i in range(3000)]
    assert fates == [drawn.offer(i * 0.01, 100) for i in range(3000)]
    assert fates[7] == Fate(7, (0.0,))


# -- small pieces, each against values written out by hand ---------------------------------------
def test_flip_bits_reaches_every_byte():
    assert flip_bits(b"\x00\x00\x00", [17]) == b"\x00\x00\x40"
    assert flip_bits(b"\x00" * 4, [8, 31]) == b"\x00\x80\x00\x01"


def test_outages_repeat_with_a_period_under_a_second():
    # [0.1, 0.2) every 0.5 s: down in [0.1, 0.2), [0.6, 0.7), [1.1, 1.2), …
    link = LinkEmulator(LinkConfig(outages=((0.1, 0.2),), outage_period=0.5), SEED, (0, 0))
    causes = [link.offer(t, 100).cause for t in (0.05, 0.15, 0.35, 0.65, 0.75, 1.12)]
    assert causes == ["", "outage", "", "outage", "", "outage"]


def test_a_shared_channel_keeps_its_queue_limit():
    # 100-byte messages at 8 kbit/s take 0.1 s each: at t = 0 one is served, one waits, the third overflows.
    channel = SharedChannel(ChannelConfig(name="air", rate=8000.0, queue_limit=1))
    link = LinkEmulator(LinkConfig(channel="air"), SEED, (0, 0), channel)
    fates = [link.offer(0.0, 100) for _ in range(3)]
    assert [f.cause for f in fates] == ["", "", "queue"]
    np.testing.assert_allclose([fates[0].queue_delay, fates[1].queue_delay], [0.1, 0.2], rtol=1e-12, atol=0)


@pytest.mark.parametrize(("config", "text"), [
    (LinkConfig(delay=0.02), "delay 20ms"),
    (LinkConfig(jitter=0.005), "delay 0s ± 5ms uniform"),
    (LinkConfig(delay=0.1, jitter=0.01, distribution="pareto", correlation=0.25), "delay 100ms ± 10ms pareto corr 25%"),
    (LinkConfig(loss=0.02), "loss 2%"),
    (LinkConfig(ge_p=0.02, ge_r=0.2, ge_loss_bad=0.9, ge_loss_good=0.005), "gemodel p 2% r 20% 1-h 90% 1-k 0.5%"),
    (LinkConfig(outages=((1.0, 2.0), (3.0, 3.5))), "outages [1s, 2s), [3s, 3.5s)"),
    (LinkConfig(outages=((1.0, 2.0),), outage_period=60.0), "outages [1s, 2s) every 60s"),
    (LinkConfig(duplicate=0.1, reorder=0.2, corrupt=0.003), "duplicate 10%, reorder 20%, corrupt 0.3%"),
    (LinkConfig(delay=0.001, preserve_order=True), "delay 1ms, in order"),
    (LinkConfig(rate=64e3), "rate 64kbit overhead 0B"),
    (LinkConfig(rate=64e3, overhead=20, queue_limit=5), "rate 64kbit overhead 20B limit 5"),
    (LinkConfig(delay=0.005, loss=0.01, rate=1e6), "delay 5ms, loss 1%, rate 1mbit overhead 0B"),
])
def test_describe_names_each_part_in_netem_words(config: LinkConfig, text: str) -> None:
    assert describe_link(config) == text
    assert LinkEmulator(config, SEED, (0, 0)).describe() == text


def test_describe_names_the_shared_channel() -> None:
    channel = SharedChannel(ChannelConfig(name="air", rate=8000.0, queue_limit=1))
    assert channel.describe() == "channel air rate 8kbit overhead 0B limit 1"
    assert SharedChannel(ChannelConfig(name="b", rate=1e6, overhead=34)).describe() == \
        "channel b rate 1mbit overhead 34B"
    with_preamble = ChannelConfig(name="c", rate=2e6, overhead=8, preamble=192e-6, queue_limit=4)
    assert SharedChannel(with_preamble).describe() == "channel c rate 2mbit overhead 8B preamble 192us limit 4"
    link = LinkEmulator(LinkConfig(channel="air", loss=0.01), SEED, (0, 0), channel)
    assert link.describe() == "loss 1%, on channel air rate 8kbit overhead 0B limit 1"


@pytest.mark.parametrize("distribution", ["uniform", "normal", "pareto", "paretonormal"])
def test_jitter_cdf_is_netems_standardised_distribution(distribution: str) -> None:
    # delay 0, jitter 1: scipy's distributions as in reference_cdf above
    normal = stats.norm()
    pareto = stats.pareto(b=3.0, loc=-2.0, scale=4.0 / 3.0)
    expected = {"uniform": stats.uniform(loc=-1.0, scale=2.0).cdf, "normal": normal.cdf, "pareto": pareto.cdf,
                "paretonormal": lambda x: 0.75 * normal.cdf(x) + 0.25 * pareto.cdf(x)}[distribution]
    x = np.linspace(-3.0, 6.0, 181)
    np.testing.assert_allclose(jitter_cdf(distribution, x), expected(x), rtol=1e-12, atol=1e-15)


def test_pareto_cdf_by_hand() -> None:
    # x = 4/3 (X − 1.5) with X ~ Pareto(1, 3): F(x) = 1 − (3x/4 + 1.5)^−3 above x = −2/3, else 0
    x = np.array([-5.0, -2.0 / 3.0, 0.0, 1.0, 10.0])
    expected = [0.0, 0.0, 1 - 1.5**-3, 1 - 2.25**-3, 1 - 9.0**-3]
    np.testing.assert_allclose(pareto_cdf(x), expected, rtol=1e-14, atol=0)


def test_a_fate_log_reads_its_records_and_a_recording_link_writes_to_the_log_it_is_given() -> None:
    fate = Fate(0, (0.25,), "", (3,), 0.125, False, True)
    log = FateLog([FateLog.to_record(fate, 80)])
    assert log.entries() == [(fate, 80)]

    class Fixed:
        def offer(self, t_send: float, size: int) -> Fate:
            return Fate(1, (0.5,))

        def describe(self) -> str:
            return "fixed"

    recording = RecordingLink(Fixed(), log)
    assert recording.log is log
    recording.offer(0.0, 90)
    assert log.entries() == [(fate, 80), (Fate(1, (0.5,)), 90)]
    assert recording.describe() == "fixed (recording)"


def test_a_message_that_finishes_as_the_next_arrives_has_left_the_queue():
    # 100 B at 8 kbit/s: 0.1 s each. At t = 0 one is served and one waits (limit 1); at t = 0.1 the
    # first has just left, the second is being served, so a third may wait.
    limiter = RateLimiter(8000.0, 0, 1, "test")
    assert limiter.admit(0.0, 100, 1) == (0.1,)
    assert limiter.admit(0.0, 100, 1) == (0.2,)
    assert limiter.admit(0.1, 100, 1) == pytest.approx((0.3,), abs=1e-15)
    assert limiter.admit(0.1, 100, 1) is None  # and a fourth overflows


def test_draw_blocks_out_of_order_are_refused_by_name():
    from ncs.network.links import LinkDraws

    draws = LinkDraws(LinkConfig(loss=0.1), SEED, (0, 1))
    draws.block(0)
    with pytest.raises(NetworkEmulationError, match=r"^link \(0, 1\): draw blocks must be taken in order, "
                                                    r"asked for 2$"):
        draws.block(2)


def test_a_channel_given_to_a_link_that_names_none_is_refused():
    channel = SharedChannel(ChannelConfig(name="air", rate=8000.0))
    with pytest.raises(ConfigError, match=r"^channel: link names 'no channel' but was given 'air'$"):
        LinkEmulator(LinkConfig(), SEED, (0, 0), channel)


def test_a_link_of_one_bit_per_second_is_rate_limited():
    link = LinkEmulator(LinkConfig(rate=1.0), SEED, (0, 0))
    assert link.offer(0.0, 1).queue_delay == 8.0  # one byte at 1 bit/s


@pytest.mark.parametrize(("size", "match"), [(-1, r"^link \(0, 0\): size: expected ≥ 0 bytes, got -1$")])
def test_a_negative_size_is_refused(size: int, match: str):
    with pytest.raises(NetworkEmulationError, match=match):
        LinkEmulator(LinkConfig(loss=0.5), SEED, (0, 0)).offer(0.0, size)


def test_an_empty_frame_is_offered_and_never_corrupted():
    link = LinkEmulator(LinkConfig(corrupt=1.0), SEED, (0, 0))
    fates = [link.offer(0.01 * i, 0) for i in range(20)]
    assert all(f.delivered and f.corrupt_bits == () for f in fates)


def test_corruption_reaches_every_bit_of_a_one_byte_frame():
    link = LinkEmulator(LinkConfig(corrupt=1.0), SEED, (0, 0))
    bits = {bit for i in range(400) for bit in link.offer(0.01 * i, 1).corrupt_bits}
    assert bits == set(range(8))


def test_an_outage_fate_keeps_its_index():
    link = LinkEmulator(LinkConfig(outages=((0.0, 1.0),)), SEED, (0, 0))
    assert [link.offer(0.1 * i, 10) for i in range(3)] == [Fate(i, (), "outage") for i in range(3)]


def test_a_duplicated_reordered_message_has_two_copies():
    link = LinkEmulator(LinkConfig(duplicate=1.0, reorder=1.0), SEED, (0, 0))
    assert [link.offer(0.01 * i, 10).delays for i in range(5)] == [(0.0, 0.0)] * 5
    limited = LinkEmulator(LinkConfig(duplicate=1.0, reorder=1.0, rate=8000.0), SEED, (0, 1))
    np.testing.assert_allclose(limited.offer(0.0, 100).delays, [0.1, 0.2], rtol=1e-12, atol=0)
    assert limited.offer(0.0, 100).queue_delay == pytest.approx(0.3, abs=1e-12)  # the pair took two slots


GOOD_FATE = {"index": 0, "size": 140, "delays": [0.01], "cause": "", "corrupt_bits": [], "queue_delay": 0.0,
             "duplicated": False, "reordered": False}


@pytest.mark.parametrize(("change", "problem"), [
    ({"corrupt_bits": [10**9]}, r"corrupt_bits: bit positions within the frame's size"),  # (was an IndexError mid-run)
    ({"delays": [float("nan")]}, r"delays: at most two finite delays ≥ 0 s"),  # (was a stall, blamed on the relay)
    ({"delays": [-5.0]}, r"delays: at most two finite delays ≥ 0 s"),  # (was accepted)
    ({"delays": "x"}, r"delays: at most two finite delays ≥ 0 s"),
    ({"cause": "meteor", "delays": []}, r"cause: \"\" with delays, or one of loss"),  # (was accepted)
    ({"cause": "loss"}, r"cause: \"\" with delays"),  # dropped, yet delivered
    ({"size": 999}, r"size: a whole number of bytes from 1 to 512"),
    ({"index": -1}, r"index: a whole number above the record before's"),
    ({"queue_delay": float("inf")}, r"queue_delay: a finite delay ≥ 0 s"),
    ({"duplicated": "yes"}, r"duplicated and reordered: true or false"),
    ({"extra": 1}, r"the keys cause, corrupt_bits, delays"),
    # The edges of each rule (mutation testing found them untested):
    ({"index": 0}, r"index: a whole number above the record before's"),  # the same index again
    ({"size": 0}, r"size: a whole number of bytes from 1 to 512"),
    ({"size": 513}, r"size: a whole number of bytes from 1 to 512"),
    ({"delays": [0.1, 0.2, 0.3], "duplicated": True}, r"delays: at most two finite delays ≥ 0 s"),
    ({"delays": {}, "cause": "loss"}, r"delays: at most two finite delays ≥ 0 s"),  # not a list, yet empty
    ({"delays": 5, "cause": "loss"}, r"delays: at most two finite delays ≥ 0 s"),
    ({"size": 1, "corrupt_bits": [8]}, r"corrupt_bits: bit positions within the frame's size"),  # one past the last
    ({"corrupt_bits": [-1]}, r"corrupt_bits: bit positions within the frame's size"),
    ({"corrupt_bits": [True]}, r"corrupt_bits: bit positions within the frame's size"),
])
def test_a_fate_log_with_a_record_no_relay_writes_is_refused_before_the_run(tmp_path, change, problem):
    path = tmp_path / "fates.json"
    path.write_text(json.dumps({"seed": 0, "uplink": [GOOD_FATE, {**GOOD_FATE, "index": 1, **change}],
                                       "downlink": []}))
    with pytest.raises(ConfigError, match=r"^--replay-fates: expected fate records as ncs relay --record-fates "
                                          r"writes them \(" + problem + r".*\), got uplink record 1 of "):
        read_fates(path, 0)
    path.write_text(json.dumps({"seed": 0, "uplink": [GOOD_FATE], "downlink": [GOOD_FATE]}))
    assert read_fates(path, 0)["downlink"] == [GOOD_FATE]


@pytest.mark.parametrize("change", [
    {"size": 1, "corrupt_bits": [0, 7]},  # the first and the last bit of the smallest frame
    {"size": 512, "corrupt_bits": [4095]},  # the largest frame's last bit
    {"delays": [0.0, 0.5], "duplicated": True},  # two copies
    {"delays": [], "cause": "collision"},
])
def test_a_fate_record_at_the_edge_of_each_rule_is_replayed(tmp_path, change):
    record = {**GOOD_FATE, "index": 1, **change}
    path = tmp_path / "fates.json"
    path.write_text(json.dumps({"seed": 0, "uplink": [GOOD_FATE, record], "downlink": []}))
    assert read_fates(path, 0)["uplink"] == [GOOD_FATE, record]


@pytest.mark.slow
@pytest.mark.parametrize("distribution", ["normal", "paretonormal", "uniform"])
def test_a_link_imports_nothing_at_its_first_offer(distribution):
    """A link model is ready once built: its first offer imports nothing. With normal or Pareto-normal
    jitter the first offer imported scipy.special (0.2-0.4 s), which stalled a realtime relay mid-run
    (latency max 454 ms against 33 ms; found by a new-user helper)."""
    import subprocess
    import sys

    code = ("import sys\n"
            "from ncs.network.linkconfig import LinkConfig\n"
            "from ncs.network.links import LinkEmulator\n"
            f"link = LinkEmulator(LinkConfig(delay=0.01, jitter=0.003, distribution={distribution!r}, loss=0.1), 0, "
            "(0, 0))\n"
            "before = set(sys.modules)\n"
            "link.offer(0.0, 100)\n"
            "print(sorted(set(sys.modules) - before))\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"
