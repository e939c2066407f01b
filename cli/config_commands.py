"""``ncs config show`` (the fully resolved scenario, as TOML or JSON) and ``ncs config schema`` (its JSON Schema)."""

from __future__ import annotations

import json
import math
from typing import Any

import typer

from ncs.cli.scenario_options import FLAGS, NETWORK_FLAGS, JsonOption, scenario_options
from ncs.config.loading import config_json_schema, config_to_dict, dumps_toml
from ncs.config.scenario import ScenarioConfig

config_app = typer.Typer(no_args_is_help=True, help="The scenario configuration: resolved, or its JSON Schema.")


@config_app.command("show")
@scenario_options(*FLAGS, *NETWORK_FLAGS, "robots")
def show(scenario: ScenarioConfig, as_json: JsonOption = False) -> None:
    """Print the fully resolved scenario as TOML, every link value explicit (it loads back to the same).

    With --json, one JSON object of the same sections; JSON has no infinity, so a non-finite number
    is the string "inf", "-inf" or "nan", as TOML writes it.
    """
    data = config_to_dict(scenario)
    if as_json:
        typer.echo(json.dumps(json_numbers(data), indent=2, ensure_ascii=False))
    else:
        typer.echo(dumps_toml(data), nl=False)


def json_numbers(value: Any) -> Any:
    """``value`` with every non-finite float, at any depth, as TOML's word for it ("inf", "-inf", "nan")."""
    if isinstance(value, float) and not math.isfinite(value):
        return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf")
    if isinstance(value, dict):
        return {key: json_numbers(item) for key, item in value.items()}
    if isinstance(value, list):
        return [json_numbers(item) for item in value]
    return value


@config_app.command("schema")
def schema() -> None:
    """Print the JSON Schema of a scenario file."""
    typer.echo(json.dumps(config_json_schema(), indent=2, ensure_ascii=False))


def register(app: typer.Typer) -> None:
    """Add ``config show`` and ``config schema`` to ``app``."""
    app.add_typer(config_app, name="config")
