"""The passive monitor: counts every data-plane message and byte per key, trusting no one.

It subscribes to ``ncs/<run>/data/**`` and never publishes on the data plane.
"""

from __future__ import annotations

import time

from network.keys import RunKeys, parse_data_key
from network.runtime import ProcessRuntime
from network.session import ZenohOptions
from scenario.errors import ConfigError, ProcessFailure

PEERS = ("plant", "controller", "relay")
DRAIN_S = 0.2


def run_monitor(run_id: str, options: ZenohOptions) -> dict:
    """Entry point of ``ncs monitor``: count until the orchestrator says stop."""
    counts: dict[str, dict[str, int]] = {}
    with ProcessRuntime("monitor", RunKeys(run_id), options, peers=PEERS) as run:
        run.subscribe(run.keys.data_plane)
        run.announce()
        try:
            run.wait_for_start()
            quiet_since = None
            # After stop, keep counting until the inbox has been quiet for a while: the
            # stop may overtake data from other publishers.
            while quiet_since is None or time.monotonic() - quiet_since < DRAIN_S:
                item = run.next_message(0.05)
                if run.stopped and quiet_since is None:
                    quiet_since = time.monotonic()
                if item is None or item[0] == run.keys.command:
                    continue
                if quiet_since is not None:
                    quiet_since = time.monotonic()
                key, payload = item
                try:
                    _, robot, direction, side = parse_data_key(key)
                except ConfigError:
                    continue
                entry = counts.setdefault(f"{robot}/{direction}/{side}", {"messages": 0, "bytes": 0})
                entry["messages"] += 1
                entry["bytes"] += len(payload)
        except ProcessFailure as exc:
            run.status("failed", str(exc))
            raise
        report = {"keys": counts}
        run.status("done", report=report)
        return report
