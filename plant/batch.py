"""RK4 of (3) for many robots at once: a fleet's robots integrate each sample together.

:func:`~plant.kinematics.integrate_zoh` steps one robot with Python floats; a fleet of N
robots pays that N times per sample. :class:`BatchIntegrator` steps robots whose right-hand
sides have the same form (the ellipse or a placed ellipse, the same numbers of tones, skid on
or off) as numpy arrays over the robots, one array operation where one robot took N scalar ones.

Every float is the one :func:`~plant.kinematics.integrate_zoh` computes for that robot: each
array operation is the scalar operation, elementwise, in the scalar code's order (sums of
tones column by column, never ``np.sum``; sin² as ``float_power``, which is the ``**`` of the
scalar code, not ``x * x``). That needs numpy's elementwise sin, cos, sqrt and float_power
to return exactly what the math module returns; :func:`agrees` checks this on this machine,
and without it nothing is batched. θ_r's atan2 is the math module's, robot by robot: numpy's
arctan2 differs from it in the last bit on some CPUs (with AVX-512 here, 39 of the 512 probes
of :func:`agrees`). A robot whose result is not finite
is left to the scalar code, so that a diverging robot stops exactly where it would alone (its
step raises, or its next sample does).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from operator import itemgetter
from typing import NamedTuple

import numpy as np

from ncs.plant.reference import Ellipse, PlacedEllipse
from ncs.plant.robot import PlantState, RobotPlant

TWO_PI = 2.0 * math.pi

#: Fewer robots than this (of one form and one step count) are stepped by the scalar code: arrays cost more there (on 2
#: cores here, 24 robots took 0.84× the scalar time, 16 took 1.4×: tools/bench_fleet.py --batch).
MIN_BATCH = 24


@functools.cache
def agrees() -> bool:
    """Whether numpy's elementwise functions give the math module's floats here, bit for bit.

    Asked once, when the first fleet is built (not at import: every command imports this)."""
    probe = np.random.default_rng(0).uniform(-50.0, 50.0, 512)
    values = probe.tolist()
    ok = np.sin(probe).tolist() == [math.sin(a) for a in values]
    ok &= np.cos(probe).tolist() == [math.cos(a) for a in values]
    ok &= np.sqrt(np.abs(probe)).tolist() == [math.sqrt(abs(a)) for a in values]
    # x ** 2 and x * x differ in about 0.09 % of values here: enough of them that a float_power
    # that squared would be found (11 differences with this probe).
    small = np.sin(np.random.default_rng(1).uniform(-50.0, 50.0, 16384))
    return ok and np.float_power(small, 2.0).tolist() == [a ** 2 for a in small.tolist()]


def _atan2(y: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``math.atan2`` elementwise over the broadcast of ``y`` and ``x`` (numpy's arctan2 is not always its float)."""
    y, x = np.broadcast_arrays(y, x)
    return np.fromiter(map(math.atan2, y.ravel().tolist(), x.ravel().tolist()), dtype=float,
                       count=y.size).reshape(y.shape)


def signature(plant: RobotPlant) -> tuple | None:
    """The form of ``plant``'s right-hand side; robots of one signature integrate together (None: never)."""
    reference = plant.params.reference
    if type(reference) not in (Ellipse, PlacedEllipse):
        return None
    rhs = plant.params._rhs
    return type(reference), len(rhs.dv_tones), len(rhs.dw_tones), len(rhs.m_tones), rhs.skids


class _Constants(NamedTuple):
    """A set of robots' constants, each an array over the robots, shape (m,) unless said."""

    dv_bias: np.ndarray
    dw_bias: np.ndarray
    m_bias: np.ndarray
    dv_scale: np.ndarray
    dw_scale: np.ndarray
    gain: np.ndarray
    chi: np.ndarray
    rate: np.ndarray
    l1: np.ndarray
    l2: np.ndarray
    l2_rate: np.ndarray  # l2·ϖ, the left-most product of the ellipse's ẏ_r
    neg_l1_rate: np.ndarray  # (−l1)·ϖ, of its ẋ_r
    shift: np.ndarray
    dx: np.ndarray
    dy: np.ndarray
    #: Every tone of δv, δω and m, in that order, shape (tones, 1, m): a_j, 2π f_j, φ_j.
    amplitude: np.ndarray
    angular: np.ndarray
    phase: np.ndarray

    def take(self, rows: np.ndarray) -> _Constants:
        """The constants of the robots at ``rows``, in that order."""
        return _Constants(*(value[..., rows] for value in self))


