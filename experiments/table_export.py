"""Table I as files: ``table.csv`` (full precision), ``table.md`` (for reading) and the per-seed runs."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ncs.experiments.records import write_records_csv
from ncs.experiments.table import LAW_LABELS, PAPER_TABLE_I, TABLE_METRICS, TableRow
from ncs.loop.tracefile import write_text_atomic

METRIC_HEADERS = {"n_updates": "N_up", "iae_ss": "IAE_ss", "iac_ss": "IAC_ss"}
TABLE_CSV_COLUMNS = ("law", "label", "metric", "mean", "std", "n_seeds", "paper")
RUNS_CSV_COLUMNS = ("law", "seed", *TABLE_METRICS)
#: Significant digits in the Markdown table; tests compare it to the CSV at this precision.
MD_MEAN_DIGITS = 4
MD_STD_DIGITS = 2


def table_records(rows: list[TableRow]) -> list[dict[str, Any]]:
    """One record per law and metric: mean, sample std, seed count and the paper's value."""
    return [{"law": row.law, "label": LAW_LABELS[row.law], "metric": metric, "mean": row.mean(metric),
             "std": row.std(metric), "n_seeds": len(row.seeds), "paper": PAPER_TABLE_I[row.law][metric]}
            for row in rows for metric in TABLE_METRICS]


def run_records(rows: list[TableRow]) -> list[dict[str, Any]]:
    """One record per law and seed with that run's metrics, from which every mean is taken."""
    return [{"law": row.law, "seed": seed, **{m: getattr(metrics, m) for m in TABLE_METRICS}}
            for row in rows for seed, metrics in zip(row.seeds, row.runs, strict=True)]


def render_markdown(rows: list[TableRow]) -> str:
    """Table I as Markdown: mean ± std per law, the paper's hardware value in brackets."""
    n_seeds = len(rows[0].seeds) if rows else 0
    lines = [f"Table I in simulation ({n_seeds} seeds, mean ± sample std; the paper's hardware value in brackets)",
             "",
             "| RBFNN weight update | " + " | ".join(METRIC_HEADERS[m] for m in TABLE_METRICS) + " |",
             "|---|" + "---:|" * len(TABLE_METRICS)]
    for row in rows:
        cells = [f"{row.mean(m):.{MD_MEAN_DIGITS}g} ± {row.std(m):.{MD_STD_DIGITS}g} [{PAPER_TABLE_I[row.law][m]}]"
                 for m in TABLE_METRICS]
        lines.append(f"| {LAW_LABELS[row.law]} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_table_files(out: Path, rows: list[TableRow]) -> list[Path]:
    """Write ``table.csv``, ``table.md`` and ``table_runs.csv`` into ``out``; return their paths."""
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / "table.csv", out / "table.md", out / "table_runs.csv"]
    write_records_csv(paths[0], TABLE_CSV_COLUMNS, table_records(rows))
    write_text_atomic(paths[1], render_markdown(rows))
    write_records_csv(paths[2], RUNS_CSV_COLUMNS, run_records(rows))
    return paths
