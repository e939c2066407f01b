"""``ncs config show`` (the fully resolved scenario, as TOML) and ``ncs config schema`` (its JSON Schema)."""

from __future__ import annotations

import json

import typer

from ncs.cli.scenario_options import (
    AllowOption,
    ConfigOption,
    DistributionOption,
    DurationOption,
    JitterOption,
    LawOption,
    LossOption,
    NetDelayOption,
    ProfileOption,
    RateOption,
    SetOption,
    TriggerOption,
    build_config,
)
from ncs.config.loading import config_json_schema, config_to_dict, dumps_toml

config_app = typer.Typer(no_args_is_help=True, help="The scenario configuration: resolved, or its JSON Schema.")


@config_app.command("show")
def show(
    config: ConfigOption = None,
    set_: SetOption = None,
    trigger: TriggerOption = None,
    law: LawOption = None,
    duration: DurationOption = None,
    allow_violations: AllowOption = False,
    profile: ProfileOption = None,
    delay: NetDelayOption = None,
    jitter: JitterOption = None,
    distribution: DistributionOption = None,
    loss: LossOption = None,
    rate: RateOption = None,
) -> None:
    """Print the fully resolved scenario as TOML, every link value explicit (it loads back to the same)."""
    scenario = build_config(config, set_, trigger, law, duration, allow_violations, profile=profile, delay=delay,
                            jitter=jitter, distribution=distribution, loss=loss, rate=rate)
    typer.echo(dumps_toml(config_to_dict(scenario)), nl=False)


@config_app.command("schema")
def schema() -> None:
    """Print the JSON Schema of a scenario file."""
    typer.echo(json.dumps(config_json_schema(), indent=2, ensure_ascii=False))


def register(app: typer.Typer) -> None:
    """Add ``config show`` and ``config schema`` to ``app``."""
    app.add_typer(config_app, name="config")
