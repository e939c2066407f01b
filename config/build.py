"""The models of a scenario, built from its configuration.

Each model takes only its own parameters (a section, or explicit values); what needs the whole
scenario to build is here: the plant with its sensor side, the control law, and the links.
"""

from __future__ import annotations

from collections.abc import Mapping

from ncs.config.scenario import ScenarioConfig
from ncs.controller.laws import ControlLaw, KanayamaController, NeuroAdaptiveSMC
from ncs.core.errors import ConfigError
from ncs.core.validation import show
from ncs.network.eventqueue import Link
from ncs.network.linkconfig import NetworkConfig
from ncs.network.links import DIRECTION_IDS, Channel, LinkEmulator, make_channels
from ncs.plant.differentiator import make_estimator
from ncs.plant.disturbances import realise_disturbances
from ncs.plant.kinematics import PlantParams
from ncs.plant.reference import make_reference, place
from ncs.plant.robot import RobotPlant
from ncs.plant.triggers import make_trigger


def make_plant(config: ScenarioConfig, seed: int, robot: int = 0) -> RobotPlant:
    """The perturbed robot of ``config`` with its reference, trigger and estimator, disturbances of ``seed``.

    ``robot`` is its number in the fleet: robot 0 is the single robot; robot i ≥ 1 drives the
    reference placed by :meth:`config.fleet.FleetConfig.placement` and draws its disturbances
    from its own streams. ``config`` is the robot's scenario (:meth:`ScenarioConfig.robot_scenario`).
    """
    trigger = config.trigger
    reference = make_reference(config.reference)
    if robot:
        shift, dx, dy = config.fleet.placement(robot, config.reference.rate)
        reference = place(reference, shift, dx, dy)
    params = PlantParams(reference, realise_disturbances(config.disturbance, seed, robot))
    return RobotPlant(config.dt, config.plant, (trigger.c1, trigger.c2, trigger.c3), params, make_trigger(trigger),
                      make_estimator(config.plant))


def make_law(config: ScenarioConfig) -> ControlLaw:
    """The control law that ``config.controller.law`` names (the SMC's dead zone is the trigger's α)."""
    p = config.controller
    if p.law in ("cl_smc", "smc"):
        return NeuroAdaptiveSMC(p, config.surface, config.trigger.alpha, concurrent=p.law == "cl_smc")
    if p.law == "kanayama":
        return KanayamaController(p.kanayama_kx, p.kanayama_ky, p.kanayama_ktheta)
    raise ConfigError(f"controller.law: expected cl_smc, smc or kanayama, got {show(p.law)}")


def make_links(network: NetworkConfig, seed: int, robot: int = 0,
               channels: Mapping[str, Channel] | None = None) -> dict[str, Link]:
    """``{"uplink": …, "downlink": …}`` emulators of robot ``robot``, link ids (robot, direction).

    ``channels`` (from :func:`network.links.make_channels`) must be the same mapping for every
    robot of a run so that their links really share the channel; by default they are made here.
    """
    if channels is None:
        channels = make_channels(network, seed)
    links: dict[str, Link] = {}
    for direction, config in network.links.items():
        channel = channels[config.channel] if config.channel else None
        links[direction] = LinkEmulator(config, seed, (robot, DIRECTION_IDS[direction]), channel)
    return links
