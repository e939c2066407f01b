"""The ``ncs`` Typer application."""

from __future__ import annotations

import json
import math
import sys
import time
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.table import Table

from cli.scenario_options import (
    AllowOption,
    ConfigOption,
    DurationOption,
    JsonOption,
    LawOption,
    SeedOption,
    SetOption,
    TriggerOption,
    build_config,
)
from scenario.errors import TestbedError

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="Networked-control testbed over Eclipse Zenoh.")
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


@app.command()
def simulate(
    config: ConfigOption = None,
    set_: SetOption = None,
    seed: SeedOption = 0,
    trigger: TriggerOption = None,
    law: LawOption = None,
    duration: DurationOption = None,
    allow_violations: AllowOption = False,
    as_json: JsonOption = False,
) -> None:
    """Run the closed loop in one process with no network (the reference run)."""
    from scenario.metrics import compute_metrics
    from scenario.simulation import simulate as run_simulation

    scenario = build_config(config, set_, trigger, law, duration, allow_violations)
    started = time.perf_counter()
    trace = run_simulation(scenario, seed)
    wall = time.perf_counter() - started
    metrics = compute_metrics(trace, scenario)
    payload = {**metrics.as_dict(), "seed": seed, "wall_s": wall,
               "trigger": scenario.trigger.kind, "law": scenario.controller.law}
    if as_json:
        print_json(payload)
        return
    table = Table(title=f"ncs simulate ({scenario.controller.law}, {scenario.trigger.kind} trigger, seed {seed})")
    table.add_column("metric")
    table.add_column("value", justify="right")
    for key, value in payload.items():
        table.add_row(key, f"{value:.4g}" if isinstance(value, float) else str(value))
    console.print(table)


@app.command("table")
def table_command(
    seeds: Annotated[int, typer.Option("--seeds", help="Number of disturbance seeds (0 … N−1).")] = 10,
    config: ConfigOption = None,
    set_: SetOption = None,
    duration: DurationOption = None,
    allow_violations: AllowOption = False,
    as_json: JsonOption = False,
) -> None:
    """Reproduce Table I in simulation: N_up, IAE_ss, IAC_ss with and without concurrent learning."""
    from scenario.table import LAW_LABELS, PAPER_TABLE_I, TABLE_METRICS, improvement_verdicts, table_one

    scenario = build_config(config, set_, "event", None, duration, allow_violations)
    rows = table_one(scenario, list(range(seeds)))
    verdicts = improvement_verdicts(rows)
    if as_json:
        print_json({
            "seeds": seeds,
            "rows": {row.law: {m: {"mean": row.mean(m), "std": row.std(m), "paper": PAPER_TABLE_I[row.law][m]}
                               for m in TABLE_METRICS} for row in rows},
            "concurrent_learning_improves": verdicts,
        })
        return
    table = Table(title=f"Table I in simulation ({seeds} seeds, mean ± std; paper's hardware value in brackets)")
    table.add_column("RBFNN weight update")
    for name in ("N_up", "IAE_ss", "IAC_ss"):
        table.add_column(name, justify="right")
    for row in rows:
        cells = [f"{row.mean(m):.4g} ± {row.std(m):.2g} [{PAPER_TABLE_I[row.law][m]}]" for m in TABLE_METRICS]
        table.add_row(LAW_LABELS[row.law], *cells)
    console.print(table)
    for metric, better in verdicts.items():
        console.print(f"concurrent learning {'lowers' if better else 'does not lower'} {metric}")


def main() -> None:
    """Console entry point: report testbed errors as one line and a non-zero exit."""
    try:
        app()
    except TestbedError as exc:
        Console(stderr=True).print(f"[bold red]error:[/] {exc}")
        sys.exit(2)


if __name__ == "__main__":
    main()
