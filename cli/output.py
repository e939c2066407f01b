"""What every command writes with: the console for people, one JSON object on stdout for programs."""

from __future__ import annotations

import json
import math
import sys
from typing import Any

from rich.console import Console

#: The console every command prints its tables and messages on.
console = Console()


def _finite(value: Any) -> Any:
    """JSON has no NaN: report it as null."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def print_json(payload: dict[str, Any]) -> None:
    """Print one JSON object on stdout."""
    clean = json.loads(json.dumps(payload, default=_finite), parse_constant=lambda _: None)
    sys.stdout.write(json.dumps(clean, indent=2, sort_keys=True) + "\n")
