"""Scenario options shared by every command that builds a configuration.

The options become typed overrides, ``(dotted key, value)``, applied after the file and the
``--set`` texts (see :mod:`config.loading`): ``--delay 20ms`` is ``("network.delay", 0.02)``, its
text parsed once by the same parser as the ``[network]`` section's, never written back as text.
"""

from __future__ import annotations

import functools
import inspect
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, NamedTuple

import typer

from ncs.cli import values
from ncs.config.loading import Override, load_config, scenario_overrides
from ncs.config.profiles import list_profiles
from ncs.config.scenario import ScenarioConfig
from ncs.core.errors import ConfigError
from ncs.core.units import parse_duration, parse_fraction, parse_rate
from ncs.loop.limits import check_run_size
from ncs.network.linkconfig import DISTRIBUTIONS

#: The built-in scenario, for the defaults that --help shows.
_DEFAULTS = ScenarioConfig()

ConfigOption = Annotated[Path | None, typer.Option(
    "--config", metavar="FILE.toml", show_default="none: the built-in scenario, as ncs config show prints it",
    parser=values.input_file, help="Scenario TOML file, e.g. written by ncs config show > scenario.toml.")]
SetOption = Annotated[list[str] | None, typer.Option(
    "--set", metavar="KEY=VALUE", show_default="none",
    help="Override a key, e.g. --set controller.epsilon=0.3 (repeatable).")]
SeedOption = Annotated[int, typer.Option("--seed", metavar="N", parser=values.integer(0),
                                         help="Disturbance (and network) seed, an integer ≥ 0.")]


def _scenario_key_option(kind: Any, flag: str, metavar: str, parser: Callable[[str], Any], key: str,
                         help_text: str) -> Any:
    """A flag that sets the scenario key ``key``: its default is the scenario's, as --help says."""
    built_in = _DEFAULTS
    for part in key.split("."):
        built_in = getattr(built_in, part)
    shown = f"{built_in:g}" if isinstance(built_in, float) else built_in
    return Annotated[kind | None, typer.Option(flag, metavar=metavar, parser=parser, help=help_text,
                                               show_default=f"the scenario's {key}, built in: {shown}")]


TriggerOption = _scenario_key_option(
    str, "--trigger", "KIND", values.trigger_kind, "trigger.kind",
    "event (the paper's λ trigger), time (every sample), relative, periodic (every trigger.period samples); also "
    "read: lambda, event-triggered, time-triggered.")
LawOption = _scenario_key_option(str, "--law", "LAW", values.law, "controller.law",
                                 "Control law: cl_smc (with concurrent learning), smc or kanayama.")
DurationOption = _scenario_key_option(
    float, "--duration", "SECONDS", values.seconds, "duration",
    "Simulated seconds, a whole number of dt; at most what fits in memory (about 4 kB per sample: with 8 GB free, "
    "20000 s at dt = 0.01 s), checked before anything runs.")
AllowOption = Annotated[bool, typer.Option(
    "--allow-violations", help="Run even if the paper's design constraints are violated.")]
RunArgument = Annotated[str, typer.Argument(
    metavar="RUN", help="A run, compare or sweep: its id as ncs ls lists it (looked up under runs/), or its path.")]
JsonOption = Annotated[bool, typer.Option("--json", help="Print one JSON object on stdout instead of tables.")]

ProfileOption = Annotated[str | None, typer.Option(
    "--profile", metavar="NAME", parser=values.profile,
    show_default="the scenario's network.profile, built in: none, ideal links",
    help=f"Network profile to start from ({', '.join(list_profiles())}); overrides network.profile.")]


def _link_option(flag: str, metavar: str, built_in: str, help_text: str) -> Any:
    """A flag that sets one parameter of both links (``network.<name>``), as text for its unit's parser."""
    return Annotated[str | None, typer.Option(flag, metavar=metavar, help=help_text,
                                              show_default=f"the scenario's, built in: {built_in}")]


NetDelayOption = _link_option("--delay", "TIME", "0", "One-way delay of both links, with its unit: 20ms, 0.02s.")
JitterOption = _link_option("--jitter", "TIME", "0", "Delay jitter of both links, with its unit: 5ms (netem's sigma).")
DistributionOption = _link_option("--distribution", "SHAPE", "uniform",
                                  "Jitter shape: uniform, normal, pareto or paretonormal.")
