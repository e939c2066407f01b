"""What every command writes with: the console for people, one JSON object on stdout for programs.

Tables are printed whole: on a terminal they are made to fit its width (short headers, units
in brackets, no cut cells), and into a pipe or a file, which has no width, nothing is wrapped
at 80 columns.
"""

from __future__ import annotations

import json
import math
from typing import Any

from rich.columns import Columns
from rich.console import Console
from rich.measure import Measurement
from rich.padding import Padding
from rich.table import Table
from rich.text import Text

from ncs.config.scenario import ScenarioConfig

#: The console every command prints its tables and messages on. Text is printed as typed: a unit
#: in brackets (``[s]``) is not markup (ask for markup with ``console.print(…, markup=True)``).
console = Console(markup=False)
#: Progress notes that must not mix with a --json object on stdout.
notes = Console(stderr=True, markup=False, highlight=False)


def _widen_off_a_terminal() -> None:
    if not console.is_terminal:
        # A pipe or file has no width to respect; 80 columns would fold every id and header.
        console.width = max(console.width, 200)


_widen_off_a_terminal()


def fit_consoles() -> None:
    """Make the consoles again for this process's stdout and stderr: a child forked from a command
    run on a terminal has that command's, and colours and width are set when a console is made."""
    console.__init__(markup=False)
    notes.__init__(stderr=True, markup=False, highlight=False)
    _widen_off_a_terminal()

#: Units of the summary fields that people read (docs/summary.md has them all).
UNITS = {"duration_s": "s", "dt": "s", "wall_s": "s", "iae_ss": "‖e‖·s", "iac_ss": "‖u‖·s",
         "min_inter_event_s": "s", "mean_inter_event_s": "s", "ultimate_set_violation": "‖e‖",
         "n_updates": "control updates", "n_samples": "samples", "messages": "messages", "reduction": "fraction",
         "seed": "", "created": "",
         "p50": "ms", "p99": "ms", "max": "ms"}
#: What the units of the tracking metrics stand for, for a table's caption.
METRIC_UNITS_NOTE = ("IAE_ss = ∫‖e‖dt over [T/2, T] with e = (x_e [m], y_e [m], θ_e [rad]); "
                     "IAC_ss = ∫‖u‖dt with u = (v [m/s], ω [rad/s])")


def header(name: str, unit: str) -> str:
    """A column header with its unit: ``IAE_ss [‖e‖·s]``."""
    return f"{name} [{unit}]" if unit else name


def network_name(config: ScenarioConfig) -> str:
    """The network as a heading names it: the profile, else ``ideal`` or ``custom``."""
    return config.network.profile or ("ideal" if config.network.is_ideal else "custom")


def scenario_heading(config: ScenarioConfig, seed: int, clock: str, law: str | None = None,
                     network: str | None = None) -> str:
    """``event trigger, cl_smc, 50 s, seed 0, lockstep clock, network ideal``; ``law`` and ``network``
    in place of the scenario's own law and ``network …`` (what ran, where that was not the scenario's)."""
    return (f"{config.trigger.kind} trigger, {law or config.controller.law}, {config.duration:g} s, seed {seed}, "
            f"{clock} clock, {network or f'network {network_name(config)}'}")


def new_table(title: str, caption: str | None = None) -> Table:
    """A table whose headers are never cut (they wrap at spaces if they must)."""
    return Table(title=title, caption=caption, title_justify="left", caption_justify="left")


def add_columns(table: Table, names: list[str], numeric: set[str] | None = None) -> None:
    """Columns that fold rather than cut a long value; ``numeric`` ones right-aligned."""
    numeric = numeric or set()
    for name in names:
        table.add_column(name, justify="right" if name in numeric else "left", overflow="fold")


def _finite(value: Any) -> Any:
    """JSON has no NaN: report it as null."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def print_json(payload: dict[str, Any]) -> None:
    """Print one JSON object on stdout."""
    clean = json.loads(json.dumps(payload, default=_finite), parse_constant=lambda _: None)
    # print, not sys.stdout.write: with stdout closed (ncs … >&-) Python's stdout is None, and print
    # then writes nothing, as every other command's output.
    print(json.dumps(clean, indent=2, sort_keys=True))


def print_grid(title: str, headers: list[str], rows: list[list[str]], numeric: set[str] | None = None,
               caption: str | None = None, row_styles: list[str | None] | None = None) -> None:
    """A table of ``rows``; on a terminal too narrow for it, each row as a short block instead.

    Nothing is cut or folded mid-word: a row that does not fit across becomes its first cell on
    one line and ``header value`` pairs on the next, wrapped at spaces.
    """
    styles = row_styles or [None] * len(rows)
    table = new_table(title, caption)
    add_columns(table, headers, numeric)
    for row, style in zip(rows, styles, strict=True):
        table.add_row(*row, style=style)
    natural = Measurement.get(console, console.options.update(max_width=10_000), table).maximum
    if not console.is_terminal or natural <= console.width:
        console.print(table)
        return
    console.print(title, style="bold")
    for row, style in zip(rows, styles, strict=True):
        first, *rest = row
        console.print(f"  {first}", style=style or "bold")
        pairs = [Text(f"{h} {v}", style=style or "") for h, v in zip(headers[1:], rest, strict=True)
                 if v not in ("", "–")]
        console.print(Padding(Columns(pairs, padding=(0, 2)), (0, 0, 0, 4)))
    if caption:
        console.print(caption, style="dim")


def warn_if_behind(summary: dict[str, Any], name: str = "") -> str | None:
    """Say on stderr, in one line, that a realtime run's machine did not keep the loop's pace
    (the summary's ``kept_up`` false, for a fleet its latest robot's); the line, or None."""
    if summary.get("kind") == "fleet":
        timing = summary["fleet"].get("timing") or {}
        late, behind = timing.get("tick_lateness_ms") or {}, timing.get("kept_up") is False
        whose = f"robot {late.get('robot')}'s "
    else:
        late, behind, whose = summary.get("tick_lateness_ms") or {}, summary.get("kept_up") is False, "the plant's "
    if not behind:
        return None
    line = (f"warning: {name + ': ' if name else ''}this machine did not keep the realtime loop's pace: {whose}tick "
            f"lateness p99 {late['p99']:.1f} ms against a sample period of {summary['dt'] * 1e3:g} ms, so the run's "
            f"latencies and tracking measure the machine's load, not the network (run fewer robots, or use "
            f"--clock lockstep)")
    notes.print(line, soft_wrap=True)
    return line
