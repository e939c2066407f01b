"""The children's command line (ncs.cli.process_app): ncs's process commands, as ncs has them, and nothing heavier."""

from __future__ import annotations

import json
import subprocess
import sys

import typer.main

from ncs.cli import process_app
from ncs.cli.app import app
from ncs.runtime.launch import CHILD_MODULE

PROCESS_COMMANDS = ("plant", "controller", "relay", "monitor", "fleet-plant", "fleet-controller", "fleet-relay",
                    "fleet-monitor")


def _options(command) -> dict[str, tuple]:
    return {param.name: (tuple(param.opts), param.default, param.required) for param in command.params}


def test_the_children_run_the_process_commands_of_ncs_with_the_same_options() -> None:
    assert CHILD_MODULE == "ncs.cli.process_app"
    ncs, children = typer.main.get_command(app), process_app.click_command()
    assert sorted(children.commands) == sorted(PROCESS_COMMANDS)
    for name in PROCESS_COMMANDS:
        assert _options(children.commands[name]) == _options(ncs.commands[name]), name


def test_the_children_import_none_of_the_results_figures_or_sweeps() -> None:
    heavy = ["ncs.cli.app", "ncs.loop.summary", "ncs.experiments.rundir", "ncs.experiments.sweep",
             "ncs.experiments.table", "ncs.cli.plot_commands", "matplotlib", "dask"]
    code = f"import sys, json, ncs.cli.process_app; print(json.dumps([m for m in {heavy!r} if m in sys.modules]))"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert json.loads(result.stdout) == []
