"""``ncs secure-config`` (certificates, passwords, Zenoh configurations and the ACL) and ``ncs router``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape

from ncs.cli import values
from ncs.cli.output import console
from ncs.cli.zenoh_options import ListenOption, ZenohConfigOption
from ncs.runtime.router import run_router
from ncs.runtime.secure import SecureRequest, write_secure_config
from ncs.runtime.session import ZenohOptions

SECURE_HELP = (
    "Make certificates and Zenoh configurations for a deployment on several hosts: mutual TLS, user/password "
    "authentication and an ACL on the router that lets each role put only on its own keys.\n\n"
    "OUT_DIR gets ca.pem; router.pem/.key; <role>.pem/.key for plant, controller, relay, monitor and "
    "orchestrator; usrpwd.txt; router.json5 and <role>.json5 (keys, passwords and configurations mode 600). "
    "Start the router with ncs router --zenoh-config OUT_DIR/router.json5, each process with "
    "--zenoh-config OUT_DIR/<role>.json5, or ncs run with --zenoh-config 'OUT_DIR/{role}.json5'.")


def secure_config(
    out_dir: Annotated[Path, typer.Argument(metavar="OUT_DIR", help="A new folder for the files (mode 700).")],
    router_endpoint: Annotated[str, typer.Option(
        "--router-endpoint", metavar="tls/HOST:PORT",
        help="Where the processes reach the router; HOST goes into the router's certificate.")] = "tls/127.0.0.1:7447",
    listen: Annotated[str | None, typer.Option(
        "--listen", metavar="tls/ADDRESS:PORT", show_default="tls/0.0.0.0:PORT, PORT the --router-endpoint's",
        help="Where the router listens.")] = None,
    hosts: Annotated[list[str] | None, typer.Option(
        "--host", metavar="NAME", show_default="none",
        help="Another name or address of the router's host for its certificate (repeatable).")] = None,
    run: Annotated[str, typer.Option(
        "--run", metavar="ID", show_default="*: every run",
        help="Allow only run ID's keys (ncs/ID/...; processes started by hand with --run-id ID).")] = "*",
    days: Annotated[int, typer.Option("--days", metavar="N", parser=values.integer(1, "a whole number of days"),
                                      help="How long the certificates are valid.")] = 365,
    router_dir: Annotated[Path | None, typer.Option(
        "--router-dir", metavar="DIR", show_default="OUT_DIR",
        help="Where OUT_DIR will be on the router's host (router.json5 names its usrpwd.txt by absolute path).")
    ] = None,
    force: Annotated[bool, typer.Option("--force", help="Replace OUT_DIR if it exists.")] = False,
) -> None:
    request = SecureRequest(out_dir, router_endpoint, listen, tuple(hosts or ()), run, days, router_dir, force)
    files = write_secure_config(request)
    secret = sum(1 for mode in files.values() if mode == 0o600)
    console.print(f"wrote {len(files)} files to {escape(str(out_dir))} ({secret} of them secret, mode 600); "
                  f"router listens on {request.router_listen}, processes connect to {request.router_endpoint}, "
                  f"ACL for {'every run' if run == '*' else 'run ' + run}")
    console.print(f"  ncs router --zenoh-config {escape(str(out_dir / 'router.json5'))}")
    console.print(f"  ncs run --zenoh-config '{escape(str(out_dir))}/{{role}}.json5'   "
                  "(or ncs plant|controller|relay|monitor|start --zenoh-config <role>.json5 on each host)")


def router(
    zenoh_config: ZenohConfigOption = None,
    listen: ListenOption = None,
) -> None:
    """Run a Zenoh router (a Python session; no zenohd needed) until Ctrl-C or SIGTERM."""
    options = ZenohOptions("router", (), tuple(listen or ()), str(zenoh_config) if zenoh_config else None,
                           insecure=True)

    def ready(endpoints: list[str]) -> None:
        console.print(f"router: listening on {', '.join(endpoints) or 'no endpoint'} (Ctrl-C to stop)")

    run_router(options, ready)


def register(app: typer.Typer) -> None:
    """Add ``secure-config`` and ``router`` to ``app``."""
    app.command("secure-config", help=SECURE_HELP)(secure_config)
    app.command("router")(router)
