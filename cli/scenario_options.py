"""Scenario options shared by every command that builds a configuration."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ncs.config.loading import load_config
from ncs.config.scenario import ScenarioConfig
from ncs.core.errors import ConfigError
from ncs.core.units import parse_duration, parse_fraction, parse_rate
from ncs.network.linkconfig import DISTRIBUTIONS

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

ProfileOption = Annotated[str | None, typer.Option(
    "--profile", help="Network profile to start from (ideal, wifi-good, wifi-congested, lossy-bursty, "
                      "satellite, lte); overrides network.profile.")]
NetDelayOption = Annotated[str | None, typer.Option(
    "--delay", help="One-way delay of both links, e.g. 20ms (a bare number is in s).")]
JitterOption = Annotated[str | None, typer.Option(
    "--jitter", help="Delay jitter of both links, e.g. 5ms (netem's sigma).")]
DistributionOption = Annotated[str | None, typer.Option(
    "--distribution", help="Jitter shape: uniform, normal, pareto or paretonormal.")]
LossOption = Annotated[str | None, typer.Option(
    "--loss", help="Random loss of both links, e.g. 2% (or 0.02).")]
RateOption = Annotated[str | None, typer.Option(
    "--rate", help="Rate limit of both links, e.g. 64kbit (kbps is kilobytes/s, as in tc).")]

TRIGGER_ALIASES = {"event": "event", "lambda": "event", "time": "time", "relative": "relative",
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


def network_overrides(profile: str | None = None, delay: str | None = None, jitter: str | None = None,
                      distribution: str | None = None, loss: str | None = None,
                      rate: str | None = None) -> list[str]:
    """The ``network.…`` overrides that the network flags stand for, values checked and in SI.

    ``--profile`` comes first: it starts the network afresh, the other flags then apply on top.
    """
    out: list[str] = []
    if profile is not None:
        out.append(f'network.profile="{profile}"')
    if distribution is not None and distribution not in DISTRIBUTIONS:
        raise typer.BadParameter(f"expected one of {', '.join(DISTRIBUTIONS)}, got {distribution!r}",
                                 param_hint="--distribution")
    for flag, text, parse in (("delay", delay, parse_duration), ("jitter", jitter, parse_duration),
                              ("loss", loss, parse_fraction), ("rate", rate, parse_rate)):
        if text is None:
            continue
        try:
            out.append(f"network.{flag}={parse(text)!r}")
        except ConfigError as exc:
            raise typer.BadParameter(str(exc), param_hint=f"--{flag}") from exc
    if distribution is not None:
        out.append(f'network.distribution="{distribution}"')
    return out


def build_config(config: Path | None, sets: list[str] | None, trigger: str | None = None,
                 law: str | None = None, duration: float | None = None,
                 allow_violations: bool = False, *, profile: str | None = None, delay: str | None = None,
                 jitter: str | None = None, distribution: str | None = None, loss: str | None = None,
                 rate: str | None = None) -> ScenarioConfig:
    """Load the file, apply ``--profile``, the --set overrides, then the convenience flags."""
    # The profile first, so that --set network.… and the other flags refine it rather than vanish.
    overrides = network_overrides(profile) + list(sets or []) \
        + scenario_overrides(trigger, law, duration, allow_violations) \
        + network_overrides(None, delay, jitter, distribution, loss, rate)
    return load_config(config, overrides)