def _constants(plants: Sequence[RobotPlant]) -> _Constants:
    rhs = [plant.params._rhs for plant in plants]
    refs = [plant.params.reference for plant in plants]

    def column(values) -> np.ndarray:
        return np.array(list(values), dtype=float)

    tones = np.array([r.dv_tones + r.dw_tones + r.m_tones for r in rhs], dtype=float).reshape(len(rhs), -1, 3)
    by_tone = tones.transpose(2, 1, 0)[:, :, np.newaxis, :]  # (part, tone, 1, robot)
    placed = [(ref.shift, ref.dx, ref.dy) if type(ref) is PlacedEllipse else (0.0, 0.0, 0.0) for ref in refs]
    return _Constants(
        column(r.dv_bias for r in rhs), column(r.dw_bias for r in rhs), column(r.m_bias for r in rhs),
        column(r.dv_scale for r in rhs), column(r.dw_scale for r in rhs), column(r.gain for r in rhs),
        column(r.chi for r in rhs), column(ref.rate for ref in refs), column(ref.l1 for ref in refs),
        column(ref.l2 for ref in refs), column(ref.l2 * ref.rate for ref in refs),
        column(-ref.l1 * ref.rate for ref in refs),
        column(p[0] for p in placed), column(p[1] for p in placed), column(p[2] for p in placed),
        np.ascontiguousarray(by_tone[0]), np.ascontiguousarray(by_tone[1]), np.ascontiguousarray(by_tone[2]))


def _wrap(angle: np.ndarray) -> np.ndarray:
    """:func:`~plant.posture.wrap_angle`, elementwise."""
    wrapped = angle - TWO_PI * np.ceil((angle - math.pi) / TWO_PI)
    if (np.abs(wrapped) >= math.pi).any():  # the corrections within an ulp of an odd multiple of π
        wrapped = np.where(wrapped > math.pi, wrapped - TWO_PI,
                           np.where(wrapped <= -math.pi, wrapped + TWO_PI, wrapped))
    return wrapped


class _Family:
    """Robots of one signature: their constants, and subsets of them as asked for."""

    def __init__(self, key: tuple, plants: Sequence[RobotPlant]) -> None:
        self.placed = key[0] is PlacedEllipse
        self.tones = key[1:4]
        self.skids = key[4]
        self.all = _constants(plants)
        self.size = len(plants)
        self._subsets: dict[tuple[int, ...], _Constants] = {}

    def constants(self, rows: list[int]) -> _Constants:
        if len(rows) == self.size:
            return self.all  # rows are in order and distinct
        key = tuple(rows)
        found = self._subsets.get(key)
        if found is None:
            if len(self._subsets) > 256:
                self._subsets.clear()
            found = self._subsets[key] = self.all.take(np.array(rows, dtype=np.intp))
        return found

    def terms(self, c: _Constants, t: np.ndarray, v: np.ndarray, w: np.ndarray) -> tuple:
        """:meth:`~plant.kinematics._SplitRhs.at` at every stage time ``t`` (shape (stages, m)) at once."""
        # Every tone of the three multisines at every stage time, then each multisine summed
        # tone by tone, as Multisine sums them.
        waves = c.amplitude * np.sin(c.angular * t + c.phase)
        n_dv, n_dw, _ = self.tones
        # Each sum starts from its bias at every stage (a multisine without tones is its bias).
        dv = np.broadcast_to(c.dv_bias, t.shape)
        for j in range(n_dv):
            dv = dv + waves[j]
        dw = np.broadcast_to(c.dw_bias, t.shape)
        for j in range(n_dv, n_dv + n_dw):
            dw = dw + waves[j]
        v_total, w_total = v + (c.dv_scale * v + dv), w + (c.dw_scale * w + dw)
        if not self.skids:
            return v_total, w_total, None, None, None, None
        m = np.broadcast_to(c.m_bias, t.shape)
        for j in range(n_dv + n_dw, len(waves)):
            m = m + waves[j]
        angle = c.rate * (t + c.shift) if self.placed else c.rate * t
        cos_a, sin_a = np.cos(angle), np.sin(angle)
        x_r, y_r = c.l1 * cos_a, c.l2 * sin_a
        if self.placed:
            x_r, y_r = x_r + c.dx, y_r + c.dy
        return v_total, w_total, c.gain * m, x_r, y_r, _atan2(c.l2_rate * cos_a, c.neg_l1_rate * sin_a)

    def rates(self, c: _Constants, terms: tuple, stage: int, q: np.ndarray, out: np.ndarray) -> np.ndarray:
        """:meth:`~plant.kinematics._SplitRhs.rates` at stage ``stage`` of ``terms``, elementwise:
        q (3, m) in, q̇ (3, m) written to ``out``."""
        v_total, w_total, skid_scale, x_r, y_r, theta_r = terms
        x, y, theta = q
        v_total = v_total[stage]
        cos_t, sin_t = np.cos(theta), np.sin(theta)
        if self.skids:
            dx, dy = x_r[stage] - x, y_r[stage] - y
            # −s·dx + c·dy of the scalar code is c·dy − s·dx to the bit (negation is exact).
            x_e, y_e = cos_t * dx + sin_t * dy, cos_t * dy - sin_t * dx
            theta_e = _wrap(theta_r[stage] - theta)
            mu = skid_scale[stage] * ((np.float_power(np.sin(theta_e), 2.0) + 0.1 * np.abs(x_e * y_e))
                                      * np.sqrt(x_e * x_e + c.chi))
        else:
            mu = 0.0
        np.multiply(v_total, cos_t, out=out[0])
        out[0] += mu * sin_t
        np.multiply(v_total, sin_t, out=out[1])
        out[1] -= mu * cos_t
        out[2] = w_total[stage]
        return out

    def integrate(self, c: _Constants, n: int, q: np.ndarray, u: np.ndarray, t0: np.ndarray, span: np.ndarray
                  ) -> np.ndarray:
        """:func:`~plant.kinematics.integrate_zoh` with ``n`` steps, over robots: q (3, m), u (2, m),
        t0 and span (m,); returns q (3, m)."""
        v, w = u
        h = span / n
        half, sixth = 0.5 * h, h / 6.0
        # The stage times of every step (t, t + h/2, t + h), computed as the scalar code does,
        # so the terms in t of the whole interval come from one set of array operations.
        times = []
        for i in range(n):
            t = t0 + i * h
            times += (t, t + half, t + h)
        terms = self.terms(c, np.array(times), v, w)
        k1, k2, k3, k4 = (np.empty_like(q) for _ in range(4))
        for i in range(n):
            start, mid, end = 3 * i, 3 * i + 1, 3 * i + 2
            self.rates(c, terms, start, q, k1)
            self.rates(c, terms, mid, q + half * k1, k2)
            self.rates(c, terms, mid, q + half * k2, k3)
            self.rates(c, terms, end, q + h * k3, k4)
            q = q + sixth * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        return q


