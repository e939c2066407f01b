"""Scenario options shared by every command that builds a configuration."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from scenario.config import ScenarioConfig
from scenario.loading import load_config

ConfigOption = Annotated[Path | None, typer.Option("--config", help="Scenario TOML file.")]
SetOption = Annotated[list[str] | None, typer.Option(
    "--set", help="Override a key, e.g. --set controller.epsilon=0.3 (repeatable).")]
SeedOption = Annotated[int, typer.Option("--seed", help="Disturbance (and network) seed.")]
TriggerOption = Annotated[str | None, typer.Option(
    "--trigger", help="event (the λ trigger), time, relative, periodic (every trigger.period samples); "
    "overrides trigger.kind.")]
LawOption = Annotated[str | None, typer.Option(
    "--law", help="cl_smc, smc or kanayama; overrides controller.law.")]
DurationOption = Annotated[float | None, typer.Option("--duration", help="Simulated seconds.")]
AllowOption = Annotated[bool, typer.Option(
    "--allow-violations", help="Run even if the paper's design constraints are violated.")]
JsonOption = Annotated[bool, typer.Option("--json", help="Print one JSON object.")]

TRIGGER_ALIASES = {"event": "lambda", "lambda": "lambda", "time": "time", "relative": "relative",
                   "periodic": "periodic"}


def scenario_overrides(trigger: str | None, law: str | None, duration: float | None,
                       allow_violations: bool) -> list[str]:
    """The ``key=value`` overrides that the convenience flags stand for."""
    out: list[str] = []
    if trigger is not None:
        if trigger not in TRIGGER_ALIASES:
            raise typer.BadParameter(f"expected one of {', '.join(TRIGGER_ALIASES)}, got {trigger!r}",
                                     param_hint="--trigger")
        out.append(f'trigger.kind="{TRIGGER_ALIASES[trigger]}"')
    if law is not None:
        out.append(f'controller.law="{law}"')
    if duration is not None:
        out.append(f"duration={float(duration)!r}")
    if allow_violations:
        out.append("allow_violations=true")
    return out


def build_config(config: Path | None, sets: list[str] | None, trigger: str | None = None,
                 law: str | None = None, duration: float | None = None,
                 allow_violations: bool = False) -> ScenarioConfig:
    """Load the file, apply --set overrides, then the convenience flags."""
    overrides = list(sets or []) + scenario_overrides(trigger, law, duration, allow_violations)
    return load_config(config, overrides)
