"""Invoking the ``ncs`` application in-process for the command tests."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from typer.testing import CliRunner

from ncs.cli.app import app

RUNNER = CliRunner()
ROOT = Path(__file__).resolve().parent.parent


def invoke_ok(*args: object) -> Any:
    """Run ``ncs ARGS…`` and insist that it succeeded, showing its output if not."""
    result = RUNNER.invoke(app, [str(a) for a in args])
    assert result.exit_code == 0, result.output
    return result