LossOption = _link_option("--loss", "FRACTION", "0", "Random loss of both links, e.g. 2% (or 0.02).")
RateOption = _link_option("--rate", "RATE", "unlimited",
                          "Rate limit of both links, e.g. 64kbit (kbps is kilobytes/s, as in tc).")

FleetRobotsOption = _scenario_key_option(
    int, "--robots", "N", values.integer(1), "fleet.robots",
    "Robots of the fleet, over one network (sets fleet.robots; 1 is the single robot's run).")

#: The option that sets each scenario key, to name it in the key's errors.
FLAG_KEYS = {"trigger.kind": "--trigger", "controller.law": "--law", "duration": "--duration",
             "network.profile": "--profile", "fleet.robots": "--robots"}


def flag_overrides(trigger: str | None, law: str | None, duration: float | None,
                   allow_violations: bool) -> list[Override]:
    """The overrides that the convenience flags stand for; a bad ``--trigger`` is the flag's error."""
    try:
        return scenario_overrides(trigger, law, duration, allow_violations)
    except ConfigError as exc:
        raise typer.BadParameter(str(exc), param_hint="--trigger") from exc


def network_overrides(profile: str | None = None, delay: str | None = None, jitter: str | None = None,
                      distribution: str | None = None, loss: str | None = None,
                      rate: str | None = None) -> list[Override]:
    """The ``network.…`` overrides that the network flags stand for, values parsed (to SI) and checked.

    ``--profile`` comes first: it starts the network afresh, the other flags then apply on top.
    """
    out: list[Override] = []
    if profile is not None:
        out.append(("network.profile", profile))
    if distribution is not None and distribution not in DISTRIBUTIONS:
        raise typer.BadParameter(f"expected one of {', '.join(DISTRIBUTIONS)}, got {distribution!r}",
                                 param_hint="--distribution")
    for flag, text, parse in (("delay", delay, parse_duration), ("jitter", jitter, parse_duration),
                              ("loss", loss, parse_fraction), ("rate", rate, parse_rate)):
        if text is None:
            continue
        if flag in ("delay", "jitter") and _bare_nonzero_number(text):
            # 20 is 20 s to Python, 20 µs to tc and most likely 20 ms to whoever typed it.
            raise typer.BadParameter(f"expected a time with its unit, e.g. 20ms or 0.02s (TOML and --set read a "
                                     f"bare number as seconds, Linux tc netem as microseconds), got {text!r}",
                                     param_hint=f"--{flag}")
        try:
            out.append((f"network.{flag}", parse(text)))
        except ConfigError as exc:
            raise typer.BadParameter(str(exc), param_hint=f"--{flag}") from exc
    if distribution is not None:
        out.append(("network.distribution", distribution))
    return out


def _bare_nonzero_number(text: str) -> bool:
    try:
        return float(text) != 0.0
    except ValueError:
        return False


def build_config(config: Path | None, sets: list[str] | None, trigger: str | None = None,
                 law: str | None = None, duration: float | None = None,
                 allow_violations: bool = False, *, profile: str | None = None, delay: str | None = None,
                 jitter: str | None = None, distribution: str | None = None, loss: str | None = None,
                 rate: str | None = None, robots: int | None = None) -> ScenarioConfig:
    """Load the file, apply ``--profile``, the --set overrides, then the convenience flags."""
    # The profile first, so that --set network.… and the other flags refine it rather than vanish.
    overrides = [*network_overrides(profile), *(sets or []),
                 *flag_overrides(trigger, law, duration, allow_violations),
                 *network_overrides(None, delay, jitter, distribution, loss, rate),
                 *([("fleet.robots", robots)] if robots is not None else [])]
    given = {"trigger.kind": trigger, "controller.law": law, "duration": duration, "network.profile": profile,
             "fleet.robots": robots}
    for text in sets or []:
        # A flag and --set of its key: one of them would win in silence (--profile lost to --set, the
        # others won), so neither does.
        key = str(text).partition("=")[0].strip()
        if key in FLAG_KEYS and given[key] is not None:
            raise ConfigError(f"{FLAG_KEYS[key]} and --set {key}: expected one of them, got both "
                              f"({FLAG_KEYS[key]} {given[key]}, --set {text})")
    try:
        scenario = load_config(config, overrides)
    except ConfigError as exc:
        # A flag's value refused by the scenario's own checks: name the flag the user typed.
        for key, flag in FLAG_KEYS.items():
            if given[key] is not None and str(exc).startswith(f"{key}:"):
                raise ConfigError(f"{flag} ({key}){str(exc)[len(key):]}") from exc
        raise
    check_run_size(scenario)
    return scenario


