"""The in-process closed loop: the reference that every distributed run must reproduce.

At each sample t_k the plant side measures and may transmit; a transmitted sample reaches
the controller at once (an ideal link), and its command is held from t_k on.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from controller.laws import make_law
from controller.sliding import sliding_variable
from plant.robot import RobotPlant
from scenario.config import ScenarioConfig
from scenario.trace import Trace

#: Called after each sample k with the trace buffers filled up to row k (``s`` is filled only at the end).
SampleObserver = Callable[[int, Trace], None]


def simulate(config: ScenarioConfig, seed: int = 0, observer: SampleObserver | None = None) -> Trace:
    """Run the closed loop of ``config`` for one disturbance seed, with no network.

    Parameters
    ----------
    config, seed
        The scenario and its disturbance seed.
    observer
        Optional; sees every sample as it is produced, so that a caller can write the trace
        incrementally or report progress without the core knowing about files or terminals.
    """
    plant = RobotPlant.from_config(config, seed)
    law = make_law(config)
    n = config.n_samples
    t = np.empty(n)
    q = np.empty((n, 3))
    q_r = np.empty((n, 3))
    e = np.empty((n, 3))
    u = np.empty((n, 2))
    lam = np.empty(n)
    transmit = np.zeros(n, dtype=bool)
    w_norm = np.empty(n)
    rho = np.empty(n)
    v_r = np.empty(n)
    omega_r = np.empty(n)
    s = np.empty((n, 2))
    buffers = Trace(t, q, q_r, e, s, u, lam, transmit, w_norm, rho, v_r, omega_r)

    state = plant.initial_state()
    ctrl = law.initial_state()
    norm = ctrl.weight_norm
    for k in range(n):
        q[k] = state.q
        state, outcome = plant.sample(state)
        if outcome.transmit:
            ctrl, command = law.update(ctrl, outcome.sample)
            state = plant.apply(state, command)
            norm = ctrl.weight_norm
        ref = outcome.reference
        t[k] = outcome.sample.t
        q_r[k] = (ref.x, ref.y, ref.theta)
        e[k] = outcome.sample.e
        u[k] = state.u
        lam[k] = outcome.lam
        transmit[k] = outcome.transmit
        w_norm[k] = norm
        rho[k] = ctrl.rho
        v_r[k] = ref.v
        omega_r[k] = ref.omega
        if observer is not None:
            observer(k, buffers)
        if k + 1 < n:
            state = plant.advance(state, plant.sample_time(k + 1))
    s[:] = sliding_variable(e, v_r, config.surface)
    return buffers
