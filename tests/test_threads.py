"""Zenoh's transmit threads moved off the loop's CPU (runtime.threads)."""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys
import threading
from pathlib import Path

import pytest

from ncs.runtime.threads import move_threads

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="threads are named and moved on Linux")
PR_SET_NAME = 15


def _named_thread(name: str, started: threading.Event, done: threading.Event,
                  tids: dict[str, int]) -> threading.Thread:
    """A thread whose system name (/proc/self/task/*/comm) is ``name``, alive until ``done``."""

    def body() -> None:
        libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
        assert libc.prctl(PR_SET_NAME, name.encode(), 0, 0, 0) == 0
        tids[name] = threading.get_native_id()
        started.set()
        done.wait(10)

    return threading.Thread(target=body, daemon=True)


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two CPUs to see a thread move")
def test_the_named_threads_move_and_no_other_does() -> None:
    allowed = sorted(os.sched_getaffinity(0))
    target = frozenset({allowed[-1]})
    started, done, tids = [threading.Event(), threading.Event()], threading.Event(), {}
    # Names of their own: a Zenoh session that an earlier test opened leaves its real tx-0 here.
    names = ("ncstest-tx-7", "ncstest-rx-7")
    threads = [_named_thread(name, event, done, tids) for name, event in zip(names, started, strict=True)]
    for thread in threads:
        thread.start()
    try:
        assert all(event.wait(5) for event in started)
        moved = move_threads("ncstest-tx-", target)
        assert moved == {"ncstest-tx-7": [allowed[-1]]}
        tx, rx = tids["ncstest-tx-7"], tids["ncstest-rx-7"]
        assert os.sched_getaffinity(tx) == target
        assert sorted(os.sched_getaffinity(rx)) == allowed
        assert sorted(os.sched_getaffinity(0)) == allowed  # the calling thread stays
    finally:
        done.set()
        for thread in threads:
            thread.join()


def test_without_the_threads_or_the_listing_nothing_moves(tmp_path: Path) -> None:
    cpus = frozenset(os.sched_getaffinity(0))
    assert move_threads("no-such-thread-", cpus) == {}
    assert move_threads("tx-", cpus, tasks=tmp_path / "absent") == {}


def test_a_process_command_leaves_no_setting_behind(tmp_path: Path) -> None:
    """--tx-cpus and --wait hold for their own command only (tests run many in one interpreter)."""
    from typer.testing import CliRunner

    from ncs.cli.app import app
    from ncs.runtime.process import ProcessRuntime

    before = ProcessRuntime.connect_timeout_s, ProcessRuntime.tx_cpus
    cpu = str(min(os.sched_getaffinity(0)))
    result = CliRunner().invoke(app, ["plant", "--run-id", "x", "--tx-cpus", cpu, "--wait", "7",
                                      "--key-file", str(tmp_path / "absent.key"), "--out", str(tmp_path / "out")])
    # The key file is missing: the process's work failed, after its settings were taken.
    assert "--key-file: expected a readable key file" in str(result.exception), result.output
    assert (ProcessRuntime.connect_timeout_s, ProcessRuntime.tx_cpus) == before
