"""The in-process closed loop: the reference that every distributed run must reproduce.

At each sample t_k the plant side measures and may transmit; a transmitted sample reaches
the controller at once (an ideal link), and its command is held from t_k on.
"""

from __future__ import annotations

import heapq
from collections.abc import Mapping
from typing import NamedTuple

import numpy as np

from controller.laws import make_law
from controller.sliding import sliding_variable
from network.frame_size import command_size, measurement_size
from network.lockstep import Link, LockstepNetwork
from plant.robot import RobotPlant
from scenario.config import ScenarioConfig
from scenario.signals import SensorSample
from scenario.trace import Trace, forward_fill


def simulate(config: ScenarioConfig, seed: int = 0) -> Trace:
    """Run the closed loop of ``config`` for one disturbance seed, with no network."""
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
        if k + 1 < n:
            state = plant.advance(state, plant.sample_time(k + 1))
    s = sliding_variable(e, v_r, config.surface)
    return Trace(t, q, q_r, e, s, u, lam, transmit, w_norm, rho, v_r, omega_r)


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


def simulate_networked(config: ScenarioConfig, seed: int, links: Mapping[str, Link],
                       robot: int = 0) -> NetworkedRun:
    """Run the closed loop through link models, in simulated time, in one process.

    The same semantics as the lockstep relay, event for event: a measurement sent at t_k
    is offered to the uplink at t_k; each delivered copy reaches the controller at its own
    instant, which answers at once unless the copy is stale (not newer than the last
    measurement used) or corrupted; the command is offered to the downlink then; the plant
    applies each delivered command at its instant unless it answers an older measurement
    than one already applied. ``tests/test_distributed.py`` checks that a lockstep run over
    the same links gives this trace bit for bit.
    """
    plant = RobotPlant.from_config(config, seed)
    law = make_law(config)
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
    updates_k: list[int] = []
    updates_w: list[float] = []
    updates_rho: list[float] = []
    counts = {"stale_measurements": 0, "rejected_measurements": 0, "stale_commands": 0,
              "rejected_commands": 0, "applied_commands": 0}

    state = plant.initial_state()
    ctrl = law.initial_state()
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
        if not last:
            state = plant.advance(state, t_next)
    initial = law.initial_state()
    w_norm = forward_fill(n, np.asarray(updates_k), np.asarray(updates_w), initial.weight_norm)
    rho = forward_fill(n, np.asarray(updates_k), np.asarray(updates_rho), float(initial.rho))
    s = sliding_variable(e, v_r, config.surface)
    trace = Trace(t, q, q_r, e, s, u, lam, transmit, w_norm, rho, v_r, omega_r)
    return NetworkedRun(trace, network.report(), {d: list(f) for d, f in network.fates.items()}, counts)


class NetworkedRun(NamedTuple):
    """A networked in-process run: the trace, the per-link counters and fates, the receivers' counts."""

    trace: Trace
    links: dict
    fates: dict
    receivers: dict
