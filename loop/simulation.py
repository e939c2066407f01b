"""The in-process closed loop: the reference that every distributed run must reproduce.

At each sample t_k the plant side measures and may transmit. The transmission goes
through the scenario's network (the same link models and event queue as the relay's);
over an ideal network it reaches the controller at once and its command is held from
t_k on.
"""

from __future__ import annotations

import heapq
from collections.abc import Callable, Mapping
from typing import NamedTuple

import numpy as np

from ncs.config.build import make_law, make_links, make_plant
from ncs.config.scenario import ScenarioConfig
from ncs.controller.sliding import sliding_variable
from ncs.core.signals import SensorSample
from ncs.loop.trace import Trace, forward_fill
from ncs.network.eventqueue import Link, LockstepNetwork
from ncs.network.frame_size import command_size, measurement_size

#: Called after each sample k with the trace buffers filled up to row k (``s`` is filled only at the end).
SampleObserver = Callable[[int, Trace], None]


class UplinkMessage(NamedTuple):
    """A measurement in flight (what the wire's ``Measurement`` carries)."""

    seq: int
    k: int
    sample: SensorSample


class DownlinkMessage(NamedTuple):
    """A command in flight (what the wire's ``Command`` carries)."""

    seq: int
    meas_seq: int
    k: int
    u: tuple[float, float]


def simulate(config: ScenarioConfig, seed: int = 0, observer: SampleObserver | None = None,
             links: Mapping[str, Link] | None = None) -> Trace:
    """Run the closed loop of ``config`` for one seed in one process: the reference run.

    Parameters
    ----------
    config, seed
        The scenario and its seed (disturbances and network).
    observer
        Optional; sees every sample as it is produced, so that a caller can write the trace
        incrementally or report progress without the core knowing about files or terminals.
    links
        Link models to use instead of those of ``config.network`` (e.g. a replay).
    """
    return simulate_networked(config, seed, links, observer=observer).trace


def simulate_networked(config: ScenarioConfig, seed: int = 0, links: Mapping[str, Link] | None = None,
                       robot: int = 0, observer: SampleObserver | None = None) -> NetworkedRun:
    """Run the closed loop through link models, in simulated time, in one process.

    The same semantics as the lockstep relay, event for event: a measurement sent at t_k
    is offered to the uplink at t_k; each delivered copy reaches the controller at its own
    instant, which answers at once unless the copy is stale (not newer than the last
    measurement used) or corrupted; the command is offered to the downlink then; the plant
    applies each delivered command at its instant unless it answers an older measurement
    than one already applied. ``tests/test_network_distributed.py`` checks that a lockstep run
    over the same links gives this trace bit for bit. Over an ideal network every event is
    answered at its own sample, as in the paper's loop.

    ‖Ŵ‖ and ϱ̂ belong to the sample of the measurement that produced them; an observer sees
    the values known so far, and the returned trace the final ones.
    """
    plant = make_plant(config, seed)
    law = make_law(config)
    if links is None:
        links = make_links(config.network, seed, robot)
    network = LockstepNetwork(links)
    n = config.n_samples
    t = np.empty(n)
    q = np.empty((n, 3))
    q_r = np.empty((n, 3))
    e = np.empty((n, 3))
    u = np.empty((n, 2))
    lam = np.empty(n)
    transmit = np.zeros(n, dtype=bool)
    v_r = np.empty(n)
    omega_r = np.empty(n)
    w_norm = np.empty(n)
    rho = np.empty(n)
    s = np.empty((n, 2))
    buffers = Trace(t, q, q_r, e, s, u, lam, transmit, w_norm, rho, v_r, omega_r)
    updates_k: list[int] = []
    updates_w: list[float] = []
    updates_rho: list[float] = []
    counts = {"stale_measurements": 0, "rejected_measurements": 0, "stale_commands": 0,
              "rejected_commands": 0, "applied_commands": 0}

    state = plant.initial_state()
    initial = ctrl = law.initial_state()
    meas_sent = cmds_sent = 0
    last_used = last_applied = -1
    pending: list[tuple[float, int, DownlinkMessage]] = []
    for k in range(n):
        q[k] = state.q
        state, outcome = plant.sample(state)
        if outcome.transmit:
            network.offer("uplink", outcome.sample.t, UplinkMessage(meas_sent, k, outcome.sample),
                          measurement_size(robot, meas_sent, k))
            meas_sent += 1
        t_next = plant.sample_time(k + 1)
        while (delivery := network.next_delivery(t_next)) is not None:
            message = delivery.message
            if delivery.direction == "downlink":
                if delivery.fate.corrupt_bits:
                    counts["rejected_commands"] += 1
                else:
                    heapq.heappush(pending, (delivery.t_deliver, message.seq, message))
                continue
            if delivery.fate.corrupt_bits:
                counts["rejected_measurements"] += 1
            elif message.seq <= last_used:
                counts["stale_measurements"] += 1
            else:
                last_used = message.seq
                ctrl, command = law.update(ctrl, message.sample)
                updates_k.append(message.k)
                updates_w.append(ctrl.weight_norm)
                updates_rho.append(float(ctrl.rho))
                reply = DownlinkMessage(cmds_sent, message.seq, message.k, (float(command[0]), float(command[1])))
                network.offer("downlink", delivery.t_deliver, reply,
                              command_size(robot, cmds_sent, message.seq, message.k))
                cmds_sent += 1
        last = k + 1 == n
        # Commands due before t_{k+1} apply at their own instants (only those due by t_N at the end).
        while pending and pending[0][0] < t_next:
            if last and pending[0][0] > state.t:
                break
            t_deliver, _, reply = heapq.heappop(pending)
            if t_deliver > state.t:
                state = plant.advance(state, t_deliver)
            if reply.meas_seq <= last_applied:
                counts["stale_commands"] += 1
                continue
            last_applied = reply.meas_seq
            counts["applied_commands"] += 1
            state = plant.apply(state, reply.u)
        ref = outcome.reference
        t[k] = outcome.sample.t
        q_r[k] = (ref.x, ref.y, ref.theta)
        e[k] = outcome.sample.e
        u[k] = state.u
        lam[k] = outcome.lam
        transmit[k] = outcome.transmit
        v_r[k] = ref.v
        omega_r[k] = ref.omega
        w_norm[k] = ctrl.weight_norm
        rho[k] = ctrl.rho
        if observer is not None:
            observer(k, buffers)
        if not last:
            state = plant.advance(state, t_next)
    w_norm[:] = forward_fill(n, np.asarray(updates_k), np.asarray(updates_w), initial.weight_norm)
    rho[:] = forward_fill(n, np.asarray(updates_k), np.asarray(updates_rho), float(initial.rho))
    s[:] = sliding_variable(e, v_r, config.surface)
    return NetworkedRun(buffers, network.report(), counts)


class NetworkedRun(NamedTuple):
    """A networked in-process run: the trace, the per-link counters, the receivers' counts."""

    trace: Trace
    links: dict
    receivers: dict
