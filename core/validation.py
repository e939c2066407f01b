"""The one check every configuration dataclass validates with."""

from __future__ import annotations

from ncs.core.errors import ConfigError


def require(condition: bool, message: str) -> None:
    """Raise :class:`ConfigError` with ``message`` ("name: expected X, got Y") unless ``condition``."""
    if not condition:
        raise ConfigError(message)
