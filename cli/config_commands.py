"""``ncs config show`` (the fully resolved scenario, as TOML) and ``ncs config schema`` (its JSON Schema)."""

from __future__ import annotations

import json

import typer

from ncs.cli.scenario_options import FLAGS, NETWORK_FLAGS, scenario_options
from ncs.config.loading import config_json_schema, config_to_dict, dumps_toml
from ncs.config.scenario import ScenarioConfig

config_app = typer.Typer(no_args_is_help=True, help="The scenario configuration: resolved, or its JSON Schema.")


@config_app.command("show")
@scenario_options(*FLAGS, *NETWORK_FLAGS, "robots")
def show(scenario: ScenarioConfig) -> None:
    """Print the fully resolved scenario as TOML, every link value explicit (it loads back to the same)."""
    typer.echo(dumps_toml(config_to_dict(scenario)), nl=False)


@config_app.command("schema")
def schema() -> None:
    """Print the JSON Schema of a scenario file."""
    typer.echo(json.dumps(config_json_schema(), indent=2, ensure_ascii=False))


def register(app: typer.Typer) -> None:
    """Add ``config show`` and ``config schema`` to ``app``."""
    app.add_typer(config_app, name="config")
