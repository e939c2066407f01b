"""Load a :class:`~config.scenario.ScenarioConfig` from TOML and overrides; write it back as TOML.

An override is ``"section.key=value"`` text (``--set``; the value is read as a TOML value, else
as a string) or a ``(dotted key, value)`` pair, which is how command-line flags and sweep axes
give their values: typed, never turned back into text. Overrides edit the plain nested data
before it is validated, so every value is parsed once, by the field types of the models (see
:mod:`core.units` for ``"20ms"``, ``"2%"``, ``"64kbit"``, ``"1500b"``). Unknown keys and wrong
types are refused with a one-line :class:`~core.errors.ConfigError` naming the dotted key.

The ``[network]`` section has its own reading (profiles, keys shared by both directions): see
:mod:`config.network`. It is written back fully resolved, every link value explicit, so a run
directory's config.toml does not depend on what a profile says.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, TypeAdapter, ValidationError

from ncs.config.network import apply_network_override
from ncs.config.profiles import list_profiles
from ncs.config.scenario import ScenarioConfig
from ncs.core.errors import ConfigError
from ncs.core.validation import ConfigModel, config_error
from ncs.plant.triggers import canonical_trigger_kind

#: ``"section.key=value"`` text, or a typed ``(dotted key, value)`` pair.
Override = str | tuple[str, Any]


class _Overflowed:
    """A TOML float too large for a double (``1e400``), kept as written: tomllib would read it as inf."""

    def __init__(self, text: str) -> None:
        self.text = text


def _toml_float(text: str) -> float | _Overflowed:
    value = float(text)
    return _Overflowed(text) if math.isinf(value) and "inf" not in text.lower() else value


def _first_overflow(data: Any, where: str = "") -> tuple[str, str] | None:
    """(dotted key, text) of the first float in ``data`` that overflowed, if any."""
    items = data.items() if isinstance(data, dict) else enumerate(data) if isinstance(data, list) else ()
    for key, value in items:
        at = f"{where}[{key}]" if isinstance(key, int) else f"{where}.{key}" if where else str(key)
        if isinstance(value, _Overflowed):
            return at, value.text
        found = _first_overflow(value, at)
        if found is not None:
            return found
    return None


def parse_value(raw: str, name: str | None = None) -> Any:
    """``raw`` read as a TOML value (``0.5``, ``true``, ``[1, 2]``, ``"x"``), else as the string itself.

    With ``name`` (what the value is for), a number too large for a double anywhere in it (``1e400``,
    ``[0, 1e400]``), which TOML reads as inf, is refused as written; without, it is inf.
    """
    try:
        value = tomllib.loads(f"v = {raw}", parse_float=_toml_float)["v"]
    except tomllib.TOMLDecodeError:
        return raw
    overflow = _first_overflow({name or "": value})  # its place named from ``name``: dt, plant.x[0], a.b.c
    if overflow is None:
        return value
    if name is not None:
        raise ConfigError(f"{overflow[0]}: expected a number within ±1.8e308, got {overflow[1]}")
    return tomllib.loads(f"v = {raw}")["v"]


def parse_override(text: str) -> tuple[str, Any]:
    """Parse ``section.key=value``; the value is read as a TOML value, else as a string."""
    if "=" not in text:
        raise ConfigError(f"--set: expected key=value, got {text!r}")
    key, raw = (part.strip() for part in text.split("=", 1))
    if not key:
        raise ConfigError(f"--set: expected a key before '=', got {text!r}")
    # TOML reads 1e400 as inf: parse_value names what was typed, where the scenario's checks would say inf.
    return key, parse_value(raw, key)


def scenario_overrides(trigger: str | None = None, law: str | None = None, duration: float | None = None,
                       allow_violations: bool = False) -> list[tuple[str, Any]]:
    """The overrides that the convenience options stand for (``--trigger``, ``--law``, …), typed.

    ``trigger`` may be any name of a trigger kind (``lambda`` is ``event``).
    """
    out: list[tuple[str, Any]] = []
    if trigger is not None:
        out.append(("trigger.kind", canonical_trigger_kind(trigger)))
    if law is not None:
        out.append(("controller.law", law))
    if duration is not None:
        out.append(("duration", float(duration)))
    if allow_violations:
        out.append(("allow_violations", True))
    return out


def apply_overrides(data: Mapping[str, Any], overrides: Iterable[Override]) -> dict[str, Any]:
    """Return a copy of nested ``data`` with each override set (``network.…`` as :mod:`config.network` says)."""
    merged = _deep_copy(data)
    for override in overrides:
        key, value = parse_override(override) if isinstance(override, str) else override
        node = merged
        parts = key.split(".")
        if not all(part.strip() for part in parts):  # else "trigger: unknown key", of a key never typed
            raise ConfigError(f"--set {key}: expected a key or a dotted key such as trigger.alpha, got {key!r}")
        if parts[0] == "network" and len(parts) > 1:
            section = merged.setdefault("network", {})
            if not isinstance(section, dict):
                raise ConfigError(f"override {key}: network is not a table")
            apply_network_override(section, parts[1:], value)
            continue
        for part in parts[:-1]:
            child = node.setdefault(part, {})
            if not isinstance(child, dict):
                raise ConfigError(f"--set {key}: expected {part} to be a table, got a value")
            node = child
        node[parts[-1]] = value
    return merged


def _deep_copy(data: Mapping[str, Any]) -> dict[str, Any]:
    return {k: _deep_copy(v) if isinstance(v, Mapping) else v for k, v in data.items()}


def read_toml(path: str | Path) -> dict[str, Any]:
    """The plain data of a TOML file (``--config``), with one-line errors."""
    try:
        # utf-8-sig: a byte-order mark, which some editors put first, is no TOML error
        data = tomllib.loads(Path(path).read_text(encoding="utf-8-sig"), parse_float=_toml_float)
    except FileNotFoundError as exc:
        raise ConfigError(f"--config: expected an existing TOML file, got {str(path)!r}") from exc
    except IsADirectoryError as exc:
        raise ConfigError(f"--config: expected a TOML file, got {str(path)!r}, a directory") from exc
    except UnicodeDecodeError as exc:
        raise ConfigError(f"--config: expected a TOML file (UTF-8 text), got {str(path)!r}, which is not text "
                          f"(byte {exc.start})") from exc
    except OSError as exc:
        raise ConfigError(f"--config: expected a readable TOML file, got {str(path)!r} "
                          f"({exc.strerror or exc})") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"--config {path}: expected valid TOML, got an error: {exc}") from exc
    overflow = _first_overflow(data)
    if overflow is not None:
        # Named as written: the scenario's checks would otherwise say "got inf" of a 1e400.
        raise ConfigError(f"--config {path}: {overflow[0]}: expected a number within ±1.8e308, got {overflow[1]}")
    return data


def load_config(path: str | Path | None = None, overrides: Iterable[Override] = ()) -> ScenarioConfig:
    """Load a scenario from an optional TOML file, then apply overrides.

    Keys absent from the file keep the paper's defaults.
    """
    data = read_toml(path) if path is not None else {}
    overrides = list(overrides)
    scenario = config_from_dict(apply_overrides(data, overrides))
    if data:
        _check_replaced_values(data, overrides, path)
    return scenario


def _check_replaced_values(data: Mapping[str, Any], overrides: list[Override], path: str | Path) -> None:
    """A value of the file that an override replaces is still a bad input: check it against its own
    field's type (not against the other fields: the override may be what makes them agree).

    ``network.…`` keys are left to :mod:`config.network` (they may stand for both links).
    """
    for override in overrides:
        key = (parse_override(override) if isinstance(override, str) else override)[0]
        parts = key.split(".")
        if parts[0] == "network":
            continue
        value: Any = data
        model: type[BaseModel] = ScenarioConfig
        for depth, part in enumerate(parts):
            if not isinstance(value, Mapping) or part not in value:
                break
            value = value[part]
            field = model.model_fields.get(part)
            if field is None:
                break
            if depth < len(parts) - 1:
                if not (isinstance(field.annotation, type) and issubclass(field.annotation, BaseModel)):
                    break
                model = field.annotation
                continue
            annotation = Annotated[field.annotation, *field.metadata] if field.metadata else field.annotation
            adapter = TypeAdapter(annotation, config=ConfigDict(strict=True))
            try:
                adapter.validate_python(value)
            except ValidationError as exc:
                raise ConfigError(f"--config {path}: {config_error(exc, key)} (replaced on the command line, but "
                                  f"a bad value all the same)") from exc


def config_from_dict(data: Mapping[str, Any]) -> ScenarioConfig:
    """Build a scenario from its nested plain-data form (as :func:`config_to_dict` gives, or TOML).

    One robot is the single-robot scenario: its ``[fleet.robot.r0]`` is folded into the scenario's
    own sections, so that every command runs and names the scenario that runs (``simulate`` applied
    it, ``run`` ignored it, and both named the scenario's own trigger and network).
    """
    scenario = ScenarioConfig.model_validate(data)
    if scenario.fleet.robots == 1 and scenario.fleet.robot:
        return scenario.robot_scenario(0)
    return scenario


def _plain(value: Any) -> Any:
    if isinstance(value, Mapping):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, tuple | list):
        return [_plain(item) for item in value]
    return value


def config_to_dict(config: ConfigModel) -> dict[str, Any]:
    """The nested plain-data form of a configuration (tuples become lists, nested ones too)."""
    return _plain(config.model_dump())


def config_json_schema() -> dict[str, Any]:
    """The JSON Schema of a scenario file: pydantic's, plus what the ``[network]`` section also takes.

    Link keys may also stand directly under ``[network]`` (for both directions), and ``profile``
    names a shipped profile.
    """
    schema = ScenarioConfig.model_json_schema()
    defs = schema["$defs"]
    network = defs["NetworkConfig"]["properties"]
    network["profile"] = {**network["profile"], "enum": ["", *list_profiles()],
                          "description": "a shipped profile to start from (\"\" is the ideal network)"}
    for key, prop in defs["LinkConfig"]["properties"].items():
        network.setdefault(key, {**prop, "description": f"{prop.get('description', key)}; under [network] "
                                                        "directly, for both directions"})
    return schema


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
