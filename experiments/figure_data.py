"""What goes into each figure, computed without matplotlib.

The drawing code in :mod:`experiments.plots` only draws the :class:`Series` of the :class:`Panel`
objects made here, so a test can check what a figure shows against ``trace.csv``
without rendering anything.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from ncs.core.errors import ConfigError

#: Mathtext, because a combining hat (ϱ̂) renders as a different letter in the default font.
RHO_HAT = r"$\hat{\varrho}$"

SeriesStyle = Literal["line", "step", "stem", "scatter", "hline", "dashed", "front"]
Columns = dict[str, np.ndarray]
#: The unit of a composite of metres and radians (s, λ, ‖Ŵ‖, ϱ̂: the paper gives none).
AU = "[a.u.]"


@dataclass(frozen=True)
class Series:
    """One plotted curve: ``y`` against ``x``, drawn as ``style``."""

    label: str
    x: np.ndarray
    y: np.ndarray
    style: SeriesStyle = "line"
    group: str = ""
    point_labels: tuple[str, ...] = ()
    #: The quantity without the run's name (``x_e`` of ``event: x_e``); a panel of several colours them alike.
    variable: str = ""
    #: Which y axis: the panel's left one, or a right one of its own unit (``Panel.ylabel_right``).
    axis: Literal["left", "right"] = "left"
    #: Drawn above the series without it (a line that another would hide); False: in panel order.
    on_top: bool = False

    def __post_init__(self) -> None:
        if self.x.shape != self.y.shape:
            raise ConfigError(f"series {self.label!r}: expected x and y of one shape, "
                              f"got {self.x.shape} and {self.y.shape}")
        if self.point_labels and len(self.point_labels) != self.x.size:
            raise ConfigError(f"series {self.label!r}: expected {self.x.size} point labels, "
                              f"got {len(self.point_labels)}")


@dataclass(frozen=True)
class Panel:
    """One axes of a figure."""

    key: str
    title: str
    xlabel: str
    ylabel: str
    series: tuple[Series, ...]
    equal_aspect: bool = False
    log_y: bool = False
    log_x: bool = False
    note: str = ""
    integer_y: bool = False
    ylabel_right: str = ""
    #: The x range drawn (every time panel spans the whole run), or None for the data's own.
    xlim: tuple[float, float] | None = None
    #: The y range drawn, or None for the data's own.
    ylim: tuple[float, float] | None = None
    #: A line of text at the end of the legend (where ``note``'s box would cover data).
    legend_note: str = ""

    def find(self, label: str) -> Series:
        """The series called ``label``."""
        for series in self.series:
            if series.label == label:
                return series
        raise KeyError(f"panel {self.key}: expected a series {label!r}, got {[s.label for s in self.series]}")


@dataclass(frozen=True)
class RunData:
    """One run's trace columns with what the figures need besides: its name and α."""

    name: str
    columns: Columns
    alpha: float
    extras: dict[str, float] = field(default_factory=dict)

    @property
    def event_times(self) -> np.ndarray:
        return self.columns["t"][self.columns["transmit"]]


def inter_event_series(columns: Columns) -> tuple[np.ndarray, np.ndarray]:
    """(t of each transmission after the first, Δt since the previous one) in s."""
    times = columns["t"][columns["transmit"]]
    # To the ns: samples lie on the grid k·dt, whose float rounding (1e-16 s) would read as changes of Δt.
    return times[1:], np.round(np.diff(times), 9)


def cumulative_updates(columns: Columns) -> np.ndarray:
    """Number of control updates up to and including each sample."""
    return np.cumsum(columns["transmit"].astype(int))


def _prefix(run: RunData, overlay: bool) -> str:
    return f"{run.name}: " if overlay else ""


