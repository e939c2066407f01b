"""Drawing the panels of :mod:`experiments.figure_data` with matplotlib (Agg, PNG and SVG).

Nothing that computes imports this module, and this module imports matplotlib only
inside its functions: the numerical core and the process commands never pay for it.
"""

from __future__ import annotations

import math
import textwrap
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ncs.core.errors import ConfigError
from ncs.experiments.figure_data import GridMap, Panel, Series, axis_label, split_unit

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


#: Colours of the runs of a panel with one quantity per run (event, time, …).
GROUP_COLOURS = ("C0", "C3", "C2", "C4")
#: Colours of a Pareto figure's fronts, one per condition (none of the triggers' colours).
FRONT_COLOURS = ("C1", "C2", "C4", "C5")


def _draw_series(ax: Axes, series: Series, color: str, linestyle: str) -> None:
    label = series.label
    if series.style == "line":
        ax.plot(series.x, series.y, color=color, linestyle=linestyle, linewidth=1.0, label=label,
                zorder=2.5 if series.on_top else None)
    elif series.style == "step":
        ax.step(series.x, series.y, where="post", color=color, linestyle=linestyle, linewidth=1.0, label=label,
                zorder=2.5 if series.on_top else None)
    elif series.style == "stem":
        ax.vlines(series.x, 0.0, series.y, color=color, linewidth=0.6, alpha=0.7)
        ax.plot(series.x, series.y, marker="o", markersize=2.5, linestyle="none", color=color, label=label)
    elif series.style == "scatter":
        ax.plot(series.x, series.y, marker="o", markersize=5, linestyle="none", color=color, alpha=0.85,
                label=label)
    elif series.style == "front":
        # The front's points ringed and joined, so that even a front of one point shows; a
        # condition's front (one per network, fleet …) keeps the colour and takes its own line style.
        ax.step(series.x, series.y, where="post", color=color, linestyle=linestyle, linewidth=1.2, label=label,
                marker="o", markersize=9, markerfacecolor="none", markeredgewidth=1.2, zorder=1)
    elif series.style == "hline":
        ax.plot(series.x, series.y, color="black", linestyle="--", linewidth=0.9, label=label)
    elif series.style == "dashed":
        # Dotted black: a run's own dashed line (time-triggered) must not look like the reference.
        ax.plot(series.x, series.y, color="black", linestyle=":", linewidth=1.1, label=label)
    else:  # pragma: no cover - Literal guards it
        raise ConfigError(f"series style: expected one of line, step, stem, scatter, front, hline, dashed, "
                          f"got {series.style!r}")


def _annotate_points(ax: Axes, panel: Panel, fontsize: float = 7.0) -> None:
    """Label the labelled points inside the axes, each on the first side where it overlaps no other label.

    Sizes are estimated from the font size and the axes' size (no drawing needed): a character
    is about 0.6 em wide, a line 1.3 em high.
    """
    ax.get_xlim(), ax.get_ylim()  # settle the limits
    to_axes = ax.transScale + ax.transLimits  # data → fraction of the axes
    box = ax.get_position()
    width_pt = box.width * ax.figure.get_figwidth() * 72
    height_pt = box.height * ax.figure.get_figheight() * 72
    placed: list[tuple[float, float, float, float]] = []
    for series in panel.series:
        for x, y, text in zip(series.x, series.y, series.point_labels, strict=False):
            if not text:
                continue
            fx, fy = to_axes.transform((x, y))
            w, h = 0.6 * fontsize * len(text) / width_pt, 1.3 * fontsize / height_pt
            gap_x, gap_y = 6 / width_pt, 4 / height_pt
            sides = [(dx, dy) for dx in ((1, -1) if fx <= 0.55 else (-1, 1)) for dy in (1, -1)]
            chosen, chosen_box = sides[0], None
            for dx, dy in sides:
                x0 = fx + gap_x if dx > 0 else fx - gap_x - w
                y0 = fy + gap_y if dy > 0 else fy - gap_y - h
                candidate = (x0, y0, x0 + w, y0 + h)
                inside = candidate[0] >= 0 and candidate[2] <= 1 and candidate[1] >= 0 and candidate[3] <= 1
                free = not any(candidate[0] < b[2] and b[0] < candidate[2] and candidate[1] < b[3] and
                               b[1] < candidate[3] for b in placed)
                if inside and free:
                    chosen, chosen_box = (dx, dy), candidate
                    break
                if chosen_box is None and inside:
                    chosen, chosen_box = (dx, dy), candidate
            if chosen_box is not None:
                placed.append(chosen_box)
            dx, dy = chosen
            ax.annotate(text, (x, y), textcoords="offset points", xytext=(6 * dx, 4 * dy),
                        ha="left" if dx > 0 else "right", va="bottom" if dy > 0 else "top", fontsize=fontsize,
                        annotation_clip=True)


