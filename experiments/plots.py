"""Drawing the panels of :mod:`experiments.figure_data` with matplotlib (Agg, PNG and SVG).

Nothing that computes imports this module, and this module imports matplotlib only
inside its functions: the numerical core and the process commands never pay for it.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ncs.core.errors import ConfigError
from ncs.experiments.figure_data import GridMap, Panel, Series

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

FORMATS = ("png", "svg")
#: Small PNGs for the repository, still legible.
DPI = 110
GROUP_LINESTYLES = ("-", "--", ":", "-.")


def parse_formats(text: str) -> tuple[str, ...]:
    """``"png,svg"`` → ``("png", "svg")``, refusing formats other than PNG and SVG."""
    formats = tuple(f.strip().lower() for f in text.split(",") if f.strip())
    bad = [f for f in formats if f not in FORMATS]
    if bad or not formats:
        raise ConfigError(f"--format: expected a comma-separated subset of {', '.join(FORMATS)}, got {text!r}")
    return formats


def _pyplot():
    import matplotlib

    # Agg before pyplot: figures are files here, and there may be no display at all.
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _draw_series(ax: Axes, series: Series, color: str, linestyle: str) -> None:
    label = series.label
    if series.style == "line":
        ax.plot(series.x, series.y, color=color, linestyle=linestyle, linewidth=1.0, label=label)
    elif series.style == "step":
        ax.step(series.x, series.y, where="post", color=color, linestyle=linestyle, linewidth=1.0, label=label)
    elif series.style == "stem":
        ax.vlines(series.x, 0.0, series.y, color=color, linewidth=0.6, alpha=0.7)
        ax.plot(series.x, series.y, marker="o", markersize=2.5, linestyle="none", color=color, label=label)
    elif series.style == "scatter":
        ax.plot(series.x, series.y, marker="o", markersize=5, linestyle="none", color=color, alpha=0.8, label=label)
        for x, y, text in zip(series.x, series.y, series.point_labels, strict=False):
            if text:
                ax.annotate(text, (x, y), textcoords="offset points", xytext=(4, 4), fontsize=7)
    elif series.style == "hline":
        ax.plot(series.x, series.y, color="black", linestyle="--", linewidth=0.9, label=label)
    elif series.style == "dashed":
        ax.plot(series.x, series.y, color="0.4", linestyle="--", linewidth=1.0, label=label)
    else:  # pragma: no cover - Literal guards it
        raise ConfigError(f"series style: expected one of line, step, stem, scatter, hline, dashed, "
                          f"got {series.style!r}")


def draw_panel(ax: Axes, panel: Panel) -> None:
    """Draw one panel: colour by the series' place in its run, line style by run."""
    groups: list[str] = []
    for series in panel.series:
        if series.group and series.group not in groups:
            groups.append(series.group)
    index_in_group: dict[str, int] = {}
    for series in panel.series:
        slot = index_in_group.get(series.group, 0)
        index_in_group[series.group] = slot + 1
        # Series shared by all runs (reference, threshold) have no group and draw in their own style.
        group_index = groups.index(series.group) if series.group in groups else 0
        linestyle = GROUP_LINESTYLES[group_index % len(GROUP_LINESTYLES)]
        color = f"C{(slot + 3 * group_index) % 10}"
        _draw_series(ax, series, color, linestyle)
    ax.set_title(panel.title, fontsize=10)
    ax.set_xlabel(panel.xlabel)
    ax.set_ylabel(panel.ylabel)
    if panel.log_y:
        ax.set_yscale("log")
    if panel.log_x:
        ax.set_xscale("log")
    if any(series.point_labels for series in panel.series):
        # Room for the point labels inside the axes, where constrained layout keeps them.
        ax.margins(x=0.25, y=0.12)
    if panel.integer_y:
        from matplotlib.ticker import MaxNLocator

        ax.yaxis.set_major_locator(MaxNLocator(integer=True))
    if panel.equal_aspect:
        ax.set_aspect("equal", adjustable="datalim")
    if panel.note:
        ax.text(0.02, 0.97, panel.note, transform=ax.transAxes, fontsize=8, va="top",
                bbox={"boxstyle": "round", "facecolor": "white", "alpha": 0.8, "edgecolor": "0.7"})
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="best", framealpha=0.8)


def draw_panels(panels: Sequence[Panel], title: str, ncols: int = 2, panel_size: tuple[float, float] = (5.2, 2.9)
                ) -> Figure:
    """One figure with ``panels`` on a grid of ``ncols`` columns."""
    plt = _pyplot()
    nrows = -(-len(panels) // ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(panel_size[0] * ncols, panel_size[1] * nrows),
                             layout="constrained", squeeze=False)
    flat = axes.ravel()
    for ax, panel in zip(flat, panels, strict=False):
        draw_panel(ax, panel)
    for ax in flat[len(panels):]:
        ax.set_visible(False)
    fig.suptitle(title, fontsize=12)
    return fig


def save_figure(fig: Figure, out_dir: Path, stem: str, formats: Sequence[str] = FORMATS) -> list[Path]:
    """Write ``fig`` as ``out_dir/stem.<format>`` for each format, close it, return the paths."""
    plt = _pyplot()
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for fmt in formats:
        path = out_dir / f"{stem}.{fmt}"
        fig.savefig(path, dpi=DPI, format=fmt)
        paths.append(path)
    plt.close(fig)
    return paths


def draw_grid_maps(maps: Sequence[GridMap], title: str, ncols: int = 2) -> Figure:
    """Annotated heat maps of a two-parameter sweep, one per metric and trigger.

    Maps of one metric share a logarithmic colour scale, so colours compare across triggers
    even when the metric spans decades (N_up from tens to 5001).
    """
    from matplotlib.colors import LogNorm

    plt = _pyplot()
    nrows = -(-len(maps) // ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(5.0 * ncols, 3.6 * nrows), layout="constrained", squeeze=False)
    flat = axes.ravel()
    norms = {}
    for metric in {g.metric for g in maps}:
        values = np.concatenate([g.values[np.isfinite(g.values)] for g in maps if g.metric == metric])
        positive = values[values > 0]
        norms[metric] = LogNorm(positive.min(), positive.max()) if positive.size else None
    for ax, grid in zip(flat, maps, strict=False):
        norm = norms[grid.metric]
        image = ax.imshow(grid.values, cmap="viridis", aspect="auto", origin="lower", norm=norm)
        ax.set_xticks(range(len(grid.columns)), grid.columns)
        ax.set_yticks(range(len(grid.rows)), grid.rows)
        ax.set_xlabel(grid.column_key)
        ax.set_ylabel(grid.row_key)
        ax.set_title(grid.title, fontsize=10)
        for (i, j), value in np.ndenumerate(grid.values):
            if np.isfinite(value):
                # Dark text on the light end of the colour map, light on the dark end.
                light = norm is not None and value > 0 and norm(value) > 0.5
                ax.text(j, i, format(value, grid.fmt), ha="center", va="center", fontsize=8,
                        color="black" if light else "white")
        fig.colorbar(image, ax=ax, shrink=0.85)
    for ax in flat[len(maps):]:
        ax.set_visible(False)
    fig.suptitle(title, fontsize=12)
    return fig
