"""Reference trajectories of the virtual robot (4).

Every reference is a planar curve p(t) = (x_r, y_r) driven with positive speed. From p,
ṗ and p̈ follow θ_r = atan2(ẏ_r, ẋ_r), v_r = ‖ṗ‖, ω_r = (ẋÿ − ẏẍ)/v_r² and
v̇_r = (ẋẍ + ẏÿ)/v_r. For the ellipse these are exactly the singularity-free forms of
NOTES.md, without the 1/sin²(ϖt) of the paper's (33).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal, NamedTuple, Protocol

from ncs.core.errors import ConfigError
from ncs.core.validation import ConfigModel, Finite, Positive

ReferenceKind = Literal["ellipse", "circle", "figure_eight", "line"]


class ReferenceConfig(ConfigModel):
    """Reference trajectory (Section V: ϖ = 0.5, l1 = 0.5, l2 = 0.8).

    ``rate`` is ϖ in rad/s; ``l1``, ``l2`` are the semi-axes (ellipse), the radius
    (circle: ``l1``), or the amplitudes (figure-eight). ``speed`` and ``heading`` define
    the straight line.
    """

    section = "reference"

    kind: ReferenceKind = "ellipse"
    rate: Positive = 0.5
    l1: Positive = 0.5
    l2: Positive = 0.8
    speed: Positive = 0.3
    heading: Finite = 0.0


class ReferenceSample(NamedTuple):
    """The reference at one instant: posture q_r and inputs (v_r, ω_r) with v̇_r."""

    x: float
    y: float
    theta: float
    v: float
    omega: float
    v_dot: float


class ReferenceTrajectory(Protocol):
    """A reference trajectory: ``evaluate(t)``, its velocity bounds, and ``posture(t)``.

    ``posture(t)`` is q_r(t) = (x_r, y_r, θ_r) alone, bit for bit ``evaluate(t)[:3]``: the
    skid μ(e) needs it at every stage of the integration, and v_r, ω_r, v̇_r there would be
    wasted work.
    """

    def evaluate(self, t: float) -> ReferenceSample: ...

    def posture(self, t: float) -> tuple[float, float, float]: ...

    @property
    def v_max(self) -> float: ...

    @property
    def omega_max(self) -> float: ...


def _from_curve(x: float, y: float, dx: float, dy: float, ddx: float, ddy: float) -> ReferenceSample:
    speed_sq = dx * dx + dy * dy
    speed = math.sqrt(speed_sq)
    return ReferenceSample(
        x, y, math.atan2(dy, dx), speed, (dx * ddy - dy * ddx) / speed_sq, (dx * ddx + dy * ddy) / speed
    )


@dataclass(frozen=True)
class _Periodic:
    """A curve traced at the angular rate ϖ = ``rate`` with two lengths ``l1`` and ``l2``: the
    :class:`ReferenceConfig` keys of both periodic curves, with the paper's values as defaults."""

    rate: float = 0.5
    l1: float = 0.5
    l2: float = 0.8


class Ellipse(_Periodic):
    """x_r = l1 cos ϖt, y_r = l2 sin ϖt (the paper's (32)–(33), ϖ = ``rate``)."""

    def evaluate(self, t: float) -> ReferenceSample:
        w = self.rate
        c, s = math.cos(w * t), math.sin(w * t)
        return _from_curve(self.l1 * c, self.l2 * s, -self.l1 * w * s, self.l2 * w * c,
                           -self.l1 * w * w * c, -self.l2 * w * w * s)

    def posture(self, t: float) -> tuple[float, float, float]:
        # evaluate's x, y and atan2(dy, dx), operation for operation.
        w = self.rate
        c, s = math.cos(w * t), math.sin(w * t)
        return self.l1 * c, self.l2 * s, math.atan2(self.l2 * w * c, -self.l1 * w * s)

    @property
    def v_max(self) -> float:
        return self.rate * max(self.l1, self.l2)

    @property
    def omega_max(self) -> float:
        return self.rate * max(self.l1, self.l2) / min(self.l1, self.l2)


@dataclass(frozen=True)
class PlacedEllipse(Ellipse):
    """:class:`Placed` of an :class:`Ellipse`, written out (a fleet's robots evaluate it at every RK4 stage).

    The same numbers as ``Placed(Ellipse(rate, l1, l2), shift, dx, dy)``, operation for operation.
    """

    shift: float = 0.0
    dx: float = 0.0
    dy: float = 0.0

    def evaluate(self, t: float) -> ReferenceSample:
        w = self.rate
        angle = w * (t + self.shift)
        c, s = math.cos(angle), math.sin(angle)
        return _from_curve(self.l1 * c + self.dx, self.l2 * s + self.dy, -self.l1 * w * s, self.l2 * w * c,
                           -self.l1 * w * w * c, -self.l2 * w * w * s)

    def posture(self, t: float) -> tuple[float, float, float]:
        w = self.rate
        angle = w * (t + self.shift)
        c, s = math.cos(angle), math.sin(angle)
        return self.l1 * c + self.dx, self.l2 * s + self.dy, math.atan2(self.l2 * w * c, -self.l1 * w * s)