def fig4_panels(runs: list[RunData]) -> list[Panel]:
    """The eight panels (a)–(h) of the paper's Fig. 4 for one run or an overlay of several.

    Parameters
    ----------
    runs
        One run, or several (event- and time-triggered) to overlay on the same axes.
    """
    if not runs:
        raise ConfigError("fig4: expected at least one run, got none")
    overlay = len(runs) > 1
    panels: dict[str, list[Series]] = {k: [] for k in "abcdefgh"}
    for index, run in enumerate(runs):
        c, p, g = run.columns, _prefix(run, overlay), run.name
        t = c["t"]
        # The overlaid runs after the first (time-triggered, dashed) are drawn above it: under the
        # event-triggered run's chattering their traces were hidden.
        top = index > 0

        def series(name: str, x: np.ndarray, y: np.ndarray, style: SeriesStyle = "line",
                   axis: Literal["left", "right"] = "left", p: str = p, g: str = g, top: bool = top) -> Series:
            return Series(f"{p}{name}", x, y, style, group=g, variable=name, axis=axis, on_top=top)

        panels["a"] += [series("x_e", t, c["x_e"]), series("y_e", t, c["y_e"]),
                        series("θ_e", t, c["theta_e"], axis="right")]
        panels["b"] += [series("s1", t, c["s1"]), series("s2", t, c["s2"])]
        panels["c"] += [series("robot", c["x"], c["y"])]
        panels["d"] += [series("‖Ŵ‖", t, c["w_norm"]), series(RHO_HAT, t, c["rho"], axis="right")]
        panels["e"] += [series("v", t, c["v"], "step"), series("ω", t, c["omega"], "step", axis="right")]
        panels["f"] += [series("λ", t, c["lam"])]
        gap_t, gaps = inter_event_series(c)
        if gaps.size > 1 and np.all(gaps == gaps[0]):
            # Periodic (every sample): one line at Δt = dt, not thousands of stems that hid the other run's.
            panels["g"] += [Series(f"{p}Δt = {gaps[0]:g} s", np.array([t[0], t[-1]]), np.full(2, gaps[0]), group=g,
                                   variable="Δt")]
        else:
            panels["g"] += [series("Δt", gap_t, gaps, "stem")]
        panels["h"] += [series("N_up", t, cumulative_updates(c).astype(float), "step")]
    first = runs[0]
    panels["c"].append(Series("reference", first.columns["x_r"], first.columns["y_r"], "dashed"))  # dotted black
    t_all = np.concatenate([r.columns["t"] for r in runs])
    span = (float(t_all.min()), float(t_all.max()))
    alphas = sorted({r.alpha for r in runs})
    for alpha in alphas:
        panels["f"].append(Series(f"α = {alpha:g}", np.array(span), np.full(2, alpha), "hline"))
    totals = {r.name: int(np.count_nonzero(r.columns["transmit"])) for r in runs}
    note = ", ".join(f"{name}: {n}" for name, n in totals.items())
    # λ from its first second on, and α: λ(0) is the initial error's (1.3 against α = 0.15), and a
    # range set by it left the sawtooth a flat band at the bottom.
    lam_top = max(1.5 * max(alphas), *(float(np.max(r.columns["lam"][r.columns["t"] >= 1.0], initial=0.0))
                                        for r in runs))
    peak_run = max(runs, key=lambda r: float(np.max(r.columns["lam"])))
    peak = int(np.argmax(peak_run.columns["lam"]))
    lam_max, t_peak = float(peak_run.columns["lam"][peak]), float(peak_run.columns["t"][peak])
    where = "λ(0)" if t_peak == 0 else f"λ({t_peak:g} s)"
    lam_note = f"{where} = {lam_max:.3g}, off scale" if lam_max > lam_top * 1.05 else ""
    lam_ylim = (0.0, lam_top * 1.05) if lam_note else None
    return [
        Panel("a", "(a) tracking error", "t [s]", "x_e, y_e [m]", tuple(panels["a"]), ylabel_right="θ_e [rad]",
              xlim=span),
        Panel("b", "(b) sliding variables", "t [s]", f"s₁, s₂ {AU}", tuple(panels["b"]), xlim=span),
        Panel("c", "(c) trajectory", "x [m]", "y [m]", tuple(panels["c"]), equal_aspect=True),
        Panel("d", "(d) NN weight norm and robust gain", "t [s]", f"‖Ŵ‖ {AU}", tuple(panels["d"]),
              ylabel_right=f"{RHO_HAT} {AU}", xlim=span),
        Panel("e", "(e) control effort", "t [s]", "v [m/s]", tuple(panels["e"]), ylabel_right="ω [rad/s]",
              xlim=span),
        Panel("f", "(f) trigger function λ(t)", "t [s]", f"λ {AU}", tuple(panels["f"]), xlim=span, ylim=lam_ylim,
              note=lam_note),
        # Log scales: Δt spans 0.01 s to seconds, N_up 1 to 5001; linear axes flatten the event run.
        Panel("g", "(g) inter-event times", "t [s]", "Δt [s] (log)", tuple(panels["g"]), log_y=True, xlim=span),
        Panel("h", "(h) cumulative control updates", "t [s]", "N_up [updates] (log)", tuple(panels["h"]), note=note,
              log_y=True, xlim=span),
    ]


