"""Event generators on the sensor side.

Each trigger compares the current error e with the held sample ĕ (the last one
transmitted) and says whether to transmit. The held sample starts at zero, so the first
sample transmits whenever e(0) is away from the origin (the paper's Section V).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Annotated, Any, Literal, Protocol, get_args

from pydantic import BeforeValidator

from ncs.core.errors import ConfigError
from ncs.core.validation import ConfigModel, NonNegative, Positive, PositiveCount, show
from ncs.plant.posture import wrap_angle

Error = tuple[float, float, float]
ZERO_ERROR: Error = (0.0, 0.0, 0.0)

#: The canonical trigger names, the only ones shown: ``event`` is the paper's λ trigger, (18) with (24).
TriggerKind = Literal["event", "time", "relative", "periodic"]
TRIGGER_KINDS: tuple[str, ...] = get_args(TriggerKind)
#: Other names accepted on input, each read as its canonical name.
TRIGGER_ALIASES: dict[str, str] = {"lambda": "event", "event-triggered": "event", "time-triggered": "time"}


def canonical_trigger_kind(name: Any) -> str:
    """The canonical name of a trigger kind given by any of its names (``lambda`` → ``event``)."""
    if isinstance(name, str):
        name = TRIGGER_ALIASES.get(name, name)
        if name in TRIGGER_KINDS:
            return name
    raise ConfigError(f"expected one of {', '.join(TRIGGER_KINDS)} (or {', '.join(TRIGGER_ALIASES)}), "
                      f"got {show(name)}")


class TriggerConfig(ConfigModel):
    """Event generator on the sensor side.

    ``event``: the paper's λ trigger, (18) with (24), transmit when λ > α (``lambda`` is read as
    ``event``). ``time``: every sample. ``relative``: transmit when ‖e − ĕ‖ > ``rel_sigma``‖e‖ +
    ``rel_eps0``. ``periodic``: transmit at every ``period``-th sample (k ≡ 0 mod ``period``), the
    time-triggered baseline at a longer period; ``period = 1`` is ``time``.
    """

    section = "trigger"

    kind: Annotated[TriggerKind, BeforeValidator(canonical_trigger_kind)] = "event"
    c1: Positive = 2.1
    c2: Positive = 1.0
    c3: Positive = 1.1
    alpha: Positive = 0.15
    rel_sigma: NonNegative = 0.2
    rel_eps0: NonNegative = 0.02
    period: PositiveCount = 1


def lambda_function(e: Error, held: Error, c1: float, c2: float, c3: float) -> float:
    """λ = c1|x_e − x̆_e| + c2|y_e − y̆_e| + c3|θ_e − θ̆_e| of (18) (angle difference wrapped)."""
    return (c1 * abs(e[0] - held[0]) + c2 * abs(e[1] - held[1])
            + c3 * abs(wrap_angle(e[2] - held[2])))


class Trigger(Protocol):
    """An event generator: ``should_transmit(e, held) -> bool``."""

    def should_transmit(self, e: Error, held: Error) -> bool: ...


@dataclass(frozen=True)
class LambdaTrigger:
    """The paper's trigger: transmit when λ(t) > α, i.e. when (24) would be violated."""

    c1: float = 2.1
    c2: float = 1.0
    c3: float = 1.1
    alpha: float = 0.15

    def should_transmit(self, e: Error, held: Error) -> bool:
        return lambda_function(e, held, self.c1, self.c2, self.c3) > self.alpha


@dataclass(frozen=True)
class TimeTrigger:
    """Time-triggered control: every sample transmits."""

    def should_transmit(self, e: Error, held: Error) -> bool:
        return True


@dataclass(frozen=True)
class RelativeThresholdTrigger:
    """Classical relative threshold: transmit when ‖e − ĕ‖ > σ‖e‖ + ε₀."""

    sigma: float = 0.2
    eps0: float = 0.02

    def should_transmit(self, e: Error, held: Error) -> bool:
        gap = math.sqrt((e[0] - held[0]) ** 2 + (e[1] - held[1]) ** 2
                        + wrap_angle(e[2] - held[2]) ** 2)
        return gap > self.sigma * math.sqrt(e[0] ** 2 + e[1] ** 2 + e[2] ** 2) + self.eps0


@dataclass(frozen=True)
class PeriodicTrigger:
    """Time-triggered control at a longer period: transmit at every ``period``-th sample.

    It decides from the sample index k alone (k ≡ 0 mod ``period``), so it needs k, which
    the error-based triggers do not: :func:`decide` passes it.
    """

    period: int = 1

    def __post_init__(self) -> None:
        if isinstance(self.period, bool) or not isinstance(self.period, int) or self.period < 1:
            raise ConfigError(f"trigger.period: expected an integer ≥ 1, got {self.period!r}")

    def should_transmit_at(self, k: int, e: Error, held: Error) -> bool:
        return k % self.period == 0


def decide(trigger: Trigger | PeriodicTrigger, k: int, e: Error, held: Error) -> bool:
    """Ask ``trigger`` whether sample ``k`` transmits; only index-based triggers see k."""
    if isinstance(trigger, PeriodicTrigger):
        return trigger.should_transmit_at(k, e, held)
    return trigger.should_transmit(e, held)


def make_trigger(config: TriggerConfig) -> Trigger | PeriodicTrigger:
    """Build the trigger that ``config`` names."""
    if config.kind == "event":
        return LambdaTrigger(config.c1, config.c2, config.c3, config.alpha)
    if config.kind == "time":
        return TimeTrigger()
    if config.kind == "relative":
        return RelativeThresholdTrigger(config.rel_sigma, config.rel_eps0)
    if config.kind == "periodic":
        return PeriodicTrigger(config.period)
    raise ConfigError(f"trigger.kind: expected one of {', '.join(TRIGGER_KINDS)}, got {show(config.kind)}")