class BatchIntegrator:
    """:meth:`RobotPlant.advance` for many robots in one call, to the bit.

    Parameters
    ----------
    plants
        Robot ``i``'s plant is ``plants[i]``.
    min_batch
        A family of fewer robots than this, and in one call a family's group of one step count
        smaller than this, is left to the scalar code (default :data:`MIN_BATCH`).
    """

    def __init__(self, plants: Sequence[RobotPlant], min_batch: int | None = None) -> None:
        self.min_batch = min_batch = MIN_BATCH if min_batch is None else min_batch
        self.plants = list(plants)
        groups: dict[tuple, list[int]] = {}
        for robot, plant in enumerate(self.plants):
            key = signature(plant)
            if key is not None:
                groups.setdefault(key, []).append(robot)
        #: Per robot: (its family, its row there), or None (stepped alone).
        self.member: list[tuple[_Family, int] | None] = [None] * len(self.plants)
        for key, robots in groups.items():
            if len(robots) < min_batch or not agrees():  # (asked only of a fleet that would batch)
                continue
            family = _Family(key, [self.plants[r] for r in robots])
            for row, robot in enumerate(robots):
                self.member[robot] = (family, row)

    @property
    def batches(self) -> bool:
        """Whether any robot is in a family, so that :meth:`advance` may integrate anything."""
        return any(member is not None for member in self.member)

    def advance(self, items: Sequence[tuple[int, PlantState, float]]) -> dict[int, PlantState]:
        """Integrate each ``(robot, state, t_end)`` to ``t_end`` with its held input.

        Returns
        -------
        dict
            By robot, the state at ``t_end`` of each robot integrated here. A robot left out
            (stepped alone, with an empty or a non-finite interval, or whose result is not
            finite) is for :meth:`RobotPlant.advance`, which raises or returns what it would alone.

        Raises
        ------
        ValueError
            If a robot is listed twice.
        """
        batches: dict[tuple[_Family, int], list[tuple[int, int, PlantState, float]]] = {}
        member, plants = self.member, self.plants
        seen: set[int] = set()
        for robot, state, t_end in items:
            if robot in seen:
                raise ValueError(f"items: expected each robot once, got robot {robot} twice")
            seen.add(robot)
            span = t_end - state.t
            if member[robot] is None or not 0.0 < span < math.inf:  # nothing to do, or a time not finite
                continue
            family, row = member[robot]
            # integrate_zoh's count of steps, from the same floats.
            n = max(1, math.ceil(span / plants[robot]._step - 1e-9))
            batches.setdefault((family, n), []).append((row, robot, state, t_end))
        done: dict[int, PlantState] = {}
        with np.errstate(all="ignore"):  # a diverging robot's numbers: the scalar code judges them
            for (family, n), batch in batches.items():
                if len(batch) < self.min_batch:
                    continue
                batch.sort(key=itemgetter(0))
                columns = np.array([(*state.q, *state.u, state.t, end) for _, _, state, end in batch]).T
                t0 = columns[5]
                q = family.integrate(family.constants([row for row, _, _, _ in batch]), n,
                                     columns[0:3].copy(), columns[3:5], t0, columns[6] - t0)
                finite = np.isfinite(q).all(axis=0).tolist()
                for (_, robot, state, end), posture, ok in zip(batch, q.T.tolist(), finite, strict=True):
                    if ok:
                        done[robot] = PlantState(state.k, end, tuple(posture), state.u, state.held, state.estimator)
        return done
