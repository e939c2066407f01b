"""The ``[fleet]`` section: how many robots share the network, where they drive, what each changes.

A fleet is N robots, each with its own closed loop (plant, controller, uplink, downlink), run
together over one network so that links naming the same channel share it (:mod:`loop.fleet`).
By default every robot runs the scenario's loop on its own copy of the reference, placed so
that no two robots coincide (:meth:`FleetConfig.placement`), from the scenario's initial
error with respect to that copy; its disturbances and link fates come from streams keyed by
its number (:func:`plant.disturbances.realise_disturbances`, the link ids (robot, direction)),
so robot i's random numbers do not depend on N.

``[fleet.robot.rN]`` changes what robot N runs: ``trigger = "time"`` and ``law = "smc"`` are
shorthands for ``trigger.kind`` and ``controller.law``; tables ``trigger``, ``controller``,
``plant``, ``reference``, ``disturbance`` and ``surface`` override keys of those sections, and a
``network`` table overrides link keys (for both directions, or under ``uplink``/``downlink``;
the channels are the fleet's, so ``channels`` and ``profile`` are refused there)::

    [fleet]
    robots = 5

    [fleet.robot.r3]
    trigger = "time"

    [fleet.robot.r4.network]
    channel = ""          # robot 4 stays off the shared channel
"""

from __future__ import annotations

import math
import re
from typing import Annotated, Any

from pydantic import BeforeValidator, Field, model_validator

from ncs.core.errors import ConfigError
from ncs.core.validation import ConfigModel, FieldError, PositiveCount, finite_within, show

#: The farthest apart two neighbouring robots' references may be, m (a fleet's grid stays finite).
MAX_SPACING_M = 1.0e6
Spacing = finite_within(0.0, MAX_SPACING_M, f"a distance in [0, {MAX_SPACING_M:g}] m")
#: A phase step beyond a whole turn is one within it (mod 2π); a huge one made robot·step overflow.
PhaseStep = finite_within(-2.0 * math.pi, 2.0 * math.pi, "an angle in [-2π, 2π] rad")

#: The most robots a fleet may have: each is a loop with its own keys, links and trace, and a
#: distributed fleet's workers take their robots' numbers on their command lines.
MAX_ROBOTS = 1000

#: The golden angle π(3 − √5) ≈ 2.39996 rad: successive robots' phases never line up.
GOLDEN_ANGLE = math.pi * (3.0 - math.sqrt(5.0))
#: The sections a robot may override with a table.
ROBOT_SECTIONS: tuple[str, ...] = ("trigger", "controller", "plant", "reference", "disturbance", "surface")
_ROBOT_KEY = re.compile(r"^r(0|[1-9][0-9]*)$")

#: A table of keys of one section, validated when the robot's scenario is built.
Table = dict[str, Any]


def _kind_or_table(value: Any) -> Any:
    """A trigger kind or a table of trigger keys (else pydantic names its union's members: ``trigger.str``)."""
    if value is not None and not isinstance(value, str | dict):
        raise ConfigError(f"expected a trigger kind such as \"time\" or a table of trigger keys, got {show(value)}")
    return value


KindOrTable = Annotated[str | Table | None, BeforeValidator(_kind_or_table)]


class RobotOverride(ConfigModel):
    """``[fleet.robot.rN]``: what robot N changes of the scenario (nothing by default).

    ``trigger`` is a trigger kind (``"time"``) or a table of ``trigger`` keys; ``law`` is
    ``controller.law``; the other fields are tables of keys of their sections, ``network`` one of
    link keys. Values are checked when the robot's scenario is built, as the scenario's own.
    """

    trigger: KindOrTable = None
    law: str | None = None
    controller: Table | None = None
    plant: Table | None = None
    reference: Table | None = None
    disturbance: Table | None = None
    surface: Table | None = None
    network: Table | None = None

    def sections(self) -> dict[str, Table]:
        """The section tables this override sets (the shorthands included), by section name."""
        out: dict[str, Table] = {}
        for name in ROBOT_SECTIONS:
            table = getattr(self, name)
            if isinstance(table, str):  # trigger = "time"
                table = {"kind": table}
            if table is not None:
                out[name] = dict(table)
        if self.law is not None:
            out["controller"] = {**out.get("controller", {}), "law": self.law}
        return out


class FleetConfig(ConfigModel):
    """The fleet: ``robots`` robots, their placement, and per-robot overrides.

    Parameters
    ----------
    robots : int
        Number of robots, ≥ 1. One robot is the single-robot scenario, bit for bit.
    spacing : float
        Distance between neighbouring robots' references, m (a grid of ``columns`` per row).
    columns : int
        Robots per row of the grid.
    phase_step : float
        Phase of ϖt by which each robot's reference is ahead of the previous one's, rad (default
        the golden angle, so that no two phases coincide for any N).
    robot : dict of str to RobotOverride
        ``[fleet.robot.rN]`` tables, keyed ``r0`` … ``r{robots − 1}``.
    """

    section = "fleet"

    robots: PositiveCount = 1
    spacing: Spacing = 2.0
    columns: PositiveCount = 10
    phase_step: PhaseStep = GOLDEN_ANGLE
    robot: dict[str, RobotOverride] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _robots_of_the_fleet(self) -> FleetConfig:
        if self.robots > MAX_ROBOTS:
            raise FieldError("robots", f"expected at most {MAX_ROBOTS} robots, got {self.robots}")
        for name in self.robot:
            match = _ROBOT_KEY.match(name)
            if match is None or int(match.group(1)) >= self.robots:
                raise FieldError(f"robot.{name}", f"expected a robot of the fleet, r0 … r{self.robots - 1}, "
                                                  f"got {show(name)}")
        return self

    def override(self, robot: int) -> RobotOverride | None:
        """What ``[fleet.robot.r{robot}]`` says, or None."""
        return self.robot.get(f"r{robot}")

    def placement(self, robot: int, rate: float) -> tuple[float, float, float]:
        """(time shift s, dx m, dy m) of robot ``robot``'s reference; robot 0's is (0, 0, 0).

        Robot i drives the reference ``phase_step``·i ahead in phase (mod 2π), so
        (``phase_step``·i mod 2π)/ϖ s ahead in time, moved to the i-th point of a grid of
        ``columns`` per row, ``spacing`` apart.
        """
        if robot < 0:
            raise FieldError("robot", f"expected a robot number ≥ 0, got {robot!r}")
        if robot == 0:
            return 0.0, 0.0, 0.0
        row, column = divmod(robot, self.columns)
        phase = math.fmod(robot * self.phase_step, 2.0 * math.pi)
        return phase / rate, column * self.spacing, row * self.spacing
