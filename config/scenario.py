"""The scenario configuration: the paper's defaults in one frozen, validated tree.

Every section is a frozen dataclass validated in ``__post_init__``. Derived values are
properties. The paper's design constraints ((19), ``k2 > v_M/π``, ``v_M > √χ``) are
checked by :func:`check_design_constraints`, which :class:`ScenarioConfig` calls unless
``allow_violations`` is set.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

from ncs.config.network import NetworkConfig
from ncs.core.errors import ConstraintViolation
from ncs.core.validation import require as _require

ReferenceKind = Literal["ellipse", "circle", "figure_eight", "line"]
TriggerKind = Literal["lambda", "time", "relative", "periodic"]
LawKind = Literal["cl_smc", "smc", "kanayama"]
EstimatorKind = Literal["levant", "backward"]

#: L = 2.75 is the Lipschitz constant implied by the paper's own c1 = 2.1, c3 = 1.1
#: (L·v_M = 1.1 with v_M = 0.4). Evaluating (47) over the paper's domain gives L ≈ 142,
#: which (19) would turn into c1 ≥ 57.9; see ../shared/paper/NOTES.md.
PAPER_LIPSCHITZ_L = 2.75


def _positive(name: str, value: float) -> None:
    _require(value > 0 and math.isfinite(value), f"{name}: expected a finite value > 0, got {value!r}")


def _non_negative(name: str, value: float) -> None:
    _require(value >= 0 and math.isfinite(value), f"{name}: expected a finite value >= 0, got {value!r}")


def _one_of(name: str, value: str, allowed: tuple[str, ...]) -> None:
    _require(value in allowed, f"{name}: expected one of {', '.join(allowed)}, got {value!r}")


@dataclass(frozen=True)
class ReferenceConfig:
    """Reference trajectory (Section V: ϖ = 0.5, l1 = 0.5, l2 = 0.8).

    ``rate`` is ϖ in rad/s; ``l1``, ``l2`` are the semi-axes (ellipse), the radius
    (circle: ``l1``), or the amplitudes (figure-eight). ``speed`` and ``heading`` define
    the straight line.
    """

    kind: ReferenceKind = "ellipse"
    rate: float = 0.5
    l1: float = 0.5
    l2: float = 0.8
    speed: float = 0.3
    heading: float = 0.0

    def __post_init__(self) -> None:
        _one_of("reference.kind", self.kind, ("ellipse", "circle", "figure_eight", "line"))
        for name in ("rate", "l1", "l2", "speed"):
            _positive(f"reference.{name}", getattr(self, name))
        _require(math.isfinite(self.heading), f"reference.heading: expected finite, got {self.heading!r}")


@dataclass(frozen=True)
class DisturbanceConfig:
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

    dv_scale: float = -0.2
    dv_bias: float = 0.02
    dv_amplitude: float = 0.05
    dw_scale: float = -0.15
    dw_bias: float = 0.0
    dw_amplitude: float = 0.1
    skid_gain: float = 0.8
    chi: float = 0.04
    n_tones: int = 3
    f_min: float = 0.05
    f_max: float = 0.5

    def __post_init__(self) -> None:
        for name in ("dv_amplitude", "dw_amplitude", "skid_gain"):
            _non_negative(f"disturbance.{name}", getattr(self, name))
        for name in ("dv_bias", "dw_bias"):
            _require(math.isfinite(getattr(self, name)), f"disturbance.{name}: expected finite")
        for name in ("dv_scale", "dw_scale"):
            value = getattr(self, name)
            _require(-1.0 < value < 1.0, f"disturbance.{name}: expected a value in (-1, 1), got {value!r}")
        _positive("disturbance.chi", self.chi)
        _require(self.n_tones >= 1, f"disturbance.n_tones: expected >= 1, got {self.n_tones!r}")
        _positive("disturbance.f_min", self.f_min)
        _require(self.f_max >= self.f_min,
                 f"disturbance.f_max: expected >= f_min ({self.f_min}), got {self.f_max!r}")

    @property
    def assumption1_holds(self) -> bool:
        """Whether |μ| stays within Assumption 1's bound by construction."""
        return self.skid_gain <= 1.0


