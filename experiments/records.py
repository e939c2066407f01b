"""Lists of flat records written as CSV (exact) and Markdown (rounded for reading)."""

from __future__ import annotations

import csv
import io
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ncs.loop.tracefile import write_bytes_atomic

#: Significant digits of floats in Markdown tables.
MD_DIGITS = 4


def write_records_csv(path: Path, columns: Sequence[str], records: Sequence[dict[str, Any]]) -> None:
    """One row per record; floats as ``repr``, which round-trips every bit. The file is replaced
    whole (:func:`~loop.tracefile.write_bytes_atomic`): a failed or killed write leaves the one before."""
    handle = io.StringIO(newline="")
    writer = csv.DictWriter(handle, fieldnames=list(columns), extrasaction="ignore")
    writer.writeheader()
    for record in records:
        writer.writerow({k: repr(v) if isinstance(v, float) else v for k, v in record.items()})
    write_bytes_atomic(Path(path), handle.getvalue().encode())


def format_cell(value: Any, digits: int = MD_DIGITS) -> str:
    """A value for a human: floats to ``digits`` significant digits, None as a dash."""
    if value is None:
        return "–"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.{digits}g}"
    return str(value)


def records_markdown(columns: Sequence[str], records: Sequence[dict[str, Any]], numeric: Sequence[str] = ()) -> str:
    """A Markdown table of ``records``; the ``numeric`` columns are right-aligned."""
    lines = ["| " + " | ".join(columns) + " |",
             "|" + "".join("---:|" if c in numeric else "---|" for c in columns)]
    for record in records:
        lines.append("| " + " | ".join(format_cell(record.get(c)) for c in columns) + " |")
    return "\n".join(lines) + "\n"
