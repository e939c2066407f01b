"""The key-expression space. Every key the testbed uses is built here.

::

    ncs/<run>/data/<robot>/uplink/tx      measurements, plant → relay
    ncs/<run>/data/<robot>/uplink/rx      measurements, relay → controller
    ncs/<run>/data/<robot>/downlink/tx    commands, controller → relay
    ncs/<run>/data/<robot>/downlink/rx    commands, relay → plant
    ncs/<run>/ctl/<robot>/advance         lockstep: plant asks the relay to advance
    ncs/<run>/ctl/<robot>/grant           lockstep: relay grants the window
    ncs/<run>/ctl/<robot>/ack             lockstep: controller has handled a measurement
    ncs/<run>/ctl/status/<role>           each process's status and final report
                                          (a fleet's workers: <role>-w<i>, e.g. plant-w0)
    ncs/<run>/ctl/command                 orchestrator → all: start, stop
    ncs/<run>/alive/<role>                liveliness tokens
    ncs/<run>/instance/<role>/<stamp>     liveliness: one process of that role is up (run isolation)

Every key has exactly one writer (:func:`writer_of`): the role whose frames, authenticated
with the run's key (:mod:`network.auth`), a receiver accepts there.

The data plane (``ncs/<run>/data/**``) carries exactly the control transmissions, so
counting it counts the network usage; everything needed to keep time and run the
experiment lives on the control plane (``ncs/<run>/ctl/**``).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from functools import cached_property
from typing import NamedTuple

from ncs.core.errors import ConfigError

PREFIX = "ncs"
#: The last chunk of a process's instance key: its start (ns since the epoch) and its pid.
INSTANCE_STAMP = re.compile(r"[0-9]{1,20}-[0-9]{1,10}")
_CHUNK = re.compile(r"^[A-Za-z0-9_-]+$")
ROLES = ("plant", "controller", "relay", "monitor", "orchestrator")
DIRECTIONS = ("uplink", "downlink")
SIDES = ("tx", "rx")


def is_concrete(key_expr: str) -> bool:
    """Whether ``key_expr`` names keys, not a pattern (``*``, ``**``, ``$*``): what a process of a run declares."""
    return "*" not in key_expr


def check_chunk(name: str, value: str) -> str:
    if not _CHUNK.match(value):
        raise ConfigError(f"{name}: expected letters, digits, '-' or '_', got {value!r}")
    return value


def robot_name(robot: int) -> str:
    """The key chunk of robot number ``robot``."""
    if robot < 0:
        raise ConfigError(f"robot: expected a non-negative integer, got {robot!r}")
    return f"r{robot}"


def _below_root(tail: str) -> cached_property[str]:
    """The run's key ``<root>/<tail>``, built once per :class:`RunKeys`."""
    return cached_property(lambda keys: f"{keys.root}/{tail}")


@dataclass(frozen=True)
class RunKeys:
    """Keys of one run (cached: processes compare keys on every message)."""

    run_id: str

    def __post_init__(self) -> None:
        check_chunk("run id", self.run_id)

    @cached_property
    def root(self) -> str:
        return f"{PREFIX}/{self.run_id}"

    #: Every data-plane key of the run.
    data_plane = _below_root("data/**")
    control_plane = _below_root("ctl/**")
    command = _below_root("ctl/command")
    all_status = _below_root("ctl/status/*")
    all_alive = _below_root("alive/*")

    def status(self, role: str) -> str:
        return f"{self.root}/ctl/status/{check_chunk('role', role)}"

    def alive(self, role: str) -> str:
        return f"{self.root}/alive/{check_chunk('role', role)}"

    def instance(self, role: str, stamp: str = "*") -> str:
        """The liveliness key of one process of ``role`` (``stamp``: its start, ns, and pid), or all of them."""
        return f"{self.root}/instance/{check_chunk('role', role)}/{stamp}"

    def robot(self, robot: int) -> RobotKeys:
        return RobotKeys.of(self, robot)