@dataclass(frozen=True)
class PlantConfig:
    """Plant-side integration, actuators and sensor-side estimation.

    ``substeps`` fixed RK4 steps per sample under a zero-order hold on u. Actuator
    limits saturate |v| and |ω| when given. ``derivative_estimator`` produces ė̂ on the
    sensor side at every sample (see :mod:`plant.differentiator`).
    """

    substeps: int = 2
    v_limit: float | None = None
    w_limit: float | None = None
    initial_error: tuple[float, float, float] = (0.2, 0.2, 0.2 * math.pi)
    derivative_estimator: EstimatorKind = "backward"
    levant_lipschitz: float = 2.0

    def __post_init__(self) -> None:
        _require(self.substeps >= 1, f"plant.substeps: expected >= 1, got {self.substeps!r}")
        for name in ("v_limit", "w_limit"):
            value = getattr(self, name)
            if value is not None:
                _positive(f"plant.{name}", value)
        _require(len(self.initial_error) == 3,
                 f"plant.initial_error: expected 3 values, got {len(self.initial_error)}")
        _one_of("plant.derivative_estimator", self.derivative_estimator, ("levant", "backward"))
        _positive("plant.levant_lipschitz", self.levant_lipschitz)


@dataclass(frozen=True)
class SurfaceConfig:
    """Sliding surface (8): s1 = k1 x_e, s2 = k2 θ_e + v_r y_e / √(c + x_e² + y_e²)."""

    k1: float = 1.0
    k2: float = 1.0
    c: float = 0.1

    def __post_init__(self) -> None:
        for name in ("k1", "k2", "c"):
            _positive(f"surface.{name}", getattr(self, name))


@dataclass(frozen=True)
class TriggerConfig:
    """Event generator on the sensor side.

    ``lambda``: (18) with (24), transmit when λ > α. ``time``: every sample.
    ``relative``: transmit when ‖e − ĕ‖ > ``rel_sigma``‖e‖ + ``rel_eps0``.
    ``periodic``: transmit at every ``period``-th sample (k ≡ 0 mod ``period``), the
    time-triggered baseline at a longer period; ``period = 1`` is ``time``.
    """

    kind: TriggerKind = "lambda"
    c1: float = 2.1
    c2: float = 1.0
    c3: float = 1.1
    alpha: float = 0.15
    rel_sigma: float = 0.2
    rel_eps0: float = 0.02
    period: int = 1

    def __post_init__(self) -> None:
        _one_of("trigger.kind", self.kind, ("lambda", "time", "relative", "periodic"))
        _require(not isinstance(self.period, bool) and isinstance(self.period, int) and self.period >= 1,
                 f"trigger.period: expected an int >= 1 (samples), got {self.period!r}")
        for name in ("c1", "c2", "c3", "alpha"):
            _positive(f"trigger.{name}", getattr(self, name))
        _non_negative("trigger.rel_sigma", self.rel_sigma)
        _non_negative("trigger.rel_eps0", self.rel_eps0)


@dataclass(frozen=True)
class ControllerConfig:
    """Control law and adaptation (Section V defaults).

    ``law``: ``cl_smc`` is (17) with (20) and (26); ``smc`` is (17) with (15) and (26);
    ``kanayama`` is Kanayama et al. (1990). ``epsilon`` is the boundary-layer width of
    tanh(s/ε) replacing sgn(s) in (17). ``gamma1`` is the scalar of Γ1 = gamma1·I.
    """

    law: LawKind = "cl_smc"
    K: float = 2.5
    epsilon: float = 0.18
    gamma: float = 0.15
    gamma1: float = 0.8
    sigma: float = 0.01
    rbf_centres: tuple[float, ...] = (-2.0, -1.0, 0.0, 1.0, 2.0)
    rbf_variance: float = 1.0
    history_capacity: int = 10
    history_novelty: float = 0.02
    rank_tolerance: float = 1e-6
    initial_rho: float = 0.0
    kanayama_kx: float = 1.0
    kanayama_ky: float = 4.0
    kanayama_ktheta: float = 4.0

    def __post_init__(self) -> None:
        _one_of("controller.law", self.law, ("cl_smc", "smc", "kanayama"))
        for name in ("K", "epsilon", "gamma1", "rbf_variance", "kanayama_kx",
                     "kanayama_ky", "kanayama_ktheta"):
            _positive(f"controller.{name}", getattr(self, name))
        for name in ("gamma", "sigma", "history_novelty", "rank_tolerance", "initial_rho"):
            _non_negative(f"controller.{name}", getattr(self, name))
        _require(len(self.rbf_centres) >= 1, "controller.rbf_centres: expected at least one centre")
        _require(self.history_capacity >= len(self.rbf_centres),
                 f"controller.history_capacity: expected >= r = {len(self.rbf_centres)}, "
                 f"got {self.history_capacity!r}")

    @property
    def n_neurons(self) -> int:
        """r, the number of Gaussian basis functions."""
        return len(self.rbf_centres)


