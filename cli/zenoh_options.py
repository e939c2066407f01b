"""The Zenoh options every process command takes, as in zenoh-python's examples, and the run's key."""

from __future__ import annotations

import contextlib
import os
from pathlib import Path
from typing import Annotated

import typer

from ncs.cli import values
from ncs.cli.scenario_options import takes_options
from ncs.runtime.session import ZenohOptions

ModeOption = Annotated[str | None, typer.Option(
    "--mode", metavar="MODE", parser=values.choice(("peer", "client", "router")),
    show_default="peer, or the --zenoh-config file's", help="Zenoh mode: peer, client or router.")]
ConnectOption = Annotated[list[str] | None, typer.Option(
    "--connect", metavar="ENDPOINT", show_default="none; ncs run listens on a loopback port of its own",
    help="Endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable).")]
ListenOption = Annotated[list[str] | None, typer.Option(
    "--listen", metavar="ENDPOINT", show_default="none", help="Endpoint to listen on, e.g. tcp/0.0.0.0:7447 "
    "(repeatable).")]
ZenohConfigOption = Annotated[Path | None, typer.Option(
    "--zenoh-config", metavar="FILE.json5", show_default="none", parser=values.input_file,
    help="Zenoh configuration file (JSON5); explicit options win over it. {role} in the name is replaced by each "
         "process's role (ncs run --zenoh-config 'secure/{role}.json5', from ncs secure-config).")]
KeyFileOption = Annotated[Path | None, typer.Option(
    "--key-file", metavar="FILE", show_default="none", parser=values.input_file,
    help="The run's secret key (mode 600; ncs keygen FILE makes one). Every frame is authenticated with it; "
         "ncs run makes a fresh one per run unless given one.")]
InsecureOption = Annotated[bool, typer.Option(
    "--insecure", help="Do not authenticate frames (anyone on the Zenoh network can then forge them).")]
RunIdOption = Annotated[str, typer.Option(
    "--run-id", metavar="ID", parser=values.run_key,
    help="Run id: the key prefix is ncs/<ID>/ (letters, digits, '-' and '_').")]
ClockOption = Annotated[str, typer.Option("--clock", metavar="CLOCK", parser=values.clock,
                                          help="lockstep (simulated time) or realtime (wall clock).")]
PinLoopOption = Annotated[bool, typer.Option(
    "--pin-loop", help="Put plant, relay and controller on one CPU and the monitor on another (Linux); their "
                       "Zenoh transmit threads go to the monitor's CPU. The default with the lockstep clock.")]
NoPinLoopOption = Annotated[bool, typer.Option(
    "--no-pin-loop", help="Leave the processes where the system puts them; the default with the realtime clock.")]


def pin_loop_choice(pin_loop: bool = False, no_pin_loop: bool = False) -> bool | None:
    """--pin-loop, --no-pin-loop or neither (None: by the clock); both at once is an error."""
    if pin_loop and no_pin_loop:
        raise typer.BadParameter("expected --pin-loop or --no-pin-loop, got both", param_hint="--pin-loop")
    return True if pin_loop else (False if no_pin_loop else None)


CpusOption = Annotated[str | None, typer.Option(
    "--cpus", metavar="LIST", show_default="none: where the system puts it",
    help="Pin this process to these CPUs, e.g. 1 or 0,1, and in lockstep give it the SCHED_BATCH "
         "policy (Linux; see ncs run --pin-loop).")]
TxCpusOption = Annotated[str | None, typer.Option(
    "--tx-cpus", metavar="LIST", show_default="none: where --cpus puts the process",
    help="Move Zenoh's transmit threads to these CPUs once the run starts (Linux), e.g. 0 beside --cpus 1: "
         "ncs run --pin-loop gives the loop's processes the monitor's CPU, so that socket writes leave the loop's.")]
WaitOption = Annotated[float, typer.Option(
    "--wait", metavar="SECONDS", parser=values.wait_seconds,
    help="How long to wait for the other processes, and then for the start (ncs run or ncs start).")]


def zenoh_options(mode: str | None = None, connect: list[str] | None = None, listen: list[str] | None = None,
                  zenoh_config: Path | None = None, key_file: Path | None = None,
                  insecure: bool = False) -> ZenohOptions:
    if key_file is not None and insecure:
        raise typer.BadParameter("expected --key-file or --insecure, not both", param_hint="--insecure")
    return ZenohOptions(mode, tuple(connect or ()), tuple(listen or ()),  # type: ignore[arg-type]
                        str(zenoh_config) if zenoh_config else None, str(key_file) if key_file else None, insecure)


ZENOH_OPTIONS = {"mode": (ModeOption, None), "connect": (ConnectOption, None), "listen": (ListenOption, None),
                 "zenoh_config": (ZenohConfigOption, None), "key_file": (KeyFileOption, None),
                 "insecure": (InsecureOption, False)}
#: A command taking ``zenoh: ZenohOptions`` gets zenoh-python's --mode, --connect, --listen, --zenoh-config,
#: and the run's --key-file or --insecure.
zenoh_command = takes_options(ZENOH_OPTIONS, zenoh_options, "zenoh", tuple(ZENOH_OPTIONS))


def parse_cpus(spec: str | None, flag: str) -> frozenset[int] | None:
    """The CPUs of ``spec`` (``0`` or ``0,1``), each one this process may use; None for None."""
    if spec is None:
        return None
    try:
        cpus = frozenset(int(part) for part in spec.split(",") if part.strip())
    except ValueError:
        raise typer.BadParameter(f"expected CPU numbers like 0 or 0,1, got {spec!r}", param_hint=flag) from None
    allowed = os.sched_getaffinity(0)
    if not cpus or not cpus <= allowed:
        raise typer.BadParameter(f"expected CPUs among {sorted(allowed)}, got {spec!r}", param_hint=flag)
    return cpus


def pin_cpus(spec: str | None, lockstep: bool = False) -> None:
    """Restrict this process to the CPUs in ``spec``: its main thread and every thread it starts
    later (Zenoh's included; ``ncs run`` also asks pinned children for one BLAS thread).

    In lockstep the process also takes the SCHED_BATCH policy where the system allows it.
    The loop's processes then share a CPU and run one after the other, and by default every
    put would wake Zenoh's sender thread to preempt the thread that made it, only for that
    thread to finish its callback later: batch threads wait for the running one to yield,
    which here cut the time-triggered run by about a tenth.
    """
    cpus = parse_cpus(spec, "--cpus")
    if cpus is None:
        return
    os.sched_setaffinity(0, cpus)
    if lockstep:
        with contextlib.suppress(OSError):  # a speed-up only; the policy is reported either way
            os.sched_setscheduler(0, os.SCHED_BATCH, os.sched_param(0))
