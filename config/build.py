"""Models built from a scenario (placeholder until the typed-config rewrite lands)."""

from __future__ import annotations

from ncs.controller.laws import make_law
from ncs.network.links import make_links
from ncs.plant.robot import RobotPlant


def make_plant(config, seed: int) -> RobotPlant:
    return RobotPlant.from_config(config, seed)


__all__ = ["make_law", "make_links", "make_plant"]