@dataclass(frozen=True)
class ScenarioConfig:
    """One closed-loop scenario: the paper's Section V unless overridden.

    ``network`` is the emulated network between plant and controller (ideal by default); see
    :mod:`config.network`.
    """

    dt: float = 0.01
    duration: float = 50.0
    reference: ReferenceConfig = field(default_factory=ReferenceConfig)
    disturbance: DisturbanceConfig = field(default_factory=DisturbanceConfig)
    plant: PlantConfig = field(default_factory=PlantConfig)
    surface: SurfaceConfig = field(default_factory=SurfaceConfig)
    trigger: TriggerConfig = field(default_factory=TriggerConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    network: NetworkConfig = field(default_factory=NetworkConfig)
    lipschitz_L: float = PAPER_LIPSCHITZ_L
    allow_violations: bool = False

    def __post_init__(self) -> None:
        _positive("dt", self.dt)
        _positive("duration", self.duration)
        steps = self.duration / self.dt
        _require(abs(steps - round(steps)) < 1e-9 * max(1.0, steps),
                 f"duration: expected a whole number of dt = {self.dt} steps, got {self.duration!r}")
        _positive("lipschitz_L", self.lipschitz_L)
        if not self.allow_violations:
            violations = check_design_constraints(self)
            if violations:
                raise ConstraintViolation(
                    "design constraints violated (set allow_violations = true to run anyway): "
                    + "; ".join(violations)
                )

    @property
    def n_steps(self) -> int:
        """Number of sample intervals, T/dt."""
        return round(self.duration / self.dt)

    @property
    def n_samples(self) -> int:
        """Number of samples counting both ends, T/dt + 1 (5001 for the paper)."""
        return self.n_steps + 1


def check_design_constraints(config: ScenarioConfig) -> list[str]:
    """List the violated design constraints of ``config`` (empty when all hold).

    Checks (19) with ``config.lipschitz_L`` (λ trigger only), k2 > v_M/π (Theorem 1),
    k2 > v_M (det B(e) ≠ 0, NOTES.md), v_M > √χ (Assumption 3) and Assumption 1
    (``skid_gain`` ≤ 1).
    """
    from ncs.plant.reference import make_reference

    reference = make_reference(config.reference)
    v_max = reference.v_max
    surface, trigger = config.surface, config.trigger
    L = config.lipschitz_L
    found: list[str] = []
    if trigger.kind == "lambda":
        bounds = {
            "c1": max(surface.k1 + L * v_max, 1.0),
            "c2": max(surface.k2, 1.0),
            "c3": max(L * v_max, 1.0),
        }
        for name, bound in bounds.items():
            value = getattr(trigger, name)
            # A relative slack absorbs the rounding of the paper's own c1 = 2.1 = 1 + 2.75·0.4.
            if value < bound * (1 - 1e-9):
                found.append(f"(19) expected trigger.{name} >= {bound:.4g} (L = {L:g}, "
                             f"v_M = {v_max:.4g}), got {value:g}")
    if surface.k2 <= v_max / math.pi:
        found.append(f"expected surface.k2 > v_M/π = {v_max / math.pi:.4g}, got {surface.k2:g}")
    if surface.k2 <= v_max:
        found.append(f"expected surface.k2 > v_M = {v_max:.4g} so that det B(e) ≠ 0, "
                     f"got {surface.k2:g}")
    sqrt_chi = math.sqrt(config.disturbance.chi)
    if v_max <= sqrt_chi:
        found.append(f"Assumption 3 expected v_M = {v_max:.4g} > √χ = {sqrt_chi:.4g}")
    if not config.disturbance.assumption1_holds:
        found.append(f"Assumption 1 expected disturbance.skid_gain <= 1, "
                     f"got {config.disturbance.skid_gain:g}")
    return found