@dataclass(frozen=True)
class Circle:
    """x_r = R cos ϖt, y_r = R sin ϖt: constant v_r = ϖR and ω_r = ϖ."""

    rate: float = 0.5
    radius: float = 0.5
    #: The ellipse with equal semi-axes, built once rather than at every evaluation.
    _ellipse: Ellipse = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_ellipse", Ellipse(self.rate, self.radius, self.radius))

    def evaluate(self, t: float) -> ReferenceSample:
        return self._ellipse.evaluate(t)

    def posture(self, t: float) -> tuple[float, float, float]:
        return self._ellipse.posture(t)

    @property
    def v_max(self) -> float:
        return self.rate * self.radius

    @property
    def omega_max(self) -> float:
        return self.rate


class FigureEight(_Periodic):
    """x_r = l1 sin ϖt, y_r = l2 sin ϖt cos ϖt (a lemniscate of Gerono); v_r > 0 throughout."""

    def evaluate(self, t: float) -> ReferenceSample:
        w = self.rate
        s, c = math.sin(w * t), math.cos(w * t)
        s2, c2 = math.sin(2 * w * t), math.cos(2 * w * t)
        return _from_curve(self.l1 * s, 0.5 * self.l2 * s2, self.l1 * w * c, self.l2 * w * c2,
                           -self.l1 * w * w * s, -2 * self.l2 * w * w * s2)

    def posture(self, t: float) -> tuple[float, float, float]:
        w = self.rate
        s, c = math.sin(w * t), math.cos(w * t)
        s2, c2 = math.sin(2 * w * t), math.cos(2 * w * t)
        return self.l1 * s, 0.5 * self.l2 * s2, math.atan2(self.l2 * w * c2, self.l1 * w * c)

    @property
    def v_max(self) -> float:
        # ẋ² + ẏ² peaks at ϖt = 0 where both cosines are one.
        return self.rate * math.hypot(self.l1, self.l2)

    @property
    def omega_max(self) -> float:
        return max(abs(self.evaluate(i * 2 * math.pi / self.rate / 4000).omega) for i in range(4000))


@dataclass(frozen=True)
class StraightLine:
    """Constant speed along a fixed heading from the origin."""

    speed: float = 0.3
    heading: float = 0.0

    def evaluate(self, t: float) -> ReferenceSample:
        c, s = math.cos(self.heading), math.sin(self.heading)
        return ReferenceSample(self.speed * t * c, self.speed * t * s, self.heading, self.speed, 0.0, 0.0)

    def posture(self, t: float) -> tuple[float, float, float]:
        c, s = math.cos(self.heading), math.sin(self.heading)
        return self.speed * t * c, self.speed * t * s, self.heading

    @property
    def v_max(self) -> float:
        return self.speed

    @property
    def omega_max(self) -> float:
        return 0.0


@dataclass(frozen=True)
class Placed:
    """A reference moved in the plane and in time: p(t) = p_base(t + ``shift``) + (``dx``, ``dy``).

    Heading, speed, turn rate and acceleration are the base reference's at t + ``shift``: the
    tracking problem is the same, met at another point of the curve. A fleet places its robots'
    references so (:meth:`config.fleet.FleetConfig.placement`).
    """

    base: ReferenceTrajectory
    shift: float = 0.0
    dx: float = 0.0
    dy: float = 0.0

    def evaluate(self, t: float) -> ReferenceSample:
        x, y, theta, v, omega, v_dot = self.base.evaluate(t + self.shift)
        return ReferenceSample(x + self.dx, y + self.dy, theta, v, omega, v_dot)

    def posture(self, t: float) -> tuple[float, float, float]:
        x, y, theta = self.base.posture(t + self.shift)
        return x + self.dx, y + self.dy, theta

    @property
    def v_max(self) -> float:
        return self.base.v_max

    @property
    def omega_max(self) -> float:
        return self.base.omega_max


def place(reference: ReferenceTrajectory, shift: float, dx: float, dy: float) -> ReferenceTrajectory:
    """``reference`` moved ``shift`` s ahead in time and by (``dx``, ``dy``) m in the plane (:class:`Placed`)."""
    if type(reference) is Ellipse:
        return PlacedEllipse(reference.rate, reference.l1, reference.l2, shift, dx, dy)
    return Placed(reference, shift, dx, dy)


def make_reference(config: ReferenceConfig) -> ReferenceTrajectory:
    """Build the reference trajectory that ``config`` names."""
    if config.kind == "ellipse":
        return Ellipse(config.rate, config.l1, config.l2)
    if config.kind == "circle":
        return Circle(config.rate, config.l1)
    if config.kind == "figure_eight":
        return FigureEight(config.rate, config.l1, config.l2)
    if config.kind == "line":
        return StraightLine(config.speed, config.heading)
    raise ConfigError(f"reference.kind: expected ellipse, circle, figure_eight or line, got {config.kind!r}")
