"""The jitter of a link's second copy and the mixture's edge, written for mutants that survived the 2026-12-20 run."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from ncs.network.linkconfig import LinkConfig
from ncs.network.links import LinkDraws, standard_jitter
from tests.test_links import DELAY, JITTER, reference_cdf


def test_a_duplicates_jitter_has_the_configured_distribution_too() -> None:
    # One block of draws (4096 messages), seeded: the copy's jitter, as a delay, against netem's
    # paretonormal written from its definition. The seed is fixed, so the outcome is too.
    block = LinkDraws(LinkConfig(delay=DELAY, jitter=JITTER, distribution="paretonormal"), 7, (0, 1)).block(0)
    result = stats.kstest(DELAY + np.array(block.jitter_copy), reference_cdf("paretonormal"))
    assert result.pvalue > 0.01, result


def test_paretonormal_is_normal_for_a_select_draw_below_three_quarters_and_pareto_from_it() -> None:
    # Draws are multiples of 2^-53 in [0, 1): exactly 3/4 of them lie below 0.75, none above 1.
    # At value 0.5 the normal part gives its median, 0; the Pareto part its median,
    # (4/3)·(2^(1/3) − 1.5) (netem's pareto, mean 0: (4/3)(X − 1.5), X ~ Pareto(1, 3)).
    below = np.nextafter(0.75, 0.0)
    values = standard_jitter("paretonormal", np.full(3, 0.5), np.array([0.0, below, 0.75]))
    np.testing.assert_allclose(values, [0.0, 0.0, 4.0 / 3.0 * (2.0 ** (1.0 / 3.0) - 1.5)], rtol=1e-12, atol=1e-15)


def test_offer_on_a_contention_channel_is_refused_saying_why() -> None:
    from ncs.config.build import make_links
    from ncs.config.loading import load_config
    from ncs.core.errors import NetworkEmulationError

    link = make_links(load_config(None, ['network.profile="wifi-fleet"']).network, 0, 0)["uplink"]
    with pytest.raises(NetworkEmulationError, match=r"^link \(0, 0\): expected begin and finish from an event queue "
                       r"\(channel air, access csma, decides fates in simulated time, in process or lockstep\), "
                       r"got offer$"):
        link.offer(0.0, 100)
