"""The ``[network]`` section of a scenario, resolved into a :class:`~network.linkconfig.NetworkConfig`.

The section is read in this order:

1. ``profile = "NAME"`` starts from a shipped profile (:mod:`config.profiles`);
2. link keys directly under ``[network]`` apply to both directions;
3. ``[network.uplink]`` / ``[network.downlink]`` override one direction;
4. ``[[network.channels]]``, when given, replace the profile's channels.

:func:`resolve_network` does this on plain data, so that every value is still parsed only
once, by the field types of the models, when the whole scenario is validated.
:func:`apply_network_override` gives ``--set network.…`` its meaning (see there).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from ncs.config.profiles import profile_data
from ncs.core.validation import FieldError, show, unknown_key
from ncs.network.linkconfig import DIRECTIONS, LinkConfig, NetworkConfig

#: The keys of one link, which may also stand directly under ``[network]`` for both directions.
LINK_KEYS: tuple[str, ...] = tuple(LinkConfig.model_fields)
NETWORK_KEYS: tuple[str, ...] = tuple(NetworkConfig.model_fields)


def _overlay(data: Mapping[str, Any], base: Mapping[str, Any]) -> dict[str, Any]:
    """``base`` (a resolved section) with the shared keys, directions and channels of ``data`` on top."""
    for key in data:
        if key not in NETWORK_KEYS and key not in LINK_KEYS:
            raise FieldError(str(key), unknown_key(str(key), (*NETWORK_KEYS, *LINK_KEYS)))
    shared = {key: value for key, value in data.items() if key in LINK_KEYS}
    out: dict[str, Any] = {}
    for direction in DIRECTIONS:
        table = data.get(direction, {})
        if not isinstance(table, Mapping):
            raise FieldError(direction, f"expected a table, got {show(table)}")
        out[direction] = {**base.get(direction, {}), **shared, **table}
    if "channels" in data:
        out["channels"] = data["channels"]
    elif "channels" in base:
        out["channels"] = base["channels"]
    return out


def resolve_network(data: Any) -> dict[str, Any]:
    """The resolved plain form of a ``[network]`` section: ``profile``, both directions, ``channels``.

    Values are left as written (``"20ms"`` stays a string): validating the result as a
    :class:`NetworkConfig` parses them. Errors are :class:`~core.validation.FieldError` with
    keys relative to the section.
    """
    if not isinstance(data, Mapping):
        raise FieldError("", f"expected a table, got {show(data)}")
    profile = data.get("profile", "")
    if not isinstance(profile, str):
        raise FieldError("profile", f"expected a profile name, got {show(profile)}")
    base = _overlay(profile_data(profile), {}) if profile else {}
    return {"profile": profile, **_overlay(data, base)}


def network_from_dict(data: Any) -> NetworkConfig:
    """The :class:`NetworkConfig` of a plain ``[network]`` section (errors name ``network.…``)."""
    try:
        resolved = resolve_network(data)
    except FieldError as exc:
        raise exc.under(NetworkConfig.section) from exc
    return NetworkConfig.model_validate(resolved)  # its errors name network.… themselves


def load_profile(name: str) -> NetworkConfig:
    """The :class:`NetworkConfig` of the shipped profile ``name``."""
    return network_from_dict({"profile": name})


def apply_network_override(section: dict[str, Any], path: Sequence[str], value: Any) -> None:
    """Set ``--set network.<path>=value`` in the plain ``[network]`` section, in place.

    ``profile`` starts the section afresh from that profile (so that it also works on a resolved
    config.toml, where every link value is explicit); a bare link key sets it in both directions,
    so that it beats the file's per-direction values; anything else is set where it names.
    """
    if list(path) == ["profile"]:
        section.clear()
        section["profile"] = value
        return
    if len(path) == 1 and path[0] in LINK_KEYS:
        for direction in DIRECTIONS:
            table = section.setdefault(direction, {})
            if not isinstance(table, dict):
                raise FieldError(f"network.{direction}", f"expected a table, got {show(table)}")
            table[path[0]] = value
        return
    node = section
    for part in path[:-1]:
        child = node.setdefault(part, {})
        if not isinstance(child, dict):
            raise FieldError(f"network.{'.'.join(path)}", f"{part} is not a table")
        node = child
    node[path[-1]] = value


def robot_network(network: NetworkConfig, data: Any) -> dict[str, Any]:
    """The plain ``[network]`` data of one robot of a fleet: ``network`` with link keys of ``data`` on top.

    ``data`` is a ``[fleet.robot.rN.network]`` table: link keys for both directions, and
    ``uplink``/``downlink`` tables. The channels stay the fleet's (they are shared), so
    ``channels`` and ``profile`` are refused. Values are left as written, for the scenario's
    validation to parse.
    """
    if not isinstance(data, Mapping):
        raise FieldError("", f"expected a table, got {show(data)}")
    for key in ("profile", "channels"):
        if key in data:
            raise FieldError(key, f"expected no {key} in one robot's network (the fleet's channels are shared), "
                                  f"got {show(data[key])}")
    base = {direction: getattr(network, direction).model_dump() for direction in DIRECTIONS}
    return {"profile": network.profile, **_overlay(data, base),
            "channels": [channel.model_dump() for channel in network.channels]}