def update_reduction(event_columns: Columns, time_columns: Columns) -> float:
    """1 − N_up(event)/N_up(time), the share of control updates event triggering saves."""
    n_event = int(np.count_nonzero(event_columns["transmit"]))
    n_time = int(np.count_nonzero(time_columns["transmit"]))
    if n_time == 0:
        raise ConfigError("reduction: expected a time-triggered run with updates, got none")
    return 1.0 - n_event / n_time


def steady_state(columns: Columns) -> np.ndarray:
    """Mask of the second half [T/2, T], where the paper measures IAE_ss and IAC_ss."""
    t = columns["t"]
    return t >= 0.5 * t[-1] - 1e-9


def amplitude_spectrum(signal: np.ndarray, dt: float, remove_mean: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Single-sided amplitude spectrum of a uniformly sampled signal.

    A sinusoid a·sin(2πft) whose frequency falls on a bin shows as amplitude a at f.

    Parameters
    ----------
    signal
        Samples, spaced ``dt`` apart.
    dt
        Sample interval in s.
    remove_mean
        Drop the mean first: the DC level of v (the reference speed) would dwarf the
        chattering that the spectrum is there to show.

    Returns
    -------
    Frequencies in Hz (0 … Nyquist) and amplitudes in the signal's unit.
    """
    x = np.asarray(signal, dtype=float)
    if x.ndim != 1 or x.size < 2:
        raise ConfigError(f"spectrum: expected a 1-D signal of at least 2 samples, got shape {x.shape}")
    if remove_mean:
        x = x - x.mean()
    n = x.size
    amplitude = np.abs(np.fft.rfft(x)) / n
    # Fold the negative frequencies onto the positive ones; DC and (for even n) Nyquist have no mirror.
    amplitude[1:(n + 1) // 2] *= 2.0
    return np.fft.rfftfreq(n, dt), amplitude


def fig5_panels(runs: list[RunData], dt: float) -> list[Panel]:
    """Fig. 5: ϱ̂ with and without concurrent learning, and the amplitude spectra of v and ω.

    Spectra are taken over the steady state (the second half), where chattering lives; ϱ̂ is
    drawn on a logarithmic time axis, since it settles within the first second of the run.
    The first run (with CL) is drawn above the others, which would hide it where they agree.
    """
    rho, spec_v, spec_w = [], [], []
    for i, run in enumerate(runs):
        c = run.columns
        later = c["t"] > 0  # a log axis has no t = 0
        rho.append(Series(f"{run.name}: {RHO_HAT}", c["t"][later], c["rho"][later], group=run.name, on_top=i == 0))
        mask = steady_state(c)
        f, a_v = amplitude_spectrum(c["v"][mask], dt)
        _, a_w = amplitude_spectrum(c["omega"][mask], dt)
        # DC was removed; leaving the zero bin out keeps a log axis finite.
        spec_v.append(Series(f"{run.name}: |V(f)|", f[1:], a_v[1:], group=run.name, on_top=i == 0))
        spec_w.append(Series(f"{run.name}: |Ω(f)|", f[1:], a_w[1:], group=run.name, on_top=i == 0))
    start = min(float(r.columns["t"][steady_state(r.columns)][0]) for r in runs)
    end = max(float(r.columns["t"][-1]) for r in runs)
    window = f"steady state {start:g}–{end:g} s, mean removed"
    # The curves lie within 0.2 % of each other: the final values say what the lines cannot.
    finals = f"final {RHO_HAT}: " + ", ".join(f"{r.name} {float(r.columns['rho'][-1]):.4g}" for r in runs)
    nyquist = 0.5 / dt
    return [
        Panel("rho", f"(a) robust gain estimate {RHO_HAT}", "t [s] (log)", f"{RHO_HAT} {AU}", tuple(rho), log_x=True,
              xlim=(dt, end), note=finals),
        Panel("v", f"(b) amplitude spectrum of v ({window})", "f [Hz]", "|V(f)| [m/s]",
              tuple(spec_v), log_y=True, xlim=(0.0, nyquist)),
        Panel("omega", f"(c) amplitude spectrum of ω ({window})", "f [Hz]", "|Ω(f)| [rad/s]",
              tuple(spec_w), log_y=True, xlim=(0.0, nyquist)),
    ]


def pareto_front(cost_a: np.ndarray, cost_b: np.ndarray, conditions: Sequence[str] | None = None) -> np.ndarray:
    """Mask of the points no other point beats in both costs (lower is better in both).

    With ``conditions`` (one label per point), a point competes only with the points of its own
    condition: a run on a better network is no better design.
    """
    a = np.asarray(cost_a, dtype=float)
    b = np.asarray(cost_b, dtype=float)
    if a.shape != b.shape:
        raise ConfigError(f"pareto: expected two costs of one shape, got {a.shape} and {b.shape}")
    same = np.ones((a.size, a.size), dtype=bool) if conditions is None else \
        np.equal.outer(np.asarray(conditions, dtype=object), np.asarray(conditions, dtype=object))
    if same.shape != (a.size, a.size):
        raise ConfigError(f"pareto: expected one condition per point ({a.size}), got {len(conditions)}")
    front = np.ones(a.size, dtype=bool)
    for i in range(a.size):
        dominated = same[i] & (a <= a[i]) & (b <= b[i]) & ((a < a[i]) | (b < b[i]))
        front[i] = not np.any(dominated)
    return front


#: How many points a Pareto figure labels all of; beyond it, only the front's (the rest would overlap).
LABEL_ALL_UP_TO = 12
#: How many conditions' fronts a Pareto figure draws; beyond it, none (the lines would hide the points).
MAX_FRONTS = 4


def pareto_panel(labels: list[str], n_updates: np.ndarray, iae: np.ndarray,
                 triggers: list[str] | None = None, conditions: list[str] | None = None) -> Panel:
    """Transmissions against IAE_ss for every sweep point (one series per trigger), and the Pareto front.

    Points that agree to 2 significant digits (a parameter that barely changes a
    time-triggered run) would print their labels over each other, so they share one label
    (``first … last`` for more than two). With more than :data:`LABEL_ALL_UP_TO` points only
    the front's are labelled. An axis is logarithmic only when its points span a decade.

    ``conditions`` (one label per point, e.g. ``delay=25ms``) make one front per condition
    (:func:`pareto_front`), each drawn with its own line style; with more than
    :data:`MAX_FRONTS` conditions none is drawn and the panel says where the fronts are.
    """
    x = np.asarray(n_updates, dtype=float)
    y = np.asarray(iae, dtype=float)
    kinds = list(triggers) if triggers is not None else [""] * x.size
    groups = list(conditions) if conditions is not None else [""] * x.size
    front = pareto_front(x, y, groups)
    distinct = list(dict.fromkeys(groups))
    draw_fronts = len(distinct) <= MAX_FRONTS
    merged: dict[tuple[str, str], list[int]] = {}
    for i, (xi, yi) in enumerate(zip(x, y, strict=True)):
        merged.setdefault((f"{xi:.2g}", f"{yi:.2g}"), []).append(i)
    point_labels = [""] * x.size
    label_all = x.size <= LABEL_ALL_UP_TO
    for members in merged.values():
        shown = [i for i in members if label_all or (front[i] and draw_fronts)]
        if shown:
            point_labels[shown[0]] = (" / ".join(labels[i] for i in shown) if len(shown) <= 2
                                      else f"{labels[shown[0]]} … {labels[shown[-1]]}")
    series = []
    for kind in dict.fromkeys(kinds):
        mask = np.array([k == kind for k in kinds])
        name = f"{kind}-triggered" if kind in ("event", "time") else (kind or "sweep points")
        series.append(Series(name, x[mask], y[mask], "scatter", group=kind,
                             point_labels=tuple(np.array(point_labels, dtype=object)[mask])))
    note = ""
    if draw_fronts:
        for condition in distinct:
            on = front & np.array([g == condition for g in groups])
            order = np.argsort(x[on], kind="stable")
            series.append(Series(f"Pareto front, {condition}" if condition else "Pareto front", x[on][order],
                                 y[on][order], "front"))
    else:
        note = f"{len(distinct)} conditions, a Pareto front each:\nthe Pareto column of sweep.md"
    def spans_a_decade(values: np.ndarray) -> bool:
        positive = values[np.isfinite(values) & (values > 0)]
        return bool(positive.size > 0 and positive.max() / positive.min() >= 10)

    # Log axes where the points span a decade: a linear IAE_ss axis over 0.13–36 squashed every
    # tracking run near zero (and ran below it).
    log_x, log_y = spans_a_decade(x), spans_a_decade(y)
    return Panel("pareto", "Transmissions against tracking error (lower left is better)",
                 "N_up [control updates]" + (" (log)" if log_x else ""), "IAE_ss [‖e‖·s]" + (" (log)" if log_y else ""),
                 tuple(series), log_x=log_x, log_y=log_y, legend_note=note)


@dataclass(frozen=True)
class GridMap:
    """One metric of a two-parameter sweep as a matrix: ``values[i, j]`` at (rows[i], columns[j])."""

    title: str
    row_key: str
    rows: tuple[str, ...]
    column_key: str
    columns: tuple[str, ...]
    values: np.ndarray  # shape (len(rows), len(columns)); NaN where no point ran
    fmt: str = ".3g"
    metric: str = ""
    #: The colour bar's label.
    unit: str = ""


GRID_UNITS = {"iae_ss": "IAE_ss [‖e‖·s]", "n_updates": "N_up [control updates]"}
#: What a swept key's axis says (its values carry their units, e.g. 25ms, 10%).
AXIS_LABELS = {"network.loss": "random loss, both links", "network.delay": "one-way delay, both links",
               "network.jitter": "delay jitter, both links", "network.rate": "rate limit, both links",
               "trigger.alpha": f"α {AU}", "controller.epsilon": f"ε {AU}", "controller.K": "K [a.u.]",
               "trigger.period": "period [samples]"}


def axis_label(key: str) -> str:
    """The label of a swept key's axis: a description with its unit, else the key itself."""
    return AXIS_LABELS.get(key, key)


_NUMBER_AND_UNIT = re.compile(r"([+-]?\d+(?:\.\d+)?(?:e[+-]?\d+)?)\s*([^\d\s.+-][^\s]*)?")


def split_unit(texts: Sequence[str]) -> tuple[tuple[str, ...], str]:
    """``("0", "25ms", "50ms")`` → ``(("0", "25", "50"), "ms")``: the numbers of a swept axis's values
    and their one unit (a bare 0 needs none), for ticks that are numbers and a unit on the label;
    values of several units, or not numbers, come back as they are with ``""``."""
    matches = [_NUMBER_AND_UNIT.fullmatch(text) for text in texts]
    units = {m.group(2) for m in matches if m is not None and m.group(2)}
    bare = [m for m in matches if m is not None and not m.group(2)]
    # A bare number other than 0 is in the key's own unit (seconds for a delay), not the others'.
    if not all(matches) or len(units) != 1 or any(float(m.group(1)) != 0 for m in bare):
        return tuple(texts), ""
    return tuple(m.group(1) for m in matches if m is not None), units.pop()


def grid_maps(points: list[dict], axes: list[dict]) -> list[GridMap]:
    """IAE_ss and N_up per trigger over a sweep of exactly two parameters (rows: the first).

    ``points`` and ``axes`` are those of a sweep's ``sweep.json``.
    """
    if len(axes) != 2:
        raise ConfigError(f"grid figure: expected a sweep of two parameters, got {len(axes)}")
    (row_key, row_values), (col_key, col_values) = ((a["key"], [str(v) for v in a["values"]]) for a in axes)
    maps = []
    for trigger in sorted({p["trigger"] for p in points}):
        # "#.3g": three digits in every cell (36.0 beside 35.4, not 36).
        for metric, label, fmt in (("iae_ss", "IAE_ss", "#.3g"), ("n_updates", "N_up", ".0f")):
            values = np.full((len(row_values), len(col_values)), np.nan)
            for p in points:
                if p["trigger"] == trigger:
                    values[row_values.index(str(p[row_key])), col_values.index(str(p[col_key]))] = p[metric]
            maps.append(GridMap(f"{label}, {trigger}-triggered", row_key, tuple(row_values), col_key,
                                tuple(col_values), values, fmt, metric, GRID_UNITS[metric]))
    return maps
