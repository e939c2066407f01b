"""Invoking the ``ncs`` application in-process for the command tests, or as the processes a user starts."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from typing import Any
from unittest import mock

import typer.main
import typer.testing
from typer.testing import CliRunner

from ncs.cli.app import app, click_command


def _command_of(application: Any) -> Any:
    return click_command() if application is app else typer.main.get_command(application)


class _Runner(CliRunner):
    """typer's CliRunner, given ncs's command tree built once (typer would build it anew per call)."""

    def invoke(self, *args: Any, **kwargs: Any) -> Any:
        with mock.patch.object(typer.testing, "_get_command", _command_of):
            return super().invoke(*args, **kwargs)


RUNNER = _Runner()
ROOT = Path(__file__).resolve().parent.parent


def invoke_ok(*args: object) -> Any:
    """Run ``ncs ARGS…`` and insist that it succeeded, showing its output if not."""
    result = RUNNER.invoke(app, [str(a) for a in args])
    assert result.exit_code == 0, result.output
    return result


def ncs_env() -> dict[str, str]:
    """The environment with ``ncs`` on the PATH, as after pip install."""
    return {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}",
            "COLUMNS": "200"}


def stop_all(processes: list[subprocess.Popen]) -> None:
    """Terminate the processes still running, then kill those that have not exited 10 s later."""
    for process in processes:
        if process.poll() is None:
            process.terminate()
    for process in processes:
        try:
            process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()