#: Every scenario option a command can take: name → (annotation, default), in --help order.
SCENARIO_OPTIONS: dict[str, tuple[Any, Any]] = {
    "config": (ConfigOption, None), "set_": (SetOption, None), "trigger": (TriggerOption, None),
    "law": (LawOption, None), "duration": (DurationOption, None), "allow_violations": (AllowOption, False),
    "profile": (ProfileOption, None), "delay": (NetDelayOption, None), "jitter": (JitterOption, None),
    "distribution": (DistributionOption, None), "loss": (LossOption, None), "rate": (RateOption, None),
    "robots": (FleetRobotsOption, None),
}
FLAGS = ("trigger", "law", "duration", "allow_violations")
NETWORK_FLAGS = ("profile", "delay", "jitter", "distribution", "loss", "rate")


def takes_options(options: dict[str, tuple[Any, Any]], build: Callable[..., Any], into: str,
                  names: tuple[str, ...], *, in_place: bool = False
                  ) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """Give a command the options ``names`` of ``options`` in place of its parameter ``into``.

    The command is called with ``into=build(**those options)``; Typer sees the options in its
    signature, so one declaration serves every command that takes them. They follow the
    command's own options in --help, or with ``in_place`` stand where ``into`` stood.
    """
    def decorate(command: Callable[..., Any]) -> Callable[..., Any]:
        signature = inspect.signature(command, eval_str=True)  # Typer reads the objects, not their names
        # Keyword-only, all of them: Typer passes every value by name, and an option may then stand
        # before one of the command's own that has no default.
        own = [p.replace(kind=inspect.Parameter.KEYWORD_ONLY)
               for name, p in signature.parameters.items() if name != into]
        at = list(signature.parameters).index(into) if in_place else len(own)
        added = [inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY, default=options[name][1],
                                   annotation=options[name][0]) for name in names]

        @functools.wraps(command)
        def wrapper(**kwargs: Any) -> Any:
            built = build(**{name: kwargs.pop(name) for name in names})
            return command(**kwargs, **{into: built})

        parameters = [*own[:at], *added, *own[at:]]
        wrapper.__signature__ = signature.replace(parameters=parameters)  # type: ignore[attr-defined]
        wrapper.__annotations__ = {p.name: p.annotation for p in parameters}
        return wrapper

    return decorate


def scenario_options(*names: str) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """A command taking ``scenario: ScenarioConfig`` gets ``--config``, ``--set`` and the options ``names``."""
    def build(config: Path | None = None, set_: list[str] | None = None, **flags: Any) -> ScenarioConfig:
        return build_config(config, set_, **flags)

    return takes_options(SCENARIO_OPTIONS, build, "scenario", ("config", "set_", *names))


class ScenarioRecipe(NamedTuple):
    """The scenario options of a command that builds its scenarios itself (e.g. with a law of its own)."""

    config: Path | None = None
    sets: list[str] | None = None
    trigger: str | None = None
    law: str | None = None
    duration: float | None = None
    allow_violations: bool = False

    def build(self, **changes: Any) -> ScenarioConfig:
        """The scenario, as :func:`build_config` makes it, with ``changes`` in place of the options given."""
        return build_config(**self._replace(**changes)._asdict())


def scenario_recipe(*names: str) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """A command taking ``recipe: ScenarioRecipe`` gets ``--config``, ``--set`` and the options ``names`` there."""
    def recipe(config: Path | None = None, set_: list[str] | None = None, **flags: Any) -> ScenarioRecipe:
        return ScenarioRecipe(config, set_, **flags)

    return takes_options(SCENARIO_OPTIONS, recipe, "recipe", ("config", "set_", *names), in_place=True)
