"""Named random streams.

Every draw in the testbed comes from a :class:`numpy.random.Generator` seeded through a
:class:`numpy.random.SeedSequence` whose spawn key names what it is for, so that adding a
consumer never shifts the numbers another one sees. The network emulator keys its streams
by (link, message index), which gives event- and time-triggered runs the same network.
"""

from __future__ import annotations

import numpy as np

#: Spawn-key namespaces.
DISTURBANCE = 1
NETWORK = 2


def stream(seed: int, *key: int) -> np.random.Generator:
    """The generator for ``key`` under the run seed ``seed``."""
    if seed < 0:
        raise ValueError(f"seed: expected a non-negative integer, got {seed!r}")
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=tuple(key)))
