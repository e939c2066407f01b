"""``ncs sweep --scheduler``: a Dask scheduler and two workers on loopback give the local pool's results."""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from ncs.cli.app import main
from ncs.core.errors import ProcessFailure
from ncs.experiments.cluster import ClusterError, connect, parse_scheduler, unpack_dir
from ncs.experiments.sweep import SweepSpec, parse_axis, run_sweep
from ncs.runtime.session import free_port
from tests.cli_helpers import invoke_ok, stop_all

distributed = pytest.importorskip("distributed")

DASK = str(Path(sys.executable).with_name("dask"))
#: Files whose bytes a run writes the same wherever it runs (the summary differs in created and wall_s only).
SAME_BYTES = ("config.toml", "trace.csv")
SWEEP = ("alpha=0.1,0.3", "epsilon=0.3,0.5", "--duration", "1")


def _sweep(*args: object) -> dict:
    return json.loads(invoke_ok("sweep", *args, "--json").stdout)


def _ncs(*args: object) -> subprocess.Popen:
    """``ncs ARGS…`` as a program (one-line errors), taking Ctrl-C even when started where SIGINT is ignored."""
    code = ("import signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
            "from ncs.cli.app import main; main(sys.argv[1:])")
    return subprocess.Popen([sys.executable, "-c", code, *map(str, args)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True,
                            env={**os.environ, "COLUMNS": "400"})


@pytest.fixture(scope="module")
def scheduler(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """``dask scheduler`` and two one-thread ``dask worker``s on loopback, from this venv; stopped always."""
    here = tmp_path_factory.mktemp("cluster")
    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    processes: list[subprocess.Popen] = []
    try:
        log = open(here / "scheduler.log", "w")  # noqa: SIM115 (closed with the process)
        processes.append(subprocess.Popen([DASK, "scheduler", "--host", "127.0.0.1", "--port", str(port),
                                           "--no-dashboard"], cwd=here, stdout=log, stderr=log))
        for n in (1, 2):
            log = open(here / f"worker{n}.log", "w")  # noqa: SIM115
            processes.append(subprocess.Popen([DASK, "worker", address, "--nworkers", "1", "--nthreads", "1",
                                               "--no-dashboard", "--local-directory", str(here / f"w{n}")],
                                              cwd=here, stdout=log, stderr=log))
        with distributed.Client(address, timeout=120, set_as_default=False) as client:
            client.wait_for_workers(2, timeout=180)
        yield address
    finally:
        # The workers first: a worker whose scheduler went first waits seconds to reconnect before it exits.
        stop_all(processes[1:])
        stop_all(processes[:1])


def _run_dirs(directory: Path) -> dict[str, Path]:
    """The finished runs (not the hidden folders that a point's files are gathered in first)."""
    return {p.name: p for p in directory.iterdir() if not p.name.startswith(".") and (p / "summary.json").is_file()}


def _without_clock(summary: dict) -> dict:
    return {k: v for k, v in summary.items() if k not in ("created", "wall_s", "run_id")}


def _same_sweep_both_ways(scheduler: str, root: Path, *args: object) -> list[str]:
    """Run ``ncs sweep ARGS…`` with the local pool and on the cluster under ``root/runs``; insist they agree.

    Returns the files compared byte for byte, relative to a run directory.
    """
    local = _sweep(*args, "--jobs", "2", "--out", "runs/local")
    remote = _sweep(*args, "--scheduler", scheduler, "--out", "runs/remote")
    assert remote["skipped"] == [] and len(remote["ran"]) == len(local["runs"])
    assert [r["run_id"] for r in remote["runs"]] == [r["run_id"] for r in local["runs"]]
    for a, b in zip(local["runs"], remote["runs"], strict=True):
        assert {k: v for k, v in a.items() if k != "wall_s"} == {k: v for k, v in b.items() if k != "wall_s"}
    assert remote["points"] == local["points"] and remote.get("fleet_points") == local.get("fleet_points")
    local_dirs, remote_dirs = _run_dirs(root / "runs/local"), _run_dirs(root / "runs/remote")
    assert sorted(remote_dirs) == sorted(local_dirs) == sorted(r["run_id"] for r in local["runs"])
    compared = []
    for run_id, path in remote_dirs.items():
        files = sorted(f.relative_to(path).as_posix() for f in path.rglob("*") if f.is_file())
        assert files == sorted(f.relative_to(local_dirs[run_id]).as_posix()
                               for f in local_dirs[run_id].rglob("*") if f.is_file())
        for name in files:
            if Path(name).name in SAME_BYTES:
                assert (path / name).read_bytes() == (local_dirs[run_id] / name).read_bytes(), name
                compared.append(name)
        ours = json.loads((path / "summary.json").read_text())
        theirs = json.loads((local_dirs[run_id] / "summary.json").read_text())
        assert _without_clock(ours) == _without_clock(theirs)
        assert (ours["run_id"], theirs["run_id"]) in {(f"remote/{run_id}", f"local/{run_id}"), (run_id, run_id)}
    return compared


@pytest.mark.integration
@pytest.mark.lockstep
def test_a_sweep_on_the_cluster_equals_the_local_pool_bit_for_bit(scheduler, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # under runs/, where a run's id is its path: local/<id> and remote/<id>
    compared = _same_sweep_both_ways(scheduler, tmp_path, *SWEEP)
    assert sorted(set(compared)) == sorted(SAME_BYTES) and len(compared) == 4 * len(SAME_BYTES)


@pytest.mark.integration
@pytest.mark.lockstep
def test_a_sweep_of_fleets_on_the_cluster_equals_the_local_pool(scheduler, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    compared = _same_sweep_both_ways(scheduler, tmp_path, "robots=2,3", "--duration", "1")
    assert "robots/r2/trace.csv" in compared  # each robot's trace came back


@pytest.mark.integration
@pytest.mark.lockstep
def test_a_sweep_started_here_resumes_on_the_cluster_without_recomputing(scheduler, tmp_path):
    out = tmp_path / "sw"
    part = _sweep("alpha=0.1", "--duration", "1", "--jobs", "1", "--out", out)
    (kept,) = part["ran"]
    mtime = (out / kept / "summary.json").stat().st_mtime_ns
    # Other arguments than the sweep in --out: --force, which keeps the run both sweeps share.
    whole = _sweep("alpha=0.1,0.2", "--duration", "1", "--scheduler", scheduler, "--out", out, "--force")
    assert whole["skipped"] == [kept] and len(whole["ran"]) == 1 and kept not in whole["ran"]
    again = _sweep("--resume", out, "--scheduler", scheduler)
    assert again["ran"] == [] and sorted(again["skipped"]) == sorted(r["run_id"] for r in whole["runs"])
    assert (out / kept / "summary.json").stat().st_mtime_ns == mtime
    assert [r["iae_ss"] for r in again["runs"]] == [r["iae_ss"] for r in whole["runs"]]


def _descendants(pid: int) -> list[int]:
    """The processes below ``pid`` (children, theirs, …), from /proc."""
    parents: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                ppid = int((entry / "stat").read_text().rpartition(")")[2].split()[1])
            except (OSError, ValueError, IndexError):
                continue
            parents.setdefault(ppid, []).append(int(entry.name))
    found, todo = [], [pid]
    while todo:
        for child in parents.get(todo.pop(), []):
            found.append(child)
            todo.append(child)
    return found


def _plants_below(pid: int) -> list[int]:
    def is_plant(child: int) -> bool:
        try:
            # (a forked child's title is its command line, spaces and all; an exec'd one's has NULs)
            title = Path(f"/proc/{child}/cmdline").read_bytes()
            return re.search(rb"process_app[\0 ]fleet-plant[\0 ]", title) is not None
        except OSError:
            return False
    return [child for child in _descendants(pid) if is_plant(child)]


@pytest.mark.integration
@pytest.mark.lockstep
def test_a_point_that_fails_on_a_worker_writes_nothing_and_ends_the_sweep(scheduler, tmp_path):
    """A fleet point of the distributed backend, its plant worker killed on the cluster's worker: the
    point's ``ncs run`` fails, and the sweep ends with that failure, keeping none of the point's files."""
    out = tmp_path / "sw"
    sweep = _ncs("sweep", "fleet.robots=2", "--backend", "distributed", "--duration", "400", "--scheduler", scheduler,
                 "--out", out)
    try:
        with distributed.Client(scheduler, timeout=30, set_as_default=False) as client:
            workers = client.run(os.getpid)
            victims: list[int] = []

            def a_plant() -> bool:
                victims[:] = [plant for pid in workers.values() for plant in _plants_below(pid)]
                return bool(victims) or sweep.poll() is not None
            _wait_for("the point's plant worker on a worker", a_plant)
            for plant in victims:
                os.kill(plant, signal.SIGKILL)
        _, err = sweep.communicate(timeout=120)
    finally:
        stop_all([sweep])
    assert victims, err
    assert sweep.returncode == 1, err
    # One error line, then the tail of the dead process's log, which holds lines once it got as far as
    # logging them (on a loaded machine it says "ready" before it is killed; CI failed on that line).
    line, *tail = err.strip().splitlines()
    dead = re.search(r"process '(plant-w[01])'", line)
    assert dead and all(extra.startswith(f"  {dead.group(1)}: ") for extra in tail), err
    assert line.startswith("error: run "), line
    assert "expected exit code 0, got 1" in line and re.search(r"process 'plant-w[01]' \(pid \d+\) died", line), line
    assert line.endswith("; its files on the cluster's worker are removed"), line  # not a folder that is gone
    assert [p.name for p in out.iterdir()] == ["sweep_spec.json"]


def _wait_for(what: str, condition, timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, f"expected {what} within {timeout_s} s"
        time.sleep(0.05)


@pytest.mark.integration
@pytest.mark.lockstep
def test_a_worker_killed_mid_point_costs_a_rerun_not_a_record(scheduler, tmp_path):
    out = tmp_path / "sw"
    sweep = _ncs("sweep", "alpha=0.1,0.3", "--duration", "60", "--scheduler", scheduler, "--out", out, "--json")
    try:
        with distributed.Client(scheduler, timeout=30, set_as_default=False) as client:
            def busy() -> dict:
                return {w: keys for w, keys in client.processing().items() if any("ncs-point" in k for k in keys)}
            _wait_for("a point running on a worker", busy)
            victim = next(iter(busy()))
            os.kill(client.run(os.getpid, workers=[victim])[victim], signal.SIGKILL)
        stdout, err = sweep.communicate(timeout=180)
    finally:
        stop_all([sweep])
    assert sweep.returncode == 0, err
    payload = json.loads(stdout)
    assert len(payload["ran"]) == 2 and all((out / r / "summary.json").is_file() for r in payload["ran"])


@pytest.mark.integration
@pytest.mark.lockstep
def test_ctrl_c_leaves_finished_points_only_and_a_resume_runs_the_rest(scheduler, tmp_path):
    out = tmp_path / "sw"
    sweep = _ncs("sweep", "alpha=0.1,0.3", "epsilon=0.3,0.5", "--duration", "100", "--scheduler", scheduler,
                 "--out", out)
    try:
        _wait_for("a finished point", lambda: (out.is_dir() and _run_dirs(out)) or sweep.poll() is not None)
        sweep.send_signal(signal.SIGINT)
        sweep.communicate(timeout=60)
    finally:
        stop_all([sweep])
    assert sweep.returncode == 130
    finished = sorted(_run_dirs(out))
    # Nothing half-written: every folder is a finished run (none hidden left over).
    assert finished and sorted(p.name for p in out.iterdir() if p.is_dir()) == finished
    resumed = _sweep("--resume", out, "--scheduler", scheduler)
    assert sorted(resumed["skipped"]) == finished and len(resumed["ran"]) == 4 - len(finished)


@pytest.mark.parametrize("text", ["foo", "127.0.0.1:8786", "tcp://127.0.0.1", "tcp://127.0.0.1:0",
                                  "tcp://127.0.0.1:65536", "tls://127.0.0.1:8786", "tcp://:8786", "tcp://a b:1"])
def test_a_malformed_scheduler_address_is_refused(text):
    with pytest.raises(ClusterError, match=r"--scheduler: expected a Dask scheduler address tcp://HOST:PORT .*, got "
                                           + repr(text).replace("[", r"\[")):
        parse_scheduler(text)


@pytest.mark.parametrize("text", ["tcp://127.0.0.1:8786", "tcp://head-node.lab:8786", "tcp://[::1]:8786"])
def test_well_formed_scheduler_addresses_are_taken_as_given(text):
    assert parse_scheduler(text) == text


def test_a_scheduler_port_that_refuses_is_named_at_once():
    """Before: Dask retried the refused port until its timeout (10 s by default), then said it timed out."""
    address = f"tcp://127.0.0.1:{free_port()}"
    with pytest.raises(ClusterError, match=rf"expected a Dask scheduler answering at tcp://HOST:PORT within 30 s, "
                                           rf"got '{address}' \(Connection refused\)$"), connect(address, timeout_s=30):
        pass


def test_a_port_that_takes_the_connection_but_says_nothing_is_named_within_the_timeout():
    """Before: Dask's client waited for the handshake for ever."""
    with socket.socket() as silent:  # listens, never speaks Dask's protocol
        silent.bind(("127.0.0.1", 0))
        silent.listen()
        address = f"tcp://127.0.0.1:{silent.getsockname()[1]}"
        with pytest.raises(ClusterError, match=rf"expected a Dask scheduler answering at tcp://HOST:PORT within 1 s, "
                                               rf"got '{address}' \(no answer\)$"), connect(address, timeout_s=1):
            pass


def _main(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], *args: object) -> tuple[int, str]:
    """``ncs ARGS…`` as the program runs it (one-line errors): its exit code and its stderr."""
    monkeypatch.setenv("COLUMNS", "400")
    with pytest.raises(SystemExit) as exited:
        main([str(a) for a in args])
    return exited.value.code, capsys.readouterr().err


@pytest.mark.parametrize("args, pattern", [
    (["--scheduler", "foo"], r"^error: --scheduler: expected a Dask scheduler address tcp://HOST:PORT .*got 'foo'$"),
    (["--scheduler", "tcp://127.0.0.1:8786", "--jobs", "2"], r"^error: --jobs: expected none with --scheduler"),
])
def test_bad_scheduler_options_end_in_one_line_and_write_nothing(monkeypatch, capsys, tmp_path, args, pattern):
    code, err = _main(monkeypatch, capsys, "sweep", "alpha=0.1", "--duration", "1", "--out", tmp_path / "sw", *args)
    assert code == 2
    (line,) = err.strip().splitlines()
    assert re.search(pattern, line), line
    assert not (tmp_path / "sw").exists()


def test_without_dask_installed_the_error_names_the_pip_command(monkeypatch, capsys, tmp_path):
    monkeypatch.setitem(sys.modules, "distributed", None)  # what import finds when the extra is not installed
    code, err = _main(monkeypatch, capsys, "sweep", "alpha=0.1", "--out", tmp_path / "sw",
                      "--scheduler", "tcp://127.0.0.1:8786")
    assert code == 2
    (line,) = err.strip().splitlines()
    assert line.startswith("error: --scheduler: expected Dask distributed installed "
                           "(pip install 'zenoh-ncs-testbed[dask]'), got "), line
    assert not (tmp_path / "sw").exists()


@pytest.mark.parametrize("name", ["/etc/passwd", "../outside", "a/../../b", "", "a\\b"])
def test_file_names_from_a_worker_stay_inside_the_run_directory(tmp_path, name):
    with pytest.raises(ProcessFailure, match="expected file names inside the run directory from the worker"):
        unpack_dir({"trace.csv": b"t\n", name: b"x"}, tmp_path / "run")
    assert not (tmp_path / "run").exists()


@pytest.mark.integration
def test_bench_cluster_sweep_against_the_local_pool(benchmark, scheduler, tmp_path):
    """16 points of 50 s (α × ε × both triggers): the two loopback workers against ``--jobs 2``, as a ratio.

    Skipped in the normal suite; ``pytest tests/test_sweep_dask.py --benchmark-only -s`` prints it.
    The workers are warm (started once), the local pool spawns its two processes per sweep.
    """
    spec = SweepSpec((parse_axis("alpha=0.05,0.1,0.2,0.3"), parse_axis("epsilon=0.2,0.4")), ("event", "time"), (0,))
    with connect(scheduler) as client:
        remote = benchmark.pedantic(lambda: run_sweep(spec, tmp_path / "remote", 0, client=client), rounds=1)
    remote_s = benchmark.stats.stats.min
    started = time.perf_counter()
    local = run_sweep(spec, tmp_path / "local", 2)
    local_s = time.perf_counter() - started
    assert len(remote.ran) == len(local.ran) == 16
    print(f"\n16-point sweep: local pool (--jobs 2) {local_s:.2f} s, 2 Dask workers on loopback {remote_s:.2f} s, "
          f"ratio cluster/local {remote_s / local_s:.2f}")
