"""Seeded perturbations of the kinematics (3).

Matched ψ_m = [δv, δω] = [κ_v v, κ_ω ω] + multisines (a bias plus tones of seeded
frequency and phase): a scale error of the actuators plus smooth functions of time, so the
fixed-step integration stays deterministic.
The unmatched skid μ of ψ_u = [μ sin θ, −μ cos θ, 0] is shaped by Assumption 1:
μ = g·m(t)·(sin²θ_e + 0.1|x_e y_e|)·√(x_e² + χ) with |m| ≤ 1, so |μ| respects the bound
whenever g ≤ 1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Annotated

from pydantic import WithJsonSchema, model_validator

from ncs.core.seeding import DISTURBANCE, stream
from ncs.core.validation import ConfigModel, FieldError, Finite, NonNegative, Positive, PositiveCount, checked

#: A scale error κ in (−1, 1): the perturbed input keeps the commanded sign.
ScaleError = Annotated[float, checked(lambda v: -1.0 < v < 1.0, "a value in (-1, 1)"),
                       WithJsonSchema({"type": "number", "exclusiveMinimum": -1, "exclusiveMaximum": 1})]


class DisturbanceConfig(ConfigModel):
    """Seeded perturbations of (3).

    Matched: δv = ``dv_scale``·v + ``dv_bias`` + multisine(t) of peak ``dv_amplitude``,
    likewise δω. The scale terms model imperfect velocity tracking (wheel-radius and
    track-width errors, slip), a perturbation that depends on the operating point and so
    is what the RBFNN can learn; the multisine is the part that no static map can.
    Unmatched (skidding): μ = ``skid_gain``·m(t)·(sin²θ_e + 0.1|x_e y_e|)·√(x_e² + χ),
    with m(t) a unit-peak multisine, so |μ| obeys Assumption 1 whenever
    ``skid_gain`` ≤ 1. Tones have seeded frequencies in [``f_min``, ``f_max``] Hz and
    seeded phases; each channel draws from its own child of the run's SeedSequence.
    """

    section = "disturbance"

    dv_scale: ScaleError = -0.2
    dv_bias: Finite = 0.02
    dv_amplitude: NonNegative = 0.05
    dw_scale: ScaleError = -0.15
    dw_bias: Finite = 0.0
    dw_amplitude: NonNegative = 0.1
    skid_gain: NonNegative = 0.8
    chi: Positive = 0.04
    n_tones: PositiveCount = 3
    f_min: Positive = 0.05
    f_max: Positive = 0.5

    @model_validator(mode="after")
    def _band(self) -> DisturbanceConfig:
        if self.f_max < self.f_min:
            raise FieldError("f_max", f"expected ≥ f_min ({self.f_min}), got {self.f_max!r}")
        return self

    @property
    def assumption1_holds(self) -> bool:
        """Whether |μ| stays within Assumption 1's bound by construction."""
        return self.skid_gain <= 1.0

TWO_PI = 2.0 * math.pi

#: Tones of a multisine as (a_j, 2π f_j, φ_j).
Tones = tuple[tuple[float, float, float], ...]


@dataclass(frozen=True)
class Multisine:
    """b + Σ_j a_j sin(2π f_j t + φ_j); |value − b| ≤ Σ_j a_j."""

    bias: float
    amplitudes: tuple[float, ...]
    frequencies: tuple[float, ...]
    phases: tuple[float, ...]
    #: (a_j, 2π f_j, φ_j) per tone, derived. 2π f_j t evaluates as (2π f_j)·t, so 2π f_j
    #: is the very product the formula computes, here once instead of at every call.
    tones: Tones = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        tones = zip(self.amplitudes, self.frequencies, self.phases, strict=True)
        object.__setattr__(self, "tones", tuple((a, TWO_PI * f, p) for a, f, p in tones))

    def __call__(self, t: float) -> float:
        total = self.bias
        for a, angular, p in self.tones:
            total += a * math.sin(angular * t + p)
        return total

    @property
    def peak(self) -> float:
        """Upper bound of |value − bias|."""
        return sum(abs(a) for a in self.amplitudes)


def skid_bound(x_e: float, y_e: float, theta_e: float, chi: float) -> float:
    """Assumption 1's bound (sin²θ_e + 0.1|x_e y_e|)·√(x_e² + χ) on |μ|."""
    return (math.sin(theta_e) ** 2 + 0.1 * abs(x_e * y_e)) * math.sqrt(x_e * x_e + chi)


@dataclass(frozen=True)
class Disturbances:
    """One realisation of the perturbations: δv(t), δω(t) and the skid μ(t, e)."""

    dv: Multisine
    dw: Multisine
    dv_scale: float
    dw_scale: float
    skid_shape: Multisine
    skid_gain: float
    chi: float

    def matched(self, t: float, v: float, w: float) -> tuple[float, float]:
        """(δv, δω) at time ``t`` under the input (v, ω)."""
        return self.dv_scale * v + self.dv(t), self.dw_scale * w + self.dw(t)

    def skid(self, t: float, x_e: float, y_e: float, theta_e: float) -> float:
        """μ at time ``t`` and posture error e."""
        return self.skid_gain * self.skid_shape(t) * skid_bound(x_e, y_e, theta_e, self.chi)


def _tones(config: DisturbanceConfig, bias: float, peak: float, seed: int, channel: int, robot: int) -> Multisine:
    # Robot 0 keeps the single robot's streams; robot r >= 1 takes child r of them (SeedSequence.spawn).
    rng = stream(seed, DISTURBANCE, channel, robot) if robot else stream(seed, DISTURBANCE, channel)
    n = config.n_tones
    freqs = rng.uniform(config.f_min, config.f_max, size=n)
    phases = rng.uniform(0.0, TWO_PI, size=n)
    amps = [peak / n] * n
    return Multisine(bias, tuple(amps), tuple(float(f) for f in freqs), tuple(float(p) for p in phases))


def realise_disturbances(config: DisturbanceConfig, seed: int, robot: int = 0) -> Disturbances:
    """Draw the perturbations of robot ``robot`` for run seed ``seed``; each channel has its own stream.

    Channel c of robot 0 draws from ``SeedSequence(seed, spawn_key=(DISTURBANCE, c))``, as a
    single robot does; robot r ≥ 1 from the r-th child that this sequence's ``spawn`` gives
    (spawn key ``(DISTURBANCE, c, r)``). A robot's perturbations therefore depend on the seed and
    its number only, never on how many robots there are.
    """
    if robot < 0:
        raise ValueError(f"robot: expected a robot number ≥ 0, got {robot!r}")
    return Disturbances(
        dv=_tones(config, config.dv_bias, config.dv_amplitude, seed, 0, robot),
        dw=_tones(config, config.dw_bias, config.dw_amplitude, seed, 1, robot),
        dv_scale=config.dv_scale,
        dw_scale=config.dw_scale,
        skid_shape=_tones(config, 0.0, 1.0, seed, 2, robot),
        skid_gain=config.skid_gain,
        chi=config.chi,
    )


def no_disturbances() -> Disturbances:
    """The unperturbed plant (1)."""
    zero = Multisine(0.0, (), (), ())
    return Disturbances(zero, zero, 0.0, 0.0, zero, 0.0, 1.0)
