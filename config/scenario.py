"""The scenario configuration: the paper's defaults in one frozen, validated tree.

:class:`ScenarioConfig` composes the sections, each of them the parameter type of the model it
parametrises and defined next to it (:class:`~plant.triggers.TriggerConfig` in
:mod:`plant.triggers`, :class:`~network.linkconfig.NetworkConfig` in :mod:`network.linkconfig`,
…). Every section is a pydantic model (:class:`core.validation.ConfigModel`): frozen, strict,
refusing unknown keys, with one-line errors naming the dotted key. pydantic rather than
hand-written checks: one declared model gives the parsing of nested TOML data, strict types, the
locations of errors and a JSON Schema, where the dataclasses needed a type checker of their own
(``_coerce``) and a parser table per section.

Derived values are properties. The paper's design constraints ((19), ``k2 > v_M/π``,
``k2 > v_M``, ``v_M > √χ``, Assumption 1) are checked by :func:`check_design_constraints`,
which :class:`ScenarioConfig` runs as a validator unless ``allow_violations`` is set.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from pydantic import Field, ValidationError, field_validator, model_validator

from ncs.config.fleet import FleetConfig
from ncs.config.network import resolve_network, robot_network
from ncs.controller.laws import ControllerConfig
from ncs.controller.sliding import SurfaceConfig
from ncs.core.errors import ConfigError, ConstraintViolation
from ncs.core.validation import ConfigModel, FieldError, Positive, config_error
from ncs.network.linkconfig import NetworkConfig
from ncs.plant.disturbances import DisturbanceConfig
from ncs.plant.plantconfig import PlantConfig
from ncs.plant.reference import ReferenceConfig, make_reference
from ncs.plant.triggers import TriggerConfig

__all__ = ["PAPER_LIPSCHITZ_L", "ControllerConfig", "DisturbanceConfig", "FleetConfig", "NetworkConfig",
           "PlantConfig", "ReferenceConfig", "ScenarioConfig", "SurfaceConfig", "TriggerConfig",
           "check_design_constraints"]

#: L = 2.75 is the Lipschitz constant implied by the paper's own c1 = 2.1, c3 = 1.1
#: (L·v_M = 1.1 with v_M = 0.4). Evaluating (47) over the paper's domain gives L ≈ 142,
#: which (19) would turn into c1 ≥ 57.9; see ../shared/paper/NOTES.md.
PAPER_LIPSCHITZ_L = 2.75


#: The most sample intervals a scenario may have (memory bounds a run far below: :mod:`loop.limits`).
MAX_STEPS = 10**12


class ScenarioConfig(ConfigModel):
    """One closed-loop scenario: the paper's Section V unless overridden.

    ``network`` is the emulated network between plant and controller (ideal by default). Given
    as plain data (a TOML ``[network]`` section) it is resolved first, profile and keys shared by
    both directions included: see :mod:`config.network`. ``fleet`` says how many robots run this
    loop together over that network (one by default) and what each changes
    (:mod:`config.fleet`); :meth:`robot_scenario` is the scenario of one of them.
    """

    dt: Positive = 0.01
    duration: Positive = 50.0
    reference: ReferenceConfig = Field(default_factory=ReferenceConfig)
    disturbance: DisturbanceConfig = Field(default_factory=DisturbanceConfig)
    plant: PlantConfig = Field(default_factory=PlantConfig)
    surface: SurfaceConfig = Field(default_factory=SurfaceConfig)
    trigger: TriggerConfig = Field(default_factory=TriggerConfig)
    controller: ControllerConfig = Field(default_factory=ControllerConfig)
    network: NetworkConfig = Field(default_factory=NetworkConfig)
    fleet: FleetConfig = Field(default_factory=FleetConfig)
    lipschitz_L: Positive = PAPER_LIPSCHITZ_L
    allow_violations: bool = False

    @field_validator("network", mode="before")
    @classmethod
    def _resolve_network(cls, value: Any) -> Any:
        return resolve_network(value) if isinstance(value, Mapping) else value

    @model_validator(mode="after")
    def _whole_steps_and_design_constraints(self) -> ScenarioConfig:
        steps = self.duration / self.dt
        if not steps <= MAX_STEPS:  # (inf and NaN too, which round() cannot take)
            raise FieldError("duration", f"expected at most {MAX_STEPS:.0e} steps of dt = {self.dt} s, "
                                         f"got {self.duration!r}")
        if round(steps) < 1:  # a whole number of no steps: one sample, and nothing to run
            raise FieldError("duration", f"expected at least one step of dt = {self.dt} s, got {self.duration!r}")
        if abs(steps - round(steps)) >= 1e-9 * max(1.0, steps):
            raise FieldError("duration", f"expected a whole number of dt = {self.dt} steps, got {self.duration!r}")
        if not self.allow_violations:
            violations = check_design_constraints(self)
            if violations:
                raise ConstraintViolation(
                    "design constraints violated (set allow_violations = true to run anyway): "
                    + "; ".join(violations)
                )
        return self

    @model_validator(mode="after")
    def _robot_overrides(self) -> ScenarioConfig:
        for name in self.fleet.robot:
            self.robot_scenario(int(name[1:]))  # its errors name fleet.robot.rN.…
        return self

    def robot_scenario(self, robot: int) -> ScenarioConfig:
        """The scenario robot ``robot`` of the fleet runs: this one with ``[fleet.robot.r{robot}]`` applied.

        The result keeps the fleet's size and placement but no overrides; without an override
        it is this very object. Errors name ``fleet.robot.rN.…``.
        """
        if not 0 <= robot < self.fleet.robots:
            raise ConfigError(f"robot: expected a robot of the fleet, 0 … {self.fleet.robots - 1}, got {robot!r}")
        override = self.fleet.override(robot)
        if override is None:
            return self
        prefix = f"fleet.robot.r{robot}"
        data: dict[str, Any] = {name: getattr(self, name) for name in type(self).model_fields}
        data["fleet"] = self.fleet.replace(robot={})
        for section, table in override.sections().items():
            data[section] = {**getattr(self, section).model_dump(), **table}
        if override.network is not None:
            try:
                data["network"] = robot_network(self.network, override.network)
            except FieldError as exc:
                raise exc.under(f"{prefix}.network") from exc
        try:
            return ScenarioConfig(**data)
        except ValidationError as exc:  # inside the fleet's own validation
            raise config_error(exc, prefix) from exc
        except ConfigError as exc:  # built on its own
            raise (exc.under(prefix) if isinstance(exc, FieldError) else type(exc)(f"{prefix}: {exc}")) from exc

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

    Checks (19) with ``config.lipschitz_L`` (the λ trigger, ``event``, only), k2 > v_M/π (Theorem 1),
    k2 > v_M (det B(e) ≠ 0, NOTES.md), v_M > √χ (Assumption 3) and Assumption 1
    (``skid_gain`` ≤ 1).
    """
    reference = make_reference(config.reference)
    v_max = reference.v_max
    surface, trigger = config.surface, config.trigger
    L = config.lipschitz_L
    found: list[str] = []
    if trigger.kind == "event":
        bounds = {
            "c1": max(surface.k1 + L * v_max, 1.0),
            "c2": max(surface.k2, 1.0),
            "c3": max(L * v_max, 1.0),
        }
        for name, bound in bounds.items():
            value = getattr(trigger, name)
            # A relative slack absorbs the rounding of the paper's own c1 = 2.1 = 1 + 2.75·0.4.
            if value < bound * (1 - 1e-9):
                found.append(f"(19) expected trigger.{name} ≥ {bound:.4g} (L = {L:g}, "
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
        found.append(f"Assumption 1 expected disturbance.skid_gain ≤ 1, "
                     f"got {config.disturbance.skid_gain:g}")
    return found
