"""A newcomer's path without tracebacks: one-line errors, help, run ids, statuses, file modes, figures."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import socket
import stat
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ncs.cli import output
from ncs.cli.app import app, main
from ncs.cli.errors import error_line
from ncs.cli.plot_commands import fig4_for
from ncs.config.loading import load_config
from ncs.core.errors import (
    ConfigError,
    ConstraintViolation,
    DivergenceError,
    Interrupted,
    ProcessFailure,
    RunIdInUse,
)
from ncs.experiments.figure_data import RunData, fig4_panels, pareto_panel
from ncs.experiments.plots import draw_panels
from ncs.experiments.rundir import (
    new_run_dir,
    read_status,
    recording_status,
    run_id_of_dir,
    trace_ends,
    write_status,
)
from ncs.loop.limits import BYTES_PER_SAMPLE, check_run_size, max_samples
from ncs.loop.tracefile import read_csv
from ncs.runtime.session import free_port
from tests.cli_helpers import RUNNER
from tests.cli_helpers import invoke_ok as _invoke

ANSI = re.compile(r"\x1b\[[0-9;?]*[A-Za-z]")


def _tree(root: Path) -> list[str]:
    return sorted(str(p.relative_to(root)) for p in root.rglob("*"))


def _main(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    """``ncs ARGS…`` as the installed command runs it: (exit code, stdout, stderr)."""
    monkeypatch.setenv("COLUMNS", "300")
    monkeypatch.delenv("NCS_DEBUG", raising=False)
    with pytest.raises(SystemExit) as exited:
        main(list(args))
    out, err = capsys.readouterr()
    return exited.value.code, out, err


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One finished run, made once for the module (a simulation per test was most of its time)."""
    made = tmp_path_factory.mktemp("finished") / "made"
    _invoke("simulate", "--duration", "0.5", "--out", made, "--json")
    return made


