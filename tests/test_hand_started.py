"""Integration tests: processes started by hand, collected by ``ncs start``; Ctrl-C on ``ncs run``."""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ncs.experiments.rundir import last_row
from ncs.runtime.session import free_port
from tests.cli_helpers import ncs_env

pytestmark = pytest.mark.integration
ROOT = Path(__file__).resolve().parent.parent
ROLES = ("relay", "controller", "plant", "monitor")


def readme_recipe() -> list[str]:
    """The command lines of the README's "Starting processes by hand" block, comments dropped."""
    text = (ROOT / "README.md").read_text()
    section = text[text.index("### Starting processes by hand"):]
    block = re.search(r"```bash\n(.*?)```", section, re.S)
    assert block is not None
    lines = [line.split("#", 1)[0].strip() for line in block.group(1).splitlines()]
    return [line for line in lines if line]


def on_loopback(line: str, port: int) -> str:
    """The README's line with every host on loopback: HOST_A and 0.0.0.0 are 127.0.0.1, at ``port``."""
    return line.replace("HOST_A:7447", f"127.0.0.1:{port}").replace("0.0.0.0:7447", f"127.0.0.1:{port}")


@pytest.mark.lockstep  # the recipe's run is lockstep: no wall clock bounds it, so it may run beside others
def test_the_readme_recipe_runs_end_to_end_on_loopback(tmp_path: Path) -> None:
    lines = readme_recipe()
    roles = [next((r for r in ROLES if line.startswith(f"ncs {r} ")), None) for line in lines]
    assert [r for r in roles if r] == ["relay", "controller", "plant", "monitor"]
    assert all("--config scenario.toml" in line for line, role in zip(lines, roles, strict=True) if role)
    port = free_port()
    background: dict[str, subprocess.Popen] = {}
    env = ncs_env()
    try:
        for line, role in zip(lines, roles, strict=True):
            command = on_loopback(line, port)
            if role is not None:
                # Each host's process in a terminal of its own: here, in the background.
                background[role] = subprocess.Popen(command, shell=True, cwd=tmp_path, env=env, text=True,
                                                    stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
                continue
            done = subprocess.run(command, shell=True, cwd=tmp_path, env=env, capture_output=True, text=True,
                                  timeout=240)
            assert done.returncode == 0, f"{command}\n{done.stdout}\n{done.stderr}"
            assert "Traceback" not in done.stdout + done.stderr
        outputs = {role: child.communicate(timeout=60)[0] for role, child in background.items()}
    finally:
        for child in background.values():
            if child.poll() is None:
                child.kill()
                child.wait()
    for role, child in background.items():
        assert child.returncode == 0, f"{role}:\n{outputs[role]}"
        assert f"{role} (pid {child.pid}" in outputs[role] or "done" in outputs[role]
    run = tmp_path / "runs" / "demo"
    summary = json.loads((run / "summary.json").read_text())
    assert summary["run_id"] == "demo" and summary["kind"] == "run" and summary["duration_s"] == 20.0
    assert summary["n_samples"] == 2001 and summary["n_updates"] > 0
    for direction in ("uplink", "downlink"):
        assert summary["links"][direction]["monitor"]["sent"] == summary["links"][direction]["relay"]["sent"]
    assert json.loads((run / "status.json").read_text())["state"] == "finished"
    for name in ("trace.csv", "config.toml", "relay_report.json", "monitor_report.json", "fig4.png"):
        assert (run / name).is_file(), name


def test_a_lone_process_and_ncs_start_say_whom_they_wait_for(tmp_path: Path) -> None:
    port = free_port()
    env = ncs_env()
    subprocess.run(["ncs", "keygen", "lone.key"], cwd=tmp_path, env=env, check=True, capture_output=True)
    relay = subprocess.Popen(["ncs", "relay", "--run-id", "lone", "--key-file", "lone.key", "--listen",
                              f"tcp/127.0.0.1:{port}", "--out", "relay", "--wait", "7"], cwd=tmp_path, env=env,
                             text=True, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        start = subprocess.run(["ncs", "start", "--run-id", "lone", "--key-file", "lone.key", "--connect",
                                f"tcp/127.0.0.1:{port}", "--wait", "6"], cwd=tmp_path, env=env, capture_output=True,
                               text=True, timeout=60)
        relay_out = relay.communicate(timeout=30)[0]
    finally:
        if relay.poll() is None:
            relay.kill()
            relay.wait()
    assert re.search(r"relay: waiting for controller, monitor, plant on ncs/lone/", relay_out), relay_out
    assert relay.returncode == 1 and "error: relay: expected peers controller, monitor, plant" in relay_out
    assert re.search(r"ncs start: waiting for relay, controller, monitor, plant \(relay connected", start.stderr), \
        start.stderr
    assert start.returncode == 1, start.stderr
    last = start.stderr.strip().splitlines()[-1]
    assert last.startswith("error: ") and "waiting for every process to be ready" in last
    assert "Traceback" not in start.stderr + relay_out
    # It never started: nothing is kept, so the same ncs start may be given again once the others are up.
    assert "the run never started, so ncs start took back what it wrote in runs/lone" in last
    assert not (tmp_path / "runs" / "lone").exists()


def test_ctrl_c_exits_130_and_marks_the_run_interrupted(tmp_path: Path) -> None:
    out = tmp_path / "runs" / "long"
    child = subprocess.Popen([sys.executable, "-m", "ncs.cli.app", "run", "--trigger", "time", "--out", str(out)],
                             cwd=tmp_path, env=ncs_env(), text=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 60
    while not (out / "plant_trace.csv").is_file() or (out / "plant_trace.csv").stat().st_size < 20_000:
        assert time.monotonic() < deadline and child.poll() is None, child.communicate()
        time.sleep(0.1)
    child.send_signal(signal.SIGINT)
    _, stderr = child.communicate(timeout=30)
    assert child.returncode == 130, stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    # It says where the run stopped (the plant's trace, complete rows only) and where its files are.
    stopped = re.fullmatch(r"error: interrupted by signal 2 \(SIGINT, Ctrl-C\): its trace ends at t = ([\d.]+) s; "
                           r"what it wrote is in (.+) \(ncs show long\)", lines[0])
    assert stopped, lines[0]
    assert Path(stopped[2]) == out
    assert float(stopped[1]) == pytest.approx(float(last_row(out / "plant_trace.csv")["t"]), abs=0.005)
    status = json.loads((out / "status.json").read_text())
    assert status["state"] == "interrupted" and status["clock"] == "lockstep"
    assert status["detail"] == lines[0].removeprefix("error: ")
    assert not (out / "summary.json").exists()
    listing = subprocess.run(["ncs", "ls", "--all", "--json"], cwd=tmp_path, env=ncs_env(), capture_output=True,
                             text=True, check=True)
    entry = {e["id"]: e for e in json.loads(listing.stdout)["runs"]}["long"]
    assert entry["state"] == "interrupted"
    shown = subprocess.run(["ncs", "show", "long"], cwd=tmp_path, env=ncs_env(), capture_output=True, text=True,
                           check=True).stdout
    assert "run long was interrupted" in shown and re.search(r"plant_trace\.csv ends at t = [\d.]+ s", shown)
    leftovers = subprocess.run(["pgrep", "-af", str(out)], capture_output=True, text=True).stdout
    assert not [line for line in leftovers.splitlines() if "pgrep" not in line]


def test_an_interrupted_compare_says_where_each_side_stopped(tmp_path: Path) -> None:
    out = tmp_path / "runs" / "cut"
    child = subprocess.Popen([sys.executable, "-m", "ncs.cli.app", "compare", "--duration", "30", "--out", str(out)],
                             cwd=tmp_path, env=ncs_env(), text=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 90
    trace = out / "time" / "plant_trace.csv"
    while not trace.is_file() or trace.stat().st_size < 20_000:  # the event side done, the time side under way
        assert time.monotonic() < deadline and child.poll() is None, child.communicate()
        time.sleep(0.1)
    child.send_signal(signal.SIGINT)
    _, stderr = child.communicate(timeout=30)
    assert child.returncode == 130, stderr
    assert re.fullmatch(r"error: interrupted by signal 2 \(SIGINT, Ctrl-C\): in its time run, its trace ends at "
                        r"t = [\d.]+ s; what it wrote is in .+/runs/cut \(ncs show cut\)", stderr.strip()), stderr
    shown = subprocess.run([sys.executable, "-m", "ncs.cli.app", "show", str(out)], cwd=tmp_path,
                           env={**ncs_env(), "COLUMNS": "400"}, capture_output=True, text=True, timeout=60)
    assert shown.returncode == 0, shown.stderr
    lines = shown.stdout.splitlines()
    assert lines[0].startswith("compare cut interrupted, unfinished: interrupted by signal 2"), shown.stdout
    assert re.match(r"  event: finished, N_up \d+, IAE_ss [\d.]+ ‖e‖·s$", lines[1]), shown.stdout
    assert lines[2].startswith("  time: run cut/time was interrupted"), shown.stdout
    assert json.loads(subprocess.run([sys.executable, "-m", "ncs.cli.app", "show", str(out), "--json"],
                                     cwd=tmp_path, env=ncs_env(), capture_output=True, text=True,
                                     timeout=60).stdout)["finished"] is False
