"""Shipped network profiles: one TOML file per profile, in the form of a ``[network]`` section.

Each file's header says where its numbers come from. They are representative values from
published typical figures and physics, not measurements of any particular network.
"""

from __future__ import annotations

import tomllib
from importlib import resources

from ncs.config.network import NetworkConfig, network_from_dict
from ncs.core.errors import ConfigError


def list_profiles() -> list[str]:
    """The names of the shipped profiles, sorted."""
    return sorted(entry.name.removesuffix(".toml") for entry in resources.files(__name__).iterdir()
                  if entry.name.endswith(".toml"))


def load_profile(name: str) -> NetworkConfig:
    """The :class:`~config.network.NetworkConfig` of the shipped profile ``name``."""
    available = list_profiles()
    if name not in available:
        raise ConfigError(f"network.profile: expected one of {', '.join(available)}, got {name!r}")
    text = resources.files(__name__).joinpath(f"{name}.toml").read_text(encoding="utf-8")
    data = tomllib.loads(text)
    if "profile" in data:
        raise ConfigError(f"network profile {name}: a profile may not name another profile")
    try:
        resolved = network_from_dict(data, prefix=f"profile {name}: ")
    except ConfigError as exc:  # pragma: no cover - the shipped files are tested
        raise ConfigError(f"network profile {name}: {exc}") from exc
    return NetworkConfig(profile=name, uplink=resolved.uplink, downlink=resolved.downlink,
                         channels=resolved.channels)