class RobotKeys(NamedTuple):
    """Keys of one robot within a run, built once (processes compare keys on every message)."""

    robot: int
    name: str
    uplink_tx: str
    uplink_rx: str
    downlink_tx: str
    downlink_rx: str
    advance: str
    grant: str
    ack: str

    @classmethod
    def of(cls, run: RunKeys, robot: int) -> RobotKeys:
        name = robot_name(robot)
        data, control = f"{run.root}/data/{name}", f"{run.root}/ctl/{name}"
        links = (f"{data}/{direction}/{side}" for direction in DIRECTIONS for side in SIDES)
        return cls(robot, name, *links, f"{control}/advance", f"{control}/grant", f"{control}/ack")


def parse_data_key(key: str) -> tuple[str, str, str, str]:
    """Split a data-plane key into (run, robot, direction, side); raise if it is not one."""
    parts = key.split("/")
    if (len(parts) != 6 or parts[0] != PREFIX or parts[2] != "data"
            or parts[4] not in DIRECTIONS or parts[5] not in SIDES):
        raise ConfigError(f"expected a data-plane key ncs/<run>/data/<robot>/<direction>/<side>, got {key!r}")
    return parts[1], parts[3], parts[4], parts[5]


#: Who puts on each key of a robot (its last chunk, or the last two on the data plane).
_ROBOT_WRITERS = {"uplink/tx": "plant", "uplink/rx": "relay", "downlink/tx": "controller", "downlink/rx": "relay",
                  "advance": "plant", "grant": "relay", "ack": "controller"}


def robot_keys_written_by(role: str) -> tuple[tuple[str, str], ...]:
    """The robot keys ``role`` puts on, as (plane, suffix): ("data", "uplink/tx"), ("ctl", "advance")."""
    return tuple(("data" if "/" in suffix else "ctl", suffix) for suffix, writer in _ROBOT_WRITERS.items()
                 if writer == role)


def writer_of(key: str) -> str | None:
    """The one role allowed to put on ``key`` (a key of any run), None for no key of the testbed.

    ``ncs/<run>/ctl/command`` is the orchestrator's, ``ncs/<run>/ctl/status/<role>`` is
    ``<role>``'s, and each robot key is its own process's (``_ROBOT_WRITERS``).
    """
    parts = key.split("/")
    if len(parts) < 4 or parts[0] != PREFIX or not _CHUNK.match(parts[1]):
        return None
    plane, rest = parts[2], parts[3:]
    if plane == "ctl":
        if rest == ["command"]:
            return "orchestrator"
        if len(rest) == 2 and rest[0] == "status":
            return role_of(rest[1])
        if len(rest) == 2 and _ROBOT.match(rest[0]):
            return _ROBOT_WRITERS.get(rest[1])
        return None
    if plane == "data" and len(rest) == 3 and _ROBOT.match(rest[0]):
        return _ROBOT_WRITERS.get(f"{rest[1]}/{rest[2]}")
    return None


_ROBOT = re.compile(r"^r[0-9]{1,6}$")
_WORKER = re.compile(r"^(plant|controller)-w(0|[1-9][0-9]{0,5})$")


def is_worker_name(name: str) -> bool:
    """Whether ``name`` is a fleet worker's process name (:func:`worker_name`)."""
    return _WORKER.match(name) is not None


def worker_name(role: str, worker: int) -> str:
    """The process name of worker ``worker`` of ``role`` in a fleet run (``plant-w0``, ``controller-w1``)."""
    if role not in ("plant", "controller") or worker < 0:
        raise ConfigError(f"worker: expected plant or controller and a number ≥ 0, got {role!r}, {worker!r}")
    return f"{role}-w{worker}"


def role_of(name: str) -> str | None:
    """The role of a process named ``name``: a role itself, or a fleet worker's (``plant-w3`` → plant)."""
    if name in ROLES:
        return name
    match = _WORKER.match(name)
    return match.group(1) if match else None
