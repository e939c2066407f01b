"""Error classes of the testbed.

Each subclasses the matching builtin, so callers may catch either.
"""

from __future__ import annotations


class TestbedError(Exception):
    """Base class of every error the testbed raises on purpose."""

    __test__ = False  # keep pytest from collecting it


class ConfigError(TestbedError, ValueError):
    """A configuration value is malformed, unknown or out of range."""


class RunDirError(ConfigError):
    """A path is not a run, compare or sweep directory, or one of its files is unreadable."""


class ConstraintViolation(ConfigError):
    """A configuration breaks a design constraint of the paper (e.g. (19))."""


class WireError(TestbedError, ValueError):
    """A message on the wire is malformed, corrupted, unauthenticated or of an unknown schema.

    ``cause`` says which check refused it, for the receivers' ``rejected`` counters: ``size``
    (too long or too short), ``crc``, ``decode`` (not msgpack), ``schema`` (version, kind, fields),
    ``range`` (valid but implausible), ``auth`` (no valid MAC), ``replay`` (a frame seen before),
    ``key`` (put on a key it was not made for) or ``protocol`` (valid, but out of place).
    """

    CAUSES = ("size", "crc", "decode", "schema", "range", "auth", "replay", "key", "protocol")

    def __init__(self, message: str, cause: str = "schema") -> None:
        super().__init__(message)
        self.cause = cause


class NetworkEmulationError(TestbedError, ValueError):
    """A link emulator was used out of order (t_send going back) or a replayed log does not match."""


class DivergenceError(TestbedError, ArithmeticError):
    """The closed loop diverged: its numbers left the range the control law can work with."""


class ProcessFailure(TestbedError, RuntimeError):
    """A process of a distributed run died, timed out or reported an error."""


class NeverStarted(ProcessFailure):
    """A distributed run whose processes were not all ready in time (or one died first): it never started."""


class RunIdInUse(ProcessFailure, ConfigError):
    """A process was given a run id that live processes of its role already use (bad input: exit code 2)."""


def interrupted_text(signum: int) -> str:
    """``interrupted by signal 2 (SIGINT, Ctrl-C)``: how every command a signal ends says so."""
    name = {2: "SIGINT, Ctrl-C", 15: "SIGTERM"}.get(signum, f"signal {signum}")
    return f"interrupted by signal {signum} ({name})"


class Interrupted(ProcessFailure):
    """A signal (SIGINT, SIGTERM) ended a run before it finished; ``signum`` says which."""

    def __init__(self, signum: int, detail: str = "") -> None:
        self.signum = signum
        self.detail = detail
        super().__init__(interrupted_text(signum) + (f": {detail}" if detail else ""))


class InterruptedBeforeStart(Interrupted):
    """A signal ended a distributed run while it waited for its processes to be ready: it never started."""
