"""Load a :class:`~config.scenario.ScenarioConfig` from TOML and ``key=value`` overrides.

Unknown keys and wrong types are refused with a :class:`~core.errors.ConfigError`
naming the dotted key. The resolved configuration can be written back as TOML, so that a
run directory records exactly what ran.

The ``[network]`` section has its own reading (profiles, keys shared by both directions, unit
strings such as ``"20ms"``): see :func:`config.network.network_from_dict` and
:func:`config.network.apply_network_override`. It is written back fully resolved, every
link value explicit, so a run directory's config.toml does not depend on what a profile says.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, get_args, get_origin, get_type_hints

from ncs.config.network import NetworkConfig, apply_network_override, network_from_dict
from ncs.config.scenario import ScenarioConfig
from ncs.core.errors import ConfigError


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", None) or str(tp).replace("typing.", "")


def _coerce(key: str, value: Any, tp: Any) -> Any:
    """Check ``value`` against the annotation ``tp``; return it in the field's form."""
    if tp is NetworkConfig:
        return network_from_dict(value, prefix=f"{key}.")
    origin = get_origin(tp)
    if origin is typing.Literal:
        allowed = get_args(tp)
        if value not in allowed:
            raise ConfigError(f"{key}: expected one of {', '.join(map(str, allowed))}, got {value!r}")
        return value
    if origin in (typing.Union, types.UnionType):
        options = get_args(tp)
        if value is None and type(None) in options:
            return None
        errors = []
        for option in options:
            if option is type(None):
                continue
            try:
                return _coerce(key, value, option)
            except ConfigError as exc:
                errors.append(str(exc))
        raise ConfigError(errors[0] if errors else f"{key}: unexpected value {value!r}")
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{key}: expected an array, got {type(value).__name__} {value!r}")
        args = get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(f"{key}[{i}]", item, args[0]) for i, item in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{key}: expected {len(args)} values, got {len(value)}")
        return tuple(_coerce(f"{key}[{i}]", item, arg) for i, (item, arg) in enumerate(zip(value, args, strict=True)))
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, Mapping):
            raise ConfigError(f"{key}: expected a table, got {type(value).__name__} {value!r}")
        return build_dataclass(tp, value, prefix=f"{key}.")
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key}: expected bool, got {type(value).__name__} {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key}: expected int, got {type(value).__name__} {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{key}: expected float, got {type(value).__name__} {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key}: expected str, got {type(value).__name__} {value!r}")
        return value
    raise ConfigError(f"{key}: unsupported field type {_type_name(tp)}")


def build_dataclass(cls: type, data: Mapping[str, Any], prefix: str = "") -> Any:
    """Build the frozen dataclass ``cls`` from a nested mapping, refusing unknown keys."""
    hints = get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(f"unknown key {prefix}{unknown[0]}: expected one of {', '.join(sorted(names))}")
    kwargs = {name: _coerce(f"{prefix}{name}", value, hints[name]) for name, value in data.items()}
    try:
        return cls(**kwargs)
    except ConfigError:
        raise
    except TypeError as exc:  # pragma: no cover - guarded by the checks above
        raise ConfigError(f"{prefix or cls.__name__}: {exc}") from exc


def _plain(value: Any) -> Any:
    if dataclasses.is_dataclass(value):
        return config_to_dict(value)
    if isinstance(value, tuple | list):
        return [_plain(item) for item in value]
    return value


def config_to_dict(config: Any) -> dict[str, Any]:
    """The nested plain-data form of a config dataclass (tuples become lists, nested ones too)."""
    return {f.name: _plain(getattr(config, f.name)) for f in dataclasses.fields(config)}


def parse_override(text: str) -> tuple[str, Any]:
    """Parse ``section.key=value``; the value is read as a TOML value, else as a string."""
    if "=" not in text:
        raise ConfigError(f"override: expected key=value, got {text!r}")
    key, raw = (part.strip() for part in text.split("=", 1))
    if not key:
        raise ConfigError(f"override: expected a key before '=', got {text!r}")
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return key, value


def apply_overrides(data: dict[str, Any], overrides: Iterable[str]) -> dict[str, Any]:
    """Return a copy of nested ``data`` with each ``a.b=value`` override set."""
    merged = _deep_copy(data)
    for text in overrides:
        key, value = parse_override(text)
        node = merged
        parts = key.split(".")
        if parts[0] == "network" and len(parts) > 1:
            section = merged.setdefault("network", {})
            if not isinstance(section, dict):
                raise ConfigError(f"override {key}: network is not a table")
            apply_network_override(section, parts[1:], value)
            continue
        for part in parts[:-1]:
            child = node.setdefault(part, {})
            if not isinstance(child, dict):
                raise ConfigError(f"override {key}: {part} is not a table")
            node = child
        node[parts[-1]] = value
    return merged


def _deep_copy(data: Mapping[str, Any]) -> dict[str, Any]:
    return {k: _deep_copy(v) if isinstance(v, Mapping) else v for k, v in data.items()}


def load_config(path: str | Path | None = None, overrides: Iterable[str] = ()) -> ScenarioConfig:
    """Load a scenario from an optional TOML file, then apply ``key=value`` overrides.

    Keys absent from the file keep the paper's defaults.
    """
    data: dict[str, Any] = {}
    if path is not None:
        try:
            data = tomllib.loads(Path(path).read_text())
        except FileNotFoundError as exc:
            raise ConfigError(f"config file: expected an existing file, got {str(path)!r}") from exc
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"config file {path}: invalid TOML: {exc}") from exc
    return build_dataclass(ScenarioConfig, apply_overrides(data, overrides))


def config_from_dict(data: Mapping[str, Any]) -> ScenarioConfig:
    """Build a scenario from its nested plain-data form (as :func:`config_to_dict` gives)."""
    return build_dataclass(ScenarioConfig, data)


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ConfigError(f"cannot write non-finite {value!r} to TOML")
        return repr(value)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise ConfigError(f"cannot write {type(value).__name__} to TOML")


def _is_table_array(value: Any) -> bool:
    return isinstance(value, list | tuple) and bool(value) and all(isinstance(v, Mapping) for v in value)


def dumps_toml(data: Mapping[str, Any], _prefix: str = "") -> str:
    """Write nested plain data as TOML; ``None`` values are omitted (they are defaults).

    A non-empty list of tables becomes an array of tables (``[[name]]``).
    """
    scalars = [f"{k} = {_toml_value(v)}" for k, v in data.items()
               if v is not None and not isinstance(v, Mapping) and not _is_table_array(v)]
    lines = list(scalars)
    for k, v in data.items():
        name = f"{_prefix}{k}"
        if isinstance(v, Mapping):
            tables = [(f"[{name}]", v)]
        elif _is_table_array(v):
            tables = [(f"[[{name}]]", t) for t in v]
        else:
            continue
        for header, table in tables:
            lines.append("")
            lines.append(header)
            lines.extend(dumps_toml(table, _prefix=f"{name}.").splitlines())
    return "\n".join(lines).strip() + "\n"