def _plain_ticks(axis: object, decades: float = 2.0) -> None:
    """Tick labels as plain numbers (20, 50, 100), not 2×10¹, on a logarithmic axis too; 1-2-5 ticks
    over up to three ``decades``, one a decade beyond (twelve labels would crowd a short axis)."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    subs = (1.0, 2.0, 5.0) if decades <= 3 else (1.0,)
    axis.set_major_locator(LogLocator(base=10, subs=subs))  # type: ignore[attr-defined]
    axis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))  # type: ignore[attr-defined]
    axis.set_minor_formatter(NullFormatter())  # type: ignore[attr-defined]


def draw_panel(ax: Axes, panel: Panel) -> None:
    """Draw one panel.

    A panel with several quantities per run (x_e, y_e, θ_e) colours each quantity alike in every
    run and tells the runs apart by line style, with one legend entry per quantity and one per
    run; a panel with one quantity per run colours the runs. Series on the right axis get a y
    axis of their own (``Panel.ylabel_right``).
    """
    from matplotlib.lines import Line2D

    groups = list(dict.fromkeys(s.group for s in panel.series if s.group))
    variables = list(dict.fromkeys(s.variable for s in panel.series if s.group and s.variable))
    by_variable = len(variables) > 1
    right = ax.twinx() if any(s.axis == "right" for s in panel.series) else None
    fronts = [id(s) for s in panel.series if s.style == "front"]  # by identity: a Series holds arrays
    for series in panel.series:
        target = right if (series.axis == "right" and right is not None) else ax
        group_index = groups.index(series.group) if series.group in groups else 0
        linestyle = GROUP_LINESTYLES[group_index % len(GROUP_LINESTYLES)]
        if by_variable and series.variable in variables:
            color = f"C{variables.index(series.variable) % 10}"
        else:
            color = GROUP_COLOURS[group_index % len(GROUP_COLOURS)]
        if series.style == "front":
            # One colour and line style per condition's front (a front of one point shows no line).
            index = fronts.index(id(series))
            linestyle = GROUP_LINESTYLES[index % len(GROUP_LINESTYLES)]
            color = FRONT_COLOURS[index % len(FRONT_COLOURS)]
        _draw_series(target, series, color, linestyle)
    ax.set_title(panel.title, fontsize=10)
    ax.set_xlabel(panel.xlabel)
    ax.set_ylabel(panel.ylabel)
    if right is not None:
        right.set_ylabel(panel.ylabel_right)
        on_right = [s.variable for s in panel.series if s.axis == "right" and s.variable]
        if by_variable and len(set(on_right)) == 1:
            # One quantity on the right axis: its axis in its colour.
            color = f"C{variables.index(on_right[0]) % 10}"
            right.yaxis.label.set_color(color)
            right.tick_params(axis="y", colors=color)
    if panel.log_y:
        ax.set_yscale("log")
        low, high = ax.get_ylim()
        if 0 < low < high < 10 * low:
            # Less than a decade (a time-triggered run's Δt is dt throughout): a decade around it, else
            # every tick of the axis read 10⁻² and rounding noise looked like steps.
            middle = math.sqrt(low * high)
            ax.set_ylim(middle / math.sqrt(10), middle * math.sqrt(10))
        low, high = ax.get_ylim()
        if 0 < low < high:  # room around the extreme points, which autoscaling put on the frame
            low, high = low / 1.3, high * 1.3
            ax.set_ylim(low, high)
        _plain_ticks(ax.yaxis, math.log10(high / low) if 0 < low < high else 2.0)
    if panel.log_x:
        ax.set_xscale("log")
        _plain_ticks(ax.xaxis)
    if panel.xlim is not None:
        ax.set_xlim(*panel.xlim)
    if panel.ylim is not None:
        ax.set_ylim(*panel.ylim)
    if any(series.point_labels for series in panel.series):
        ax.margins(x=0.08, y=0.1)
        _annotate_points(ax, panel)
    if panel.integer_y:
        from matplotlib.ticker import MaxNLocator

        ax.yaxis.set_major_locator(MaxNLocator(integer=True))
    if panel.equal_aspect:
        # The box, not the data's range, takes the aspect: a stretched x range left most of it empty.
        ax.set_aspect("equal", adjustable="box")
    if right is not None:
        _align_zeros(ax, right)
    if panel.note:
        ax.text(0.02, 0.97, panel.note, transform=ax.transAxes, fontsize=8, va="top",
                bbox={"boxstyle": "round", "facecolor": "white", "alpha": 0.8, "edgecolor": "0.7"})
    ax.grid(True, alpha=0.3)
    legend_ax = right if right is not None else ax
    if by_variable and len(groups) > 1:
        handles = [Line2D([], [], color=f"C{i % 10}", linewidth=1.2, label=v) for i, v in enumerate(variables)]
        handles += [Line2D([], [], color="0.35", linewidth=1.0, label=g,
                           linestyle=GROUP_LINESTYLES[i % len(GROUP_LINESTYLES)]) for i, g in enumerate(groups)]
        handles += [h for h in (ax.get_legend_handles_labels()[0]) if h.get_label() in
                    {s.label for s in panel.series if not s.group}]
    else:
        handles = ax.get_legend_handles_labels()[0] + (right.get_legend_handles_labels()[0] if right else [])
    if panel.legend_note:  # a line of text in the legend, which finds room where a note box may not
        handles.append(Line2D([], [], linestyle="none", label=panel.legend_note))
    if panel.equal_aspect:
        # Beside the box, in the room its aspect leaves: inside, it covered the trajectory.
        legend_ax.legend(handles=handles, fontsize=7, framealpha=0.85, loc="upper left", bbox_to_anchor=(1.02, 1.0),
                         borderaxespad=0.0)
        return
    legend_ax.legend(handles=handles, fontsize=7, framealpha=0.85, ncol=2 if len(handles) > 4 else 1,
                     loc=_emptiest_corner(ax, right, panel) if right is not None else "best")


def _align_zeros(left: Axes, right: Axes) -> None:
    """Put the two y axes' zeros level (the grid follows the left one), so that x_e beside θ_e and v
    beside ω read against one zero line: the axis that needs the smaller widening is widened."""
    limits = [left.get_ylim(), right.get_ylim()]
    if left.get_yscale() != "linear" or right.get_yscale() != "linear" or \
            not all(low < 0 < high for low, high in limits):
        return
    below = [-low / (high - low) for low, high in limits]  # each axis's share below its zero

    def widened(i: int) -> tuple[float, float]:  # axis i's limits with its zero at the other's height
        low, high = limits[i]
        share = below[1 - i]
        span = max(-low / share, high / (1 - share))
        return -share * span, (1 - share) * span

    growth = [(widened(i)[1] - widened(i)[0]) / (limits[i][1] - limits[i][0]) for i in (0, 1)]
    i = 0 if growth[0] < growth[1] else 1
    (left, right)[i].set_ylim(*widened(i))


#: Where a legend may go, and the part of the axes (x0, y0, x1, y1 in axes fractions) it would cover.
LEGEND_SPOTS = {"upper right": (0.6, 0.6, 1.0, 1.0), "upper left": (0.0, 0.6, 0.4, 1.0),
                "lower right": (0.6, 0.0, 1.0, 0.4), "lower left": (0.0, 0.0, 0.4, 0.4),
                "center right": (0.6, 0.3, 1.0, 0.7), "upper center": (0.3, 0.6, 0.7, 1.0),
                "lower center": (0.3, 0.0, 0.7, 0.4)}


def _emptiest_corner(ax: Axes, right: Axes, panel: Panel) -> str:
    """The legend spot over the fewest points of both y axes (matplotlib's "best" sees one axes only)."""
    counts = dict.fromkeys(LEGEND_SPOTS, 0)
    for series in panel.series:
        target = right if series.axis == "right" else ax
        target.get_xlim(), target.get_ylim()
        if series.x.size == 0:
            continue
        step = max(1, series.x.size // 500)
        points = (target.transScale + target.transLimits).transform(
            np.column_stack([series.x[::step], series.y[::step]]))
        for spot, (x0, y0, x1, y1) in LEGEND_SPOTS.items():
            inside = (points[:, 0] >= x0) & (points[:, 0] <= x1) & (points[:, 1] >= y0) & (points[:, 1] <= y1)
            counts[spot] += int(np.count_nonzero(inside))
    return min(LEGEND_SPOTS, key=lambda spot: counts[spot])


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
    _fit_title(fig, title)
    return fig


def _fit_title(fig: Figure, title: str, fontsize: float = 12.0) -> None:
    """``title`` on as few lines as fit the figure's width, measured as drawn: a compare's long title
    was cut at both ends, and a count of characters an inch wrapped titles that fitted on one line."""
    renderer = fig.canvas.get_renderer()
    width = len(title)
    while True:
        lines = textwrap.wrap(title, width=width, break_on_hyphens=False)
        text = fig.suptitle("\n".join(lines) or title, fontsize=fontsize)
        if width <= 20 or text.get_window_extent(renderer).width <= 0.96 * fig.bbox.width:
            return
        width = int(width * 0.9)


def save_figure(fig: Figure, out_dir: Path, stem: str, formats: Sequence[str] = FORMATS) -> list[Path]:
    """Write ``fig`` as ``out_dir/stem.<format>`` for each format, close it, return the paths.

    Each file is replaced whole (:func:`~loop.tracefile.write_bytes_atomic`): a failed or killed
    write leaves the figure before, never a truncated image.
    """
    import io

    from ncs.loop.tracefile import write_bytes_atomic

    plt = _pyplot()
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    try:
        for fmt in formats:
            path = out_dir / f"{stem}.{fmt}"
            image = io.BytesIO()
            fig.savefig(image, dpi=DPI, format=fmt)
            write_bytes_atomic(path, image.getvalue())
            paths.append(path)
    finally:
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
        # Numbers on the ticks and their unit on the label (0, 25, 50 … [ms], not 0, 25ms, 50ms …).
        (columns, column_unit), (rows, row_unit) = split_unit(grid.columns), split_unit(grid.rows)
        ax.set_xticks(range(len(columns)), columns)
        ax.set_yticks(range(len(rows)), rows)
        ax.set_xlabel(axis_label(grid.column_key) + (f" [{column_unit}]" if column_unit else ""))
        ax.set_ylabel(axis_label(grid.row_key) + (f" [{row_unit}]" if row_unit else ""))
        ax.set_title(grid.title, fontsize=10)
        for (i, j), value in np.ndenumerate(grid.values):
            if np.isfinite(value):
                # Dark text on the light end of the colour map, light on the dark end.
                light = norm is not None and value > 0 and norm(value) > 0.5
                ax.text(j, i, format(value, grid.fmt), ha="center", va="center", fontsize=8,
                        color="black" if light else "white")
        bar = fig.colorbar(image, ax=ax, shrink=0.85, label=grid.unit)
        if norm is not None:
            _plain_ticks(bar.ax.yaxis)
    for ax in flat[len(maps):]:
        ax.set_visible(False)
    fig.suptitle(title, fontsize=12)
    return fig