@pytest.fixture()
def in_tmp(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, finished_run: Path) -> Path:
    """Run in an empty directory holding one file (for paths under a file), a folder of the user's own,
    files that are not what they claim (binary TOML and key, a folder named .toml) and a copy of one
    finished run."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "a-file").write_text("x")
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("the user's own")
    (tmp_path / "binary.toml").write_bytes(b"\xff\xfe\x00[trigger]")
    (tmp_path / "folder.toml").mkdir()
    (tmp_path / "binary.key").write_bytes(b"\xff\x00\x13\x37\x99")
    (tmp_path / "binary.key").chmod(0o600)
    (tmp_path / "seed0.json").write_text('{"seed": 0, "uplink": [], "downlink": []}')
    (tmp_path / "bad.json5").write_text("{bad")
    (tmp_path / "port.json5").write_text('{listen: {endpoints: ["tcp/127.0.0.1:99999"]}}')
    (tmp_path / "override.toml").write_text("[fleet]\nrobots = 3\n[fleet.robot.r1]\ntrigger = 5\n")
    (tmp_path / "date.toml").write_text("duration = 1979-05-27\n")
    (tmp_path / "huge.toml").write_text("[fleet]\nrobots = 2\n[fleet.robot.r1.controller]\nepsilon = -1e400\n")
    (tmp_path / "infarr.toml").write_text("[plant]\ninitial_error = [0.2, 0.2, inf]\n")
    (tmp_path / "loop").symlink_to(tmp_path / "loop")  # links that lead nowhere
    (tmp_path / "dangling").symlink_to(tmp_path / "no-such-target")
    shutil.copytree(finished_run, tmp_path / "runs" / "made")
    shutil.copytree(finished_run, tmp_path / "runs" / "untraced")
    (tmp_path / "runs" / "untraced" / "trace.csv").unlink()
    (tmp_path / "fl" / "robots" / "r1").mkdir(parents=True)  # a fleet run's robot folder (no summary of its own)
    (tmp_path / "fl" / "summary.json").write_text("{}")
    return tmp_path


# (args, exit code, message pattern): every bad value ends as one line, exit 2, nothing started or written.
BAD = [
    # Found by a careless-input helper (round 3): each wrote a file, ran, or waited before.
    (["simulate", "--config", "date.toml"], 2, r"^error: duration: expected a number, got 1979-05-27$"),  # (as TOML)
    (["simulate", "--set", "dt=1e400"], 2, r"^error: dt: expected a number within ±1\.8e308, got 1e400$"),  # (inf)
    # Found by a careless-input helper (round 4): non-finite numbers inside arrays ran, crashed (table,
    # plot-fig5: exit 1) or left folders behind; 1e400 in an array, an inline table or a sweep read as inf.
    (["config", "show", "--config", "infarr.toml"], 2,
     r"^error: plant\.initial_error\[2\]: expected a finite value, got inf$"),
    (["table", "--seeds", "1", "--duration", "1", "--set", "plant.initial_error=[0,0,inf]", "--out", "t7"], 2,
     r"^error: plant\.initial_error\[2\]: expected a finite value, got inf$"),
    (["plot-fig5", "--duration", "1", "--set", "plant.initial_error=[0,0,nan]", "--out", "f8"], 2,
     r"^error: plant\.initial_error\[2\]: expected a finite value, got nan$"),
    (["sweep", "alpha=0.1,0.2", "--duration", "1", "--set", "controller.rbf_centres=[inf]", "--out", "sw1"], 2,
     r"^error: controller\.rbf_centres\[0\]: expected a finite value, got inf$"),
    (["simulate", "--set", "plant.initial_error=[1e400,0,0]"], 2,
     r"^error: plant\.initial_error\[0\]: expected a number within ±1\.8e308, got 1e400$"),
    (["simulate", "--set", "network.uplink={delay=1e400}"], 2,
     r"^error: network\.uplink\.delay: expected a number within ±1\.8e308, got 1e400$"),
    (["sweep", "alpha=0.1,1e400", "--duration", "1", "--out", "sw2"], 2,
     r"^error: sweep parameter trigger\.alpha: expected a number within ±1\.8e308, got 1e400$"),
    # An empty path was read as the working folder: "got '.', a directory" of what was typed as ''.
    (["simulate", "--config", ""], 2, r"^error: --config: expected a file's path, got ''$"),
    (["run", "--key-file", "", "--out", "k1"], 2, r"^error: --key-file: expected a file's path, got ''$"),
    (["run", "--replay-fates", " ", "--out", "k2"], 2, r"^error: --replay-fates: expected a file's path, got ' '$"),
    (["relay", "--zenoh-config", ""], 2, r"^error: --zenoh-config: expected a file's path, got ''$"),
    (["keygen", ""], 2, r"^error: FILE: expected a file's path, got ''$"),
    (["ls", ""], 2, r"^error: DIR: expected a folder's path, got ''$"),
    (["sweep", "alpha=0.1", "--format", "svg", "--out", "sw3"], 2,
     r"^error: --format: expected it with --plot, which draws the figures it names, got 'svg' without --plot$"),
    (["plot", "a-file"], 2, r"^error: RUN: expected a run directory or an id listed by ncs ls, got 'a-file', a file, "
                            r"not a directory$"),
    (["simulate", "--config", "huge.toml"], 2,  # named inf by the scenario's checks before
     r"^error: --config huge\.toml: fleet\.robot\.r1\.controller\.epsilon: expected a number within ±1\.8e308, "
     r"got -1e400$"),
    (["sweep", "duration=1,2", "--duration", "2", "--out", "sw2"], 2,  # (named neither key nor value)
     r"^error: sweep: expected distinct runs, got the same configuration twice: duration=1 event and duration=2 "
     r"event, seed 0 \(a repeated value, a parameter that changes nothing, or an option that overrides an axis\)$"),
    (["simulate", "--duration", "1", "--profile", "wifi-good", "--set", "network.profile=lte"], 2,  # (--set won)
     r"^error: --profile and --set network\.profile: expected one of them, got both \(--profile wifi-good, "
     r"--set network\.profile=lte\)$"),
    (["run", "--trigger", "time", "--set", "trigger.kind=event", "--out", "r"], 2,  # (--trigger won)
     r"^error: --trigger and --set trigger\.kind: expected one of them, got both"),
    (["simulate", "--duration", "1", "--set", "controller.epsilon=1e-320"], 2,  # (numpy's overflow warning mid-run)
     r"^error: controller\.epsilon: expected a finite width >= 1e-12, got 1e-320$"),
    (["simulate", "--duration", "1", "--out", "loop/x"], 2, r"^error: --out: expected a directory that can be "
     r"created, got 'loop/x' \(loop is a symbolic link that leads nowhere: a loop, or a missing target\)$"),
    (["run", "--duration", "1", "--out", "dangling"], 2, r"--out: expected a directory that can be created, got "
     r"'dangling' \(dangling is a symbolic link that leads nowhere"),
    (["compare", "--duration", "1", "--out", "loop"], 2, r"--out: expected a directory that can be created, got "
     r"'loop' \(loop is a symbolic link"),
    (["table", "--seeds", "1", "--duration", "1", "--set", "controller.law=kanayama", "--out", "t"], 2,
     r"^error: controller\.law: expected smc or cl_smc for Table I \(its rows are both\), got 'kanayama'$"),
    (["start", "--run-id", "x", "--insecure", "--connect", "tcp/127.0.0.1:1", "--robots", "2",
      "--robots-per-process", "3", "--out", "s"], 2,
     r"^error: --robots-per-process: expected at most 2 \(the fleet's robots\), got 3$"),
    (["start", "--run-id", "x", "--insecure", "--connect", "tcp/127.0.0.1:1", "--robots-per-process", "2",
      "--out", "s"], 2, r"^error: --robots-per-process: expected at most 1 \(the fleet's robots\), got 2$"),
    (["fleet-plant", "--run-id", "x", "--insecure", "--connect", "tcp/127.0.0.1:1", "--robots", "0,1", "--worker",
      "5", "--set", "fleet.robots=4", "--out", "w"], 2, r"^error: --worker: expected worker 0 for robots \[0, 1\]"),
    (["fleet-controller", "--run-id", "x", "--insecure", "--connect", "tcp/127.0.0.1:1", "--robots", "2,3",
      "--worker", "0", "--set", "fleet.robots=4", "--out", "w"], 2,
     r"^error: --worker: expected worker 1 for robots \[2, 3\]"),
    # --out where nothing can be written
    (["simulate", "--out", "/proc/x", "--duration", "1"], 2, r"--out: expected a directory that can be written, "
                                                             r"got '/proc/x'"),
    (["simulate", "--out", "a-file/x"], 2, r"--out: expected a directory that can be created, got 'a-file/x' "
                                           r"\(a-file is a file\)"),
    (["run", "--out", "/proc/x"], 2, r"--out: expected a directory that can be written, got '/proc/x'"),
    (["run", "--out", "a-file/x"], 2, r"--out: expected a directory that can be created"),
    # --out into the user's own files, or a path no file system takes
    (["run", "--out", "mine"], 2, r"--out: expected a new or empty directory, or an earlier run's, got 'mine', "
                                  r"which holds files that are not a run's"),
    (["run", "--out", "mine", "--force"], 2, r"--out: expected a new or empty directory, or an earlier run's"),
    (["simulate", "--out", "."], 2, r"--out: expected a new or empty directory, or an earlier run's, got '\.'"),
    (["compare", "--out", "runs"], 2, r"--out: expected a new or empty directory, or an earlier run's, got 'runs'"),
    (["run", "--out", "runs/" + "a" * 300], 2, r"--out: expected names of at most 255 bytes in the path, got one "
                                               r"of 300"),
    (["compare", "--out", "/proc/x"], 2, r"--out: expected a directory that can be written"),
    (["table", "--seeds", "1", "--duration", "1", "--out", "/proc/x"], 2, r"--out: expected a directory that"),
    (["plot", "made", "--out", "/proc/x"], 2, r"--out: expected a directory that can be written"),
    # (before: '' was the working folder, written into; a newline made a folder no listing shows plainly)
    (["simulate", "--out", ""], 2, r"^error: --out: expected a folder's path, got ''$"),
    (["sweep", "alpha=0.1", "--out", " "], 2, r"^error: --out: expected a folder's path, got ' '$"),
    (["run", "--out", "new\nline"], 2,
     r"^error: --out: expected a folder's path without control characters \(a newline, a tab\), got 'new\\nline'$"),
    (["plant", "--run-id", "x", "--out", ""], 2, r"^error: --out: expected a folder's path, got ''$"),
    # (before: the failed start was left in runs/demo, and the corrected command refused to collect into it)
    (["start", "--run-id", "demo", "--key-file", "nowhere.key", "--connect", "tcp/127.0.0.1:7999"], 2,
     r"^error: --key-file: expected a readable key file, got nowhere\.key"),
    # (before: it waited --wait for processes that could never join: its key was its own)
    (["start", "--run-id", "demo", "--connect", "tcp/127.0.0.1:7999"], 2,
     r"^error: --key-file: expected the run's key file .*or --insecure"),
    (["start", "--run-id", "demo", "--insecure", "--zenoh-config", "bad.json5", "--connect", "tcp/127.0.0.1:7999"], 2,
     r"^error: --zenoh-config: expected a Zenoh configuration file \(JSON5\)"),
    # (before: Zenoh's "No peer specified and multicast scouting deactivated!", exit 1, after the run's start)
    (["run", "--mode", "client"], 2, r"^error: --connect: expected the endpoint of a router to connect to in client "
                                     r"mode \(--mode client\), got none$"),
    (["plant", "--run-id", "x", "--insecure", "--mode", "client", "--out", "new"], 2,
     r"^error: --connect: expected the endpoint of a router"),
    (["table", "--seeds", "100000000000000000000"], 2,  # (before: an OverflowError reported as a bug)
     r"^error: --seeds: expected an integer from 1 to 10000, got '100000000000000000000'$"),
    (["sweep", "alpha=0.1", "--seeds", "10000000000"], 2,  # (before: the seeds were made first, filling the memory)
     r"^error: --seeds: expected at most 10000 seeds, got 10000000000 from '10000000000'$"),
    (["start", "--run-id", "demo", "--insecure", "--connect", "tcp/127.0.0.1:7999", "--wait", "1e300"], 2,
     r"^error: --wait: expected a number of seconds > 0 and at most 86400 \(a day\), got '1e300'$"),
    # (before: Zenoh's "invalid port value", exit 1, after the start; "Can not create a new TCP listener")
    (["run", "--zenoh-config", "port.json5"], 2, r"^error: --zenoh-config port\.json5: listen/endpoints: expected "
                                                 r"<proto>/<host>:<port>.*got 'tcp/127\.0\.0\.1:99999'$"),
    (["run", "--listen", "tcp/127.0.0.1:7447", "--listen", "tcp/127.0.0.1:7447"], 2,
     r"^error: --listen: expected each endpoint once, got 'tcp/127\.0\.0\.1:7447' 2 times$"),
    # (before: "fleet.robot.r1.trigger.str: expected a string", a name of pydantic's)
    (["simulate", "--config", "override.toml"], 2, r"^error: fleet\.robot\.r1\.trigger: expected a trigger kind such "
                                                   r"as \"time\" or a table of trigger keys, got 5$"),
    (["show", ""], 2, r"^error: RUN: expected a run directory or an id listed by ncs ls, got ''$"),  # (was: got .)
    (["plot", ""], 2, r"^error: RUN: expected a run directory or an id listed by ncs ls, got ''$"),
    (["plot", "made", "--out", "a-file/x"], 2, r"--out: expected a directory that can be created"),
    (["plot-fig5", "--out", "/proc/x"], 2, r"--out: expected a directory that can be written"),
    (["sweep", "alpha=0.1", "--out", "/proc/x"], 2, r"--out: expected a directory that can be written"),
    (["baseline", "--out", "/proc/x"], 2, r"--out: expected a directory that can be written"),
    (["plant", "--run-id", "x", "--out", "a-file/x"], 2, r"--out: expected a directory that can be created"),
    # seeds
    (["simulate", "--seed", "-1"], 2, r"--seed: expected an integer ≥ 0, got '-1'"),
    (["run", "--seed", "-1"], 2, r"--seed: expected an integer ≥ 0, got '-1'"),
    (["compare", "--seed", "-1"], 2, r"--seed: expected an integer ≥ 0, got '-1'"),
    (["plant", "--run-id", "x", "--seed", "-1"], 2, r"--seed: expected an integer ≥ 0, got '-1'"),
    (["simulate", "--seed", "abc"], 2, r"--seed: expected an integer ≥ 0, got 'abc'"),
    (["table", "--seeds", "0"], 2, r"--seeds: expected an integer from 1 to 10000, got '0'"),
    (["table", "--seeds", "-2"], 2, r"--seeds: expected an integer from 1 to 10000, got '-2'"),
    (["sweep", "alpha=0.1", "--seeds", "0"], 2, r"--seeds: expected N, A-B or a,b,c .*got '0'"),
    (["sweep", "alpha=0.1", "--seeds", "-1,2"], 2, r"--seeds: expected N, A-B or a,b,c .*got '-1,2'"),
    # durations and the memory limit
    (["simulate", "--duration", "1e9"], 2, r"--duration \(duration\): expected at most [\d.e+]+ s at dt = 0\.01 s "
                                           r"here \(\d+ samples: a run needs about 4 kB .*got 1e\+09 s"),
    (["run", "--duration", "1e9"], 2, r"--duration \(duration\): expected at most .* got 1e\+09 s"),
    (["compare", "--duration", "1e9"], 2, r"--duration \(duration\): expected at most"),
    (["plant", "--run-id", "x", "--set", "duration=1e9"], 2, r"--duration \(duration\): expected at most"),
    (["sweep", "alpha=0.1", "--duration", "1e9"], 2, r"--duration \(duration\): expected at most"),
    (["simulate", "--duration", "abc"], 2, r"--duration: expected a number of seconds > 0, e\.g\. 50 or 2\.5, "
                                           r"got 'abc'"),
    (["simulate", "--duration", "-1"], 2, r"--duration: expected a number of seconds > 0.*got '-1'"),
    (["simulate", "--duration", "0"], 2, r"--duration: expected a number of seconds > 0.*got '0'"),
    (["simulate", "--duration", "nan"], 2, r"--duration: expected a number of seconds > 0.*got 'nan'"),
    (["simulate", "--duration", "inf"], 2, r"--duration: expected a number of seconds > 0.*got 'inf'"),
    (["simulate", "--duration", "0.005"], 2, r"--duration \(duration\): expected at least one step of dt = 0\.01 s, "
                                             r"got 0\.005$"),
    (["simulate", "--duration", "0.015"], 2, r"--duration \(duration\): expected a whole number of dt"),
    # (before: an OverflowError reported as a bug, exit 1)
    (["simulate", "--duration", "1e308"], 2, r"--duration \(duration\): expected at most 1e\+12 steps of dt = 0\.01 s, "
                                             r"got 1e\+308$"),
    (["config", "show", "--duration", "1e308"], 2, r"--duration \(duration\): expected at most 1e\+12 steps"),
    # (before: accepted, a run of one sample whose summary said 50 s)
    (["simulate", "--set", "trigger..alpha=1"], 2,  # (before: "trigger: unknown key", of a key never typed)
     r"^error: --set trigger\.\.alpha: expected a key or a dotted key such as trigger\.alpha, got 'trigger\.\.alpha'$"),
    (["simulate", "--set", "dt=1e308"], 2, r"duration: expected at least one step of dt = 1e\+308 s, got 50\.0$"),
    (["simulate", "--set", "dt=1e-300"], 2, r"duration: expected at most 1e\+12 steps of dt = 1e-300 s, got 50\.0$"),
    # (before: "unexpected ValueError: math domain error", exit 1, and the run's files left; a robot at infinity)
    (["simulate", "--set", "fleet.robots=3", "--set", "fleet.phase_step=1e308"], 2,
     r"^error: fleet\.phase_step: expected an angle in \[-2π, 2π\] rad, got 1e\+308$"),
    (["simulate", "--set", "fleet.robots=3", "--set", "fleet.spacing=1e308"], 2,
     r"^error: fleet\.spacing: expected a distance in \[0, 1e\+06\] m, got 1e\+308$"),
    # (before: accepted, a run that crawled for ever)
    (["simulate", "--set", "plant.substeps=100000000"], 2,
     r"plant\.substeps: expected an integer from 1 to 1000, got 100000000$"),
    # other counts
    (["sweep", "alpha=0.1", "--jobs", "-3"], 2, r"--jobs: expected an integer ≥ 0, got '-3'"),
    (["baseline", "--max-period", "0"], 2, r"--max-period: expected an integer ≥ 1, got '0'"),
    (["baseline", "--patience", "-1"], 2, r"--patience: expected an integer ≥ 1, got '-1'"),
    (["relay", "--run-id", "x", "--wait", "0"], 2, r"--wait: expected a number of seconds > 0.*got '0'"),
    (["plant", "--run-id", "x", "--cpus", "abc"], 2, r"--cpus: expected CPU numbers like 0 or 0,1, got 'abc'$"),
    (["controller", "--run-id", "x", "--tx-cpus", "0,x"], 2,
     r"--tx-cpus: expected CPU numbers like 0 or 0,1, got '0,x'$"),
    (["relay", "--run-id", "x", "--tx-cpus", "9999"], 2, r"--tx-cpus: expected CPUs among \[[0-9, ]+\], got '9999'$"),
    # names
    (["simulate", "--trigger", "foo"], 2, r"--trigger: expected one of event, time, relative, periodic .*got 'foo'"),
    (["simulate", "--law", "pid"], 2, r"--law: expected one of cl_smc, smc, kanayama, got 'pid'"),
    (["simulate", "--profile", "mars"], 2, r"--profile: expected one of ideal, .*got 'mars'"),
    (["run", "--clock", "sometimes"], 2, r"--clock: expected one of lockstep, realtime, got 'sometimes'"),
    (["run", "--mode", "p2p"], 2, r"--mode: expected one of peer, client, router, got 'p2p'"),
    (["run", "--key-file", "nowhere.key"], 2, r"^error: --key-file: expected a readable key file, got nowhere\.key"),
    (["compare", "--key-file", "nowhere.key"], 2, r"^error: --key-file: expected a readable key file"),
    (["run", "--robots", "2", "--robots-per-process", "5"], 2,
     r"--robots-per-process: expected at most 2 \(the fleet's robots\), got 5"),
    (["compare", "--robots", "3", "--robots-per-process", "4"], 2,
     r"--robots-per-process: expected at most 3 \(the fleet's robots\), got 4"),
    (["run", "--robots-per-process", "5"], 2, r"--robots-per-process: expected at most 1 \(the fleet's robots\), "
                                              r"got 5"),
    (["run", "--fault-deadline", "abc"], 2, r"--fault-deadline: expected a number of seconds > 0, e\.g\. 50 or 2\.5, "
                                            r"got 'abc'"),
    (["run", "--failsafe", "brake"], 2, r"--failsafe: expected one of hold, zero, stop, got 'brake'"),
    (["run", "--on-fault", "ignore"], 2, r"--on-fault: expected one of continue, fail, got 'ignore'"),
    (["run", "--robots", "100000"], 2,
     r"^error: --robots \(fleet\.robots\): expected at most 1000 robots, got 100000$"),
    (["run", "--connect", "nowhere"], 2, r"^error: --connect: expected <proto>/<host>:<port>.*got 'nowhere'$"),
    (["run", "--listen", "tcp/127.0.0.1:99999"], 2,
     r"^error: --listen: expected <proto>/<host>:<port>.*got 'tcp/127\.0\.0\.1:99999'$"),
    (["router", "--listen", "tcpx/127.0.0.1:7447"], 2,
     r"^error: --listen: expected .*\(proto one of tcp, udp, tls, quic, ws\)"),
    (["router", "--listen", "tcp/999.0.0.1:7447"], 2, r"^error: --listen: expected .*got 'tcp/999\.0\.0\.1:7447'$"),
    (["plant", "--run-id", "a/b"], 2, r"--run-id: expected letters, digits, '-' or '_' .*got 'a/b'"),
    (["sweep", "alpha=0.1", "--trigger", "sometimes"], 2, r"--trigger: expected one of event, time, both"),
    (["sweep", "alpha=0.1", "--backend", "cloud"], 2, r"--backend: expected one of simulate, distributed"),
    (["plot", "made", "--format", "gif"], 2, r"--format: expected a comma-separated subset of png, svg, got 'gif'"),
    # (before: "finished, but its summary is missing", of a run whose trace is what is missing)
    (["plot", "untraced"], 2, r"^error: RUN: expected a run with its trace to plot, got untraced, whose summary\.json "
                              r"is there but not its trace\.csv$"),
    # network values
    (["simulate", "--delay", "abc"], 2, r'--delay: expected a duration like "20ms", got "abc"'),
    (["fleet-plant", "--run-id", "x", "--robots", "0", "--out", "/proc/x"], 2,
     r"^error: --out: expected a directory that can be written, got '/proc/x'"),
    (["fleet-monitor", "--run-id", "x", "--out", "/proc/x"], 2,
     r"^error: --out: expected a directory that can be written"),
    # (before: each left its --out folder behind, made before the session refused its options)
    (["plant", "--run-id", "x", "--out", "new"], 2, r"^error: --key-file: expected the run's key file"),
    (["relay", "--run-id", "x", "--key-file", "nowhere.key", "--out", "new"], 2,
     r"^error: --key-file: expected a readable key file, got nowhere\.key"),
    (["controller", "--run-id", "x", "--insecure", "--zenoh-config", "bad.json5", "--out", "new"], 2,
     r"^error: --zenoh-config: expected a Zenoh configuration file \(JSON5\), got 'bad\.json5'"),
    (["fleet-plant", "--run-id", "x", "--robots=-1", "--insecure", "--out", "new"], 2,
     r"^error: --robots: expected distinct robots of the fleet \(0 … 0\) in order, got \[-1\]$"),
    (["fleet-controller", "--run-id", "x", "--robots", "0,0", "--insecure", "--out", "new"], 2,
     r"^error: --robots: expected distinct robots of the fleet"),
    # (before: named "value", not the option)
    (["fleet-plant", "--run-id", "x", "--robots", "a,b", "--insecure", "--out", "new"], 2,
     r"^error: --robots: expected robot numbers separated by commas \(0,1,2\), got 'a,b'$"),
    (["simulate", "--delay", "20"], 2, r"--delay: expected a time with its unit, e.g. 20ms or 0\.02s .*got '20'$"),
    (["run", "--jitter", "0.005"], 2, r"--jitter: expected a time with its unit, e.g. 20ms .*got '0\.005'$"),
    (["simulate", "--loss", "200%"], 2, r"--loss: expected a fraction"),
    # (before: "(units ), got "50%"": no units, and not the value typed)
    (["simulate", "--loss", "50%%"], 2, r'^error: --loss: expected a fraction like "2%" or 0\.02, got "50%%"$'),
    (["simulate", "--rate", "fast"], 2, r"--rate: expected a rate"),
    (["simulate", "--distribution", "cauchy"], 2, r"--distribution: expected one of uniform"),
    # files and keys
    (["simulate", "--config", "nofile.toml"], 2, r"--config: expected an existing TOML file, got 'nofile\.toml'"),
    (["simulate", "--set", "foo"], 2, r"--set: expected key=value, got 'foo'"),
    (["run", "--config", "binary.toml"], 2, r"--config: expected a TOML file \(UTF-8 text\), got 'binary\.toml', "
                                            r"which is not text"),
    (["config", "show", "--config", "binary.toml"], 2, r"--config: expected a TOML file \(UTF-8 text\)"),
    (["compare", "--config", "folder.toml"], 2, r"--config: expected a TOML file, got 'folder\.toml', a directory"),
    (["run", "--key-file", "binary.key"], 2, r"--key-file: expected 64 hex digits in binary\.key"),
    (["keygen", "/proc/x"], 2, r"FILE: expected a new file in a folder that can be written, got '/proc/x'"),
    (["keygen", "a-file"], 2, r"FILE: expected a new file, got an existing 'a-file'$"),
    (["run", "--replay-fates", "nofile.json"], 2, r"--replay-fates: expected a fates\.json file, got nofile\.json "
                                                  r"\(No such file or directory\)$"),
    (["run", "--replay-fates", "binary.key"], 2, r"--replay-fates: expected a fates\.json file, got binary\.key "
                                                 r"\(not JSON\)$"),
    (["run", "--replay-fates", "seed0.json", "--seed", "3"], 2, r"--replay-fates: expected a log recorded with this "
                                                                r"run's seed 3, got one of seed 0 \(seed0\.json; "
                                                                r"--seed 0 replays it\)$"),
    (["relay", "--run-id", "x", "--replay-fates", "seed0.json", "--seed", "3"], 2,
     r"--replay-fates: expected a log recorded with this run's seed 3"),
    (["run", "--zenoh-config", "nofile.json5"], 2, r"--zenoh-config: expected an existing file"),
    (["run", "--zenoh-config", "nowhere/{role}.json5"], 2, r"--zenoh-config: expected a file name in an existing "
                                                           r"folder, got 'nowhere/\{role\}\.json5'"),
    # ncs secure-config
    (["secure-config", "sec", "--router-endpoint", "tcp/host:7447"], 2,
     r"--router-endpoint: expected tls/HOST:PORT with a port in 1\.\.65535, got 'tcp/host:7447'"),
    (["secure-config", "sec", "--router-endpoint", "tls/host:70000"], 2, r"--router-endpoint: expected tls/HOST:PORT"),
    (["secure-config", "sec", "--listen", "tls/0.0.0.0"], 2, r"--listen: expected tls/HOST:PORT"),
    (["secure-config", "sec", "--host", "a b"], 2, r"--host: expected a host name or an IP address, got 'a b'"),
    (["secure-config", "sec", "--run", "a/b"], 2, r"--run: expected letters, digits, '-' or '_', got 'a/b'"),
    (["secure-config", "sec", "--days", "0"], 2, r"--days: expected a whole number of days ≥ 1, got '0'"),
    (["secure-config", "runs/made"], 2, r"OUT_DIR: expected a new folder \(or --force to replace it\), got an "
                                        r"existing 'runs/made'"),
    (["secure-config", "a-file", "--force"], 2, r"OUT_DIR: expected a folder, got a file 'a-file'"),
    (["secure-config", "nowhere/sec"], 2, r"OUT_DIR: expected a folder whose parent exists, got 'nowhere/sec'"),
    (["router", "--zenoh-config", "nofile.json5"], 2, r"--zenoh-config: expected an existing file"),
    # flags and usage
    (["simulate", "--json", "true"], 2, r"got unexpected extra argument\(s\) \(true\) \(flags such as --json take "
                                        r"no value\)"),
    (["simulate", "--seed"], 2, r"option '--seed' requires an argument"),
    (["simulate", "--sed", "1"], 2, r"no such option: --sed"),
    (["run", "--pin-loop", "--no-pin-loop"], 2, r"--pin-loop: expected --pin-loop or --no-pin-loop, got both"),
    (["relay"], 2, r"--run-id: expected an id \(or --describe\), got none"),
    (["plant"], 2, r"--run-id: expected a value, got none \(it is required; see --help\)"),
    (["start", "--run-id", "x"], 2, r"--connect: expected an endpoint to reach the processes"),
    (["sweep"], 2, r"expected at least one KEY=V1,V2,… \(or --resume SWEEP\), got none"),
    (["sweep", "alpha=0.1", "--resume", "made"], 2, r"--resume: expected no parameters besides it"),
    (["sweep", "--resume", "made", "--seeds", "3", "--duration", "2"], 2,  # (were ignored in silence)
     r"--resume: expected no scenario options besides it \(the sweep's are in its sweep_spec\.json; --jobs, "
     r"--scheduler, --plot and --format may change\), got --seeds, --duration$"),
    (["sweep", "--resume", "made", "--trigger", "time"], 2,
     r"expected no scenario options besides it .*got --trigger$"),
    # (before: "expected a file …/sweep_spec.json, got none (is the run finished?)" of a finished run)
    (["sweep", "--resume", "made"], 2, r"^error: --resume: expected a sweep directory \(one with sweep_spec\.json\), "
                                       r"got '.*made', a run directory$"),
    (["sweep", "--resume", "nothing"], 2, r"--resume: expected a run directory or an id listed by ncs ls, "
                                          r"got 'nothing'"),
    # run ids
    (["show", "nothing"], 2, r"RUN: expected a run directory or an id listed by ncs ls, got 'nothing' "
                             r"\(no directory nothing, nor runs/nothing\)"),
    (["plot", "nothing"], 2, r"RUN: expected a run directory or an id listed by ncs ls"),
    (["show", "fl/robots/r1"], 2, r"RUN: expected a run, compare or sweep directory, got fl/robots/r1, one robot "
                                  r"of the fleet run fl \(ncs show fl shows every robot; ncs plot fl/robots/r1 "
                                  r"plots this one\)$"),
    (["ls", "nowhere"], 2, r"DIR: expected a directory, got 'nowhere'"),
    (["simulate", "--duration", "1", "--out", "runs/made"], 2, r"--out: expected a new or empty run directory, "
                                                              r"got 'runs/made', which holds the run 'made' already "
                                                              r"\(--force replaces it"),
    (["run", "--out", "runs/made"], 2, r"--out: expected a new or empty run directory"),
]


@pytest.mark.parametrize(("args", "code", "pattern"), BAD, ids=[" ".join(a) for a, _, _ in BAD])
def test_a_bad_value_ends_as_one_line_and_exit_2_with_nothing_written(in_tmp, monkeypatch, capsys, args, code,
                                                                     pattern):
    before = _tree(in_tmp)
    status, out, err = _main(monkeypatch, capsys, *args)
    assert status == code, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert re.search(pattern, lines[0]), lines[0]
    assert "Traceback" not in out + err
    assert _tree(in_tmp) == before


@pytest.mark.parametrize("command", ["run", "compare"])
def test_an_endpoint_in_use_or_unreachable_is_refused_before_anything_starts(in_tmp, monkeypatch, capsys, command):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        cases = [(["--listen", f"tcp/127.0.0.1:{port}"],
                  rf"^error: --listen: expected an endpoint this host can listen on now, got 'tcp/127\.0\.0\.1:{port}' "
                  r"\(Address already in use\)$"),
                 (["--mode", "client", "--connect", "tcp/127.0.0.1:1"],
                  r"^error: --connect: expected a Zenoh router to connect to in client mode, got none reachable "
                  r"\(tcp/127\.0\.0\.1:1: Connection refused\)$"),
                 # In peer mode too: the run's processes would wait their 30 s for each other, then fail.
                 (["--connect", "tcp/127.0.0.1:1"],
                  r"^error: --connect: expected a Zenoh router or peer to connect to, where the run's processes "
                  r"meet, got none reachable \(tcp/127\.0\.0\.1:1: Connection refused\)$")]
        for args, pattern in cases:
            before = _tree(in_tmp)
            status, _, err = _main(monkeypatch, capsys, command, "--duration", "1", *args)
            assert status == 2 and re.match(pattern, err.strip()), err
            assert _tree(in_tmp) == before


@pytest.mark.slow
def test_a_read_only_file_system_is_refused_as_one_line(tmp_path):
    if shutil.which("unshare") is None or subprocess.run(["unshare", "-rm", "true"], capture_output=True).returncode:
        pytest.skip("no unprivileged mount namespace here to make a read-only file system")
    script = (f"mkdir -p {tmp_path}/ro && mount -t tmpfs -o ro none {tmp_path}/ro && "
              f"{sys.executable} -m ncs.cli.app simulate --duration 1 --out {tmp_path}/ro/run")
    done = subprocess.run(["unshare", "-rm", "sh", "-c", script], capture_output=True, text=True, timeout=60)
    assert done.returncode == 2, done.stderr
    assert done.stderr.strip().splitlines() == [
        f"error: --out: expected a directory that can be written, got '{tmp_path}/ro/run' "
        f"(nothing can be created in {tmp_path}/ro: Read-only file system)"]


@pytest.mark.parametrize(("args", "env"), [(["--debug"], {}), ([], {"NCS_DEBUG": "1"})])
def test_debug_and_ncs_debug_print_the_traceback_and_keep_the_exit_code(in_tmp, monkeypatch, capsys, args: list[str],
                                                                       env: dict[str, str]):
    monkeypatch.delenv("NCS_DEBUG", raising=False)
    for name, value in env.items():
        monkeypatch.setenv(name, value)
    with pytest.raises(SystemExit) as ended:
        main(["simulate", "--out", "/proc/x", *args])
    assert ended.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("Traceback (most recent call last):") and "RunDirError" in err
    assert err.strip().splitlines()[-1].startswith("error: --out: expected a directory that can be written")


def test_an_unexpected_error_is_one_line_saying_it_is_a_bug(in_tmp, monkeypatch, capsys):
    def broken(*_args, **_kwargs):
        raise ValueError("boom")

    monkeypatch.setattr("ncs.cli.app.simulate_to_dir", broken)
    status, _, err = _main(monkeypatch, capsys, "simulate", "--duration", "1")
    assert status == 1
    assert err.strip().splitlines() == ["error: unexpected ValueError: boom (this is a bug: rerun with --debug or "
                                        "NCS_DEBUG=1 for the traceback, and report it)"]


def test_error_lines_of_signals_memory_and_files():
    assert error_line(Interrupted(2)) == ("interrupted by signal 2 (SIGINT, Ctrl-C)", 130)
    assert error_line(Interrupted(15))[1] == 143
    # One text for one Ctrl-C, whether it cut the command short or ended a run (it said "interrupted (Ctrl-C)").
    assert error_line(KeyboardInterrupt()) == error_line(Interrupted(2))
    assert error_line(MemoryError())[1] == 1
    assert error_line(PermissionError(13, "Permission denied", "/x/y")) == ("/x/y: permission denied", 1)
    assert error_line(ConfigError("a.b: expected c, got d")) == ("a.b: expected c, got d", 2)


def test_a_ctrl_c_no_command_words_itself_still_ends_as_one_line(monkeypatch, capsys):
    import ncs.cli.app as app_module

    def ctrl_c(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(app_module, "simulate_to_dir", ctrl_c)
    status, _, err = _main(monkeypatch, capsys, "simulate", "--duration", "1")
    assert (status, err) == (130, "error: interrupted by signal 2 (SIGINT, Ctrl-C)\n")  # typer's own: 130, silent


@pytest.mark.parametrize(("exc", "code"), [
    (ProcessFailure("process 'relay' (pid 7) died: killed by signal 9"), 1),
    (DivergenceError("the loop diverged at t = 3.2 s"), 1),
    (RunIdInUse("relay: run x already has a live relay (pid 7); expected a new run id"), 2),
    (ConstraintViolation("controller.epsilon: expected > 0, got -1"), 2),
    (Interrupted(15, "its trace ends at t = 1.00 s"), 143),
])
def test_a_failure_that_is_not_the_inputs_fault_exits_1(exc, code):
    assert error_line(exc) == (str(exc), code)


def test_a_failed_run_says_where_its_trace_ends_and_where_it_is(tmp_path):
    out = tmp_path / "elsewhere"
    with pytest.raises(ProcessFailure) as caught, recording_status(out, kind="run"):
        (out / "plant_trace.csv").write_text("k,t\n0,0.0\n1,0.01\n")
        raise ProcessFailure("process 'controller' (pid 7) died: killed by signal 9")
    expected = (f"process 'controller' (pid 7) died: killed by signal 9; its trace ends at t = 0.01 s; what it wrote "
                f"is in {out} (ncs show {out})")  # outside runs/: the path, which ncs show takes
    assert str(caught.value) == expected and read_status(out)["detail"] == expected
    with pytest.raises(ProcessFailure) as caught, recording_status(out, kind="run"):
        raise ProcessFailure("process 'relay' (pid 8) died: exit code 1\n  relay: 10:00:00 relay: failed")
    assert str(caught.value).splitlines() == [f"process 'relay' (pid 8) died: exit code 1; its trace ends at "
                                              f"t = 0.01 s; what it wrote is in {out} (ncs show {out})",
                                              "  relay: 10:00:00 relay: failed"]


def test_version_and_completion(monkeypatch, capsys):
    status, out, _ = _main(monkeypatch, capsys, "--version")
    assert status == 0 and re.fullmatch(r"ncs \d+\.\d+\.\d+\S*\n", out)
    status, out, _ = _main(monkeypatch, capsys, "--help")
    assert status == 0 and "--install-completion" in out and "--debug" in out


def _help(*command: str) -> str:
    result = RUNNER.invoke(app, [*command, "--help"], env={"COLUMNS": "250", "TERMINAL_WIDTH": "250"})
    assert result.exit_code == 0, result.output
    return ANSI.sub("", result.output)


COMMANDS = [["simulate"], ["table"], ["plant"], ["controller"], ["relay"], ["monitor"], ["run"], ["start"],
            ["compare"], ["show"], ["ls"], ["plot"], ["plot-fig5"], ["sweep"], ["baseline"], ["config", "show"],
            ["secure-config"], ["router"]]


@pytest.mark.parametrize("command", COMMANDS, ids=[" ".join(c) for c in COMMANDS])
def test_help_shows_no_placeholder_on_a_flag(command):
    text = _help(*command)
    assert "<bool>" not in text
    flags = re.findall(r"│ +(--json|--force|--allow-violations|--help|--all|--plot|--serve-files) +(\S+)", text)
    assert all(not after.startswith("<") for _, after in flags), flags


def test_run_help_shows_every_default():
    # Each option's block: its line and the lines under it, up to the next option.
    blocks = re.split(r"\n(?=│ +--)", _help("run"))
    lines = {m.group(1): " ".join(block.split()) for block in blocks if (m := re.match(r"│ +(--[a-z-]+)", block))}
    for option, default in [("--duration", "built in: 50"), ("--trigger", "built in: event"),
                            ("--law", "built in: cl_smc"), ("--profile", "built in: none"), ("--mode", "peer"),
                            ("--out", "a new folder in runs/"), ("--clock", "lockstep"), ("--seed", "0")]:
        assert "[default:" in lines[option] and default in lines[option], lines[option]


@pytest.mark.slow
def test_a_run_id_is_listed_by_ls_and_taken_by_show_and_plot(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    payload = json.loads(_invoke("simulate", "--duration", "1", "--out", "runs/first", "--json").stdout)
    assert payload["run_id"] == "first"
    listing = json.loads(_invoke("ls", "--json").stdout)["runs"]
    assert [entry["id"] for entry in listing] == ["first"]
    assert listing[0]["duration_s"] == 1.0 and listing[0]["network"] == "ideal"
    assert json.loads(_invoke("show", "first", "--json").stdout)["run_id"] == "first"
    assert "wrote runs/first/fig4.png" in _invoke("plot", "first", "--format", "png").output
    assert run_id_of_dir(Path("runs/cmp/event")) == "cmp/event" and run_id_of_dir(tmp_path / "elsewhere") == \
        "elsewhere"
    (tmp_path / "runs" / "x").mkdir()
    stamp = new_run_dir("event")
    stamp.mkdir()
    assert new_run_dir("event").name == f"{stamp.name}-2"


def test_ls_without_runs_says_so(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert "no runs yet" in _invoke("ls").output


def test_out_into_an_existing_run_needs_force_which_replaces_it(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    _invoke("simulate", "--duration", "1", "--out", "runs/r", "--json")
    (tmp_path / "runs" / "r" / "plant_trace.csv").write_text("left over from another run\n")
    (tmp_path / "runs" / "r" / "notes.txt").write_text("mine")
    refused = RUNNER.invoke(app, ["simulate", "--duration", "2", "--out", "runs/r"])
    assert refused.exit_code != 0 and "--force replaces it" in str(refused.exception)
    _invoke("simulate", "--duration", "2", "--out", "runs/r", "--force", "--json")
    run = tmp_path / "runs" / "r"
    assert sorted(p.name for p in run.iterdir()) == ["config.toml", "notes.txt", "status.json", "summary.json",
                                                     "trace.csv"]
    assert json.loads((run / "summary.json").read_text())["duration_s"] == 2.0


def test_failed_and_interrupted_runs_are_listed_with_all_and_explained_by_show(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for name, state in (("broke", "failed"), ("stopped", "interrupted")):
        run = tmp_path / "runs" / name
        _invoke("simulate", "--duration", "3", "--out", run, "--json")
        lines = (run / "trace.csv").read_text().splitlines(keepends=True)
        (run / "plant_trace.csv").write_text("".join(lines[:101]) + lines[101][:10])  # cut mid-line
        (run / "trace.csv").unlink()
        (run / "summary.json").unlink()
        write_status(run, state, "process 'relay' (pid 1) died: killed by signal 9", kind="run", clock="lockstep")
    listing = json.loads(_invoke("ls", "--json").stdout)["runs"]
    assert listing == []
    assert "2 run(s) without a summary" in _invoke("ls").output
    entries = {e["id"]: e for e in json.loads(_invoke("ls", "--all", "--json").stdout)["runs"]}
    assert entries["broke"]["state"] == "failed" and entries["stopped"]["state"] == "interrupted"
    assert entries["broke"]["clock"] == "lockstep" and entries["broke"]["duration_s"] == 3.0
    shown = _invoke("show", "broke").output
    assert "run broke failed" in shown and "process 'relay' (pid 1) died: killed by signal 9" in shown
    assert "plant_trace.csv ends at t = 0.99 s" in shown
    assert trace_ends(tmp_path / "runs" / "broke")["plant_trace.csv"] == {"t": 0.99, "k": None}
    assert "was interrupted" in _invoke("show", "stopped").output
    refused = RUNNER.invoke(app, ["plot", "stopped"])
    assert "expected a finished run to plot, got stopped" in str(refused.exception)


def test_recording_status_marks_ctrl_c_interrupted_and_errors_failed(tmp_path):
    with pytest.raises(Interrupted) as caught, recording_status(tmp_path / "a", kind="simulate"):
        raise KeyboardInterrupt
    assert caught.value.signum == 2
    assert read_status(tmp_path / "a")["state"] == "interrupted"
    with pytest.raises(ConfigError), recording_status(tmp_path / "b"):
        raise ConfigError("x: expected y, got z")
    assert read_status(tmp_path / "b") | {"updated": None} == {"state": "failed", "detail": "x: expected y, got z",
                                                               "updated": None}
    with recording_status(tmp_path / "c", seed=3):
        pass
    assert read_status(tmp_path / "c")["state"] == "finished" and read_status(tmp_path / "c")["seed"] == 3


def test_recording_status_ends_on_sigterm_as_on_ctrl_c_where_nothing_else_takes_it(tmp_path):
    """Before: SIGTERM killed an in-process run (ncs simulate) and left its status saying running."""
    previous = signal.signal(signal.SIGTERM, signal.SIG_DFL)  # as a command starts (a test runner may differ)
    try:
        with pytest.raises(Interrupted) as caught, recording_status(tmp_path / "a", kind="simulate"):
            os.kill(os.getpid(), signal.SIGTERM)
        assert caught.value.signum == signal.SIGTERM
        assert read_status(tmp_path / "a")["state"] == "interrupted"
        assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # given back
        mine = []
        signal.signal(signal.SIGTERM, lambda signum, frame: mine.append(signum))
        with recording_status(tmp_path / "b"):  # a handler of its own (a sweep's worker) is left alone
            os.kill(os.getpid(), signal.SIGTERM)
        assert mine == [signal.SIGTERM] and read_status(tmp_path / "b")["state"] == "finished"
    finally:
        signal.signal(signal.SIGTERM, previous)


@pytest.mark.parametrize(("mask", "mode"), [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_result_files_follow_the_umask(tmp_path, mask, mode):
    previous = os.umask(mask)
    try:
        _invoke("simulate", "--duration", "1", "--out", tmp_path / "run", "--json")
    finally:
        os.umask(previous)
    modes = {p.name: stat.S_IMODE(p.stat().st_mode) for p in (tmp_path / "run").iterdir()}
    assert modes == dict.fromkeys(("config.toml", "status.json", "summary.json", "trace.csv"), mode)


def test_a_sweep_resumes_by_its_id(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    first = json.loads(_invoke("sweep", "alpha=0.1,0.2", "--duration", "1", "--jobs", "1", "--out", "runs/sw",
                               "--json").stdout)
    shutil.rmtree(tmp_path / "runs" / "sw" / first["runs"][0]["run_id"])
    again = json.loads(_invoke("sweep", "--resume", "sw", "--jobs", "1", "--json").stdout)
    assert again["ran"] == [first["runs"][0]["run_id"]] and again["skipped"] == [first["runs"][1]["run_id"]]
    assert again["points"] == first["points"]


def test_the_longest_run_is_what_fits_in_memory():
    config = load_config(overrides=["duration=100.0"])
    check_run_size(config, memory=config.n_samples * BYTES_PER_SAMPLE)
    with pytest.raises(ConfigError, match=r"--duration \(duration\): expected at most 99\.99 s at dt = 0\.01 s"):
        check_run_size(config, memory=(config.n_samples - 1) * BYTES_PER_SAMPLE)
    assert max_samples(8 * 1024**3) == 2 * 1024**2


def test_tables_fit_an_80_column_terminal(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for name in ("20261215-153632-event", "20261215-153640-compare-with-a-long-name"):
        _invoke("simulate", "--duration", "1", "--out", f"runs/{name}", "--json")
    monkeypatch.setattr(output.console, "_force_terminal", True)
    monkeypatch.setattr(output.console, "_width", 80)
    for args in (["ls", "--all"], ["simulate", "--duration", "1"], ["show", "20261215-153632-event"]):
        text = ANSI.sub("", _invoke(*args).output)
        assert "…" not in text, text
        assert max(len(line) for line in text.splitlines()) <= 80, text
    listing = ANSI.sub("", _invoke("ls").output)
    assert "20261215-153640-compare-with-a-long-name" in listing and "IAE_ss [‖e‖·s] 0." in listing


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory) -> list[RunData]:
    root = tmp_path_factory.mktemp("fig")
    runs = []
    for side in ("event", "time"):
        _invoke("simulate", "--json", "--duration", "3", "--trigger", side, "--out", root / side)
        runs.append(RunData(side, read_csv(root / side / "trace.csv"), 0.15))
    return runs


def test_fig4_pairs_each_quantity_by_colour_and_each_run_by_style(two_runs):
    panels = fig4_panels(two_runs)
    fig = draw_panels(panels, "test")
    axes = [ax for ax in fig.axes if ax.get_title()]
    a = axes[0]
    right = next(other for other in a.get_shared_x_axes().get_siblings(a) if other is not a)
    lines = {line.get_label(): line for ax in (a, right) for line in ax.get_lines()}
    for name in ("x_e", "y_e", "θ_e"):
        event, time = lines[f"event: {name}"], lines[f"time: {name}"]
        assert event.get_color() == time.get_color() and event.get_linestyle() != time.get_linestyle()
    assert {line.get_label() for line in lines.values() if "θ_e" in line.get_label()} <= \
        {line.get_label() for line in right.get_lines()}
    legend = right.get_legend() or a.get_legend()
    assert [t.get_text() for t in legend.get_texts()] == ["x_e", "y_e", "θ_e", "event", "time"]
    d = axes[3]
    assert {ax.get_ylabel() for ax in d.get_shared_x_axes().get_siblings(d)} == {"‖Ŵ‖ [a.u.]",
                                                                                 r"$\hat{\varrho}$ [a.u.]"}
    t_end = float(two_runs[0].columns["t"][-1])
    for ax, key in zip(axes, "abcdefgh", strict=True):
        assert ax.get_ylabel() and ax.get_xlabel(), key
        assert "[" in ax.get_ylabel() and "[" in ax.get_xlabel(), (key, ax.get_ylabel())
        if key != "c":
            assert ax.get_xlim() == (0.0, t_end), key  # (g) too: it does not stop at the last event


def test_fig4_title_names_the_scenario_not_the_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    _invoke("simulate", "--duration", "1", "--out", "runs/20261215-153632-event", "--json")
    _, title = fig4_for(Path("runs/20261215-153632-event"))
    assert "20261215" not in title and "(1 s, seed 0, in-process, network ideal)" in title


@pytest.mark.slow
def test_pareto_figure_draws_its_front_labels_inside_and_plain_ticks():
    panel = pareto_panel(["alpha=0.1", "alpha=0.2", "alpha=0.3"], np.array([20.0, 22.0, 25.0]),
                         np.array([0.5, 0.6, 0.4]), ["event"] * 3)
    assert not panel.log_x  # 20 … 25 is not a decade
    fig = draw_panels([panel], "test", ncols=1, panel_size=(7.5, 5.0))
    ax = fig.axes[0]
    front = next(line for line in ax.get_lines() if line.get_label() == "Pareto front")
    assert front.get_marker() == "o" and len(front.get_xdata()) == 2
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["event-triggered", "Pareto front"]
    fig.canvas.draw()
    box = ax.get_window_extent()
    for text in ax.texts:
        extent = text.get_window_extent()
        assert box.x0 <= extent.x0 and extent.x1 <= box.x1 + 1, text.get_text()
    labels = [t.get_text() for t in ax.get_xticklabels() if t.get_text()]
    assert labels and all("×" not in t and "^" not in t for t in labels), labels
    single = pareto_panel(["a", "b"], np.array([10.0, 5001.0]), np.array([0.5, 0.9]), ["event", "time"])
    assert single.log_x and single.find("Pareto front").x.tolist() == [10.0]
    fig = draw_panels([single], "test", ncols=1)
    fig.canvas.draw()
    ticks = [t.get_text() for t in fig.axes[0].get_xticklabels() if t.get_text()]
    assert all(re.fullmatch(r"[\d.]+", t) for t in ticks), ticks


def test_relay_describe_calls_the_ideal_link_ideal():
    assert "Links (network ideal, seed 0)" in _invoke("relay", "--describe").output
    assert "network custom" in _invoke("relay", "--describe", "--delay", "5ms").output


@pytest.mark.parametrize("encoding", ["ascii", "latin-1"])
def test_output_in_an_encoding_without_the_tables_characters_still_ends_the_command_well(tmp_path, encoding):
    """Before: ``unexpected UnicodeEncodeError … (this is a bug)``, exit 1, at the first ‖ or – of the table."""
    done = subprocess.run([sys.executable, "-m", "ncs.cli.app", "simulate", "--duration", "1", "--robots", "2"],
                          cwd=tmp_path, capture_output=True, env={**os.environ, "PYTHONIOENCODING": encoding})
    assert done.returncode == 0, done.stderr
    assert b"IAE_ss" in done.stdout and b"Traceback" not in done.stderr


@pytest.mark.integration
@pytest.mark.parametrize(("command", "extra", "left"), [
    ("plant", [], []),
    ("fleet-plant", ["--robots", "0,1", "--set", "fleet.robots=4"], []),  # its robots/r0, robots/r1 too
    ("controller", [], ["controller_log.csv"]),  # a file it wrote stays (it may be a run's)
])
def test_a_hand_started_process_whose_peers_never_come_leaves_no_empty_folder(tmp_path, command, extra, left):
    """Its --out was left behind, empty (found by a careless-input helper)."""
    out = tmp_path / "out"
    done = subprocess.run([sys.executable, "-m", "ncs.cli.app", command, "--run-id", "x", "--insecure", "--connect",
                           f"tcp/127.0.0.1:{free_port()}", "--wait", "1", "--out", str(out), *extra],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 1 and "within 1 s, got none" in done.stderr, done.stderr
    if left:
        assert sorted(p.name for p in out.iterdir()) == left
    else:
        assert not out.exists()


def test_a_sweep_missing_its_tables_or_its_spec_says_what_to_run(tmp_path, monkeypatch, capsys):
    """Found by a careless-input helper: with sweep.json gone, show said "has not finished" of a sweep
    whose every run had, and plot "is the run finished?"; with sweep_spec.json gone, --resume said the same."""
    monkeypatch.chdir(tmp_path)
    assert _main(monkeypatch, capsys, "sweep", "alpha=0.1,0.2", "--duration", "1", "--out", "s")[0] == 0
    (tmp_path / "s" / "sweep.json").unlink()
    status, out, _ = _main(monkeypatch, capsys, "show", "s")
    assert status == 0 and "every run of this sweep finished but its tables (sweep.json) are missing; ncs sweep " \
        "--resume s writes them, running nothing" in " ".join(out.split())
    status, _, err = _main(monkeypatch, capsys, "plot", "s")
    assert status == 2 and err.strip() == ("error: RUN: expected a finished sweep, got s, which has no sweep.json "
                                           "(ncs show s says what it holds; ncs sweep --resume s finishes it)")
    assert _main(monkeypatch, capsys, "sweep", "--resume", "s")[0] == 0 and (tmp_path / "s" / "sweep.json").is_file()
    (tmp_path / "s" / "sweep_spec.json").unlink()
    status, _, err = _main(monkeypatch, capsys, "sweep", "--resume", "s")
    assert status == 2 and err.strip() == (
        "error: --resume: expected a sweep directory with its sweep_spec.json, got 's', whose sweep_spec.json is gone "
        "(what it ran: ncs show s; the same ncs sweep with --out s --force keeps the runs it shares)")
    status, out, _ = _main(monkeypatch, capsys, "sweep", "alpha=0.1,0.2", "--duration", "1", "--out", "s", "--force")
    assert status == 0 and "ran 0, kept 2 finished run(s)" in out
