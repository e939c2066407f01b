"""What goes into each figure, computed without matplotlib.

The drawing code in :mod:`experiments.plots` only draws the :class:`Series` of the :class:`Panel`
objects made here, so a test can check what a figure shows against ``trace.csv``
without rendering anything.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from ncs.core.errors import ConfigError

#: Mathtext, because a combining hat (ϱ̂) renders as a different letter in the default font.
RHO_HAT = r"$\hat{\varrho}$"

SeriesStyle = Literal["line", "step", "stem", "scatter", "hline", "dashed"]
Columns = dict[str, np.ndarray]


@dataclass(frozen=True)
class Series:
    """One plotted curve: ``y`` against ``x``, drawn as ``style``."""

    label: str
    x: np.ndarray
    y: np.ndarray
    style: SeriesStyle = "line"
    group: str = ""
    point_labels: tuple[str, ...] = ()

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
    return times[1:], np.diff(times)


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
    for run in runs:
        c, p, g = run.columns, _prefix(run, overlay), run.name
        t = c["t"]
        panels["a"] += [Series(f"{p}x_e", t, c["x_e"], group=g), Series(f"{p}y_e", t, c["y_e"], group=g),
                        Series(f"{p}θ_e", t, c["theta_e"], group=g)]
        panels["b"] += [Series(f"{p}s1", t, c["s1"], group=g), Series(f"{p}s2", t, c["s2"], group=g)]
        panels["c"] += [Series(f"{p}robot", c["x"], c["y"], group=g)]
        panels["d"] += [Series(f"{p}‖Ŵ‖", t, c["w_norm"], group=g), Series(f"{p}{RHO_HAT}", t, c["rho"], group=g)]
        panels["e"] += [Series(f"{p}v", t, c["v"], "step", group=g), Series(f"{p}ω", t, c["omega"], "step", group=g)]
        panels["f"] += [Series(f"{p}λ", t, c["lam"], group=g)]
        gap_t, gaps = inter_event_series(c)
        panels["g"] += [Series(f"{p}Δt", gap_t, gaps, "stem", group=g)]
        panels["h"] += [Series(f"{p}N_up", t, cumulative_updates(c).astype(float), "step", group=g)]
    first = runs[0]
    panels["c"].append(Series("reference", first.columns["x_r"], first.columns["y_r"], "dashed"))
    t_all = np.concatenate([r.columns["t"] for r in runs])
    span = np.array([t_all.min(), t_all.max()])
    alphas = sorted({r.alpha for r in runs})
    for alpha in alphas:
        panels["f"].append(Series(f"α = {alpha:g}", span, np.full(2, alpha), "hline"))
    totals = {r.name: int(np.count_nonzero(r.columns["transmit"])) for r in runs}
    note = ", ".join(f"{name}: {n}" for name, n in totals.items())
    return [
        Panel("a", "(a) tracking error", "t [s]", "error [m], [rad]", tuple(panels["a"])),
        Panel("b", "(b) sliding variables", "t [s]", "s", tuple(panels["b"])),
        Panel("c", "(c) trajectory", "x [m]", "y [m]", tuple(panels["c"]), equal_aspect=True),
        Panel("d", "(d) NN weight norm and robust gain", "t [s]", f"‖Ŵ‖, {RHO_HAT}", tuple(panels["d"])),
        Panel("e", "(e) control effort", "t [s]", "v [m/s], ω [rad/s]", tuple(panels["e"])),
        Panel("f", "(f) trigger function λ(t)", "t [s]", "λ", tuple(panels["f"])),
        # Log scales: Δt spans 0.01 s to seconds, N_up 1 to 5001; linear axes flatten the event run.
        Panel("g", "(g) inter-event times", "t [s]", "Δt [s] (log)", tuple(panels["g"]), log_y=True),
        Panel("h", "(h) cumulative control updates", "t [s]", "N_up (log)", tuple(panels["h"]), note=note,
              log_y=True),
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

    Spectra are taken over the steady state (the second half), where chattering lives.
    """
    rho, spec_v, spec_w = [], [], []
    for run in runs:
        c = run.columns
        rho.append(Series(f"{run.name}: {RHO_HAT}", c["t"], c["rho"], group=run.name))
        mask = steady_state(c)
        f, a_v = amplitude_spectrum(c["v"][mask], dt)
        _, a_w = amplitude_spectrum(c["omega"][mask], dt)
        # DC was removed; leaving the zero bin out keeps a log axis finite.
        spec_v.append(Series(f"{run.name}: |V(f)|", f[1:], a_v[1:], group=run.name))
        spec_w.append(Series(f"{run.name}: |Ω(f)|", f[1:], a_w[1:], group=run.name))
    return [
        Panel("rho", f"(a) robust gain estimate {RHO_HAT}", "t [s]", RHO_HAT, tuple(rho)),
        Panel("v", "(b) amplitude spectrum of v (steady state, mean removed)", "f [Hz]", "|V(f)| [m/s]",
              tuple(spec_v), log_y=True),
        Panel("omega", "(c) amplitude spectrum of ω (steady state, mean removed)", "f [Hz]", "|Ω(f)| [rad/s]",
              tuple(spec_w), log_y=True),
    ]


def pareto_front(cost_a: np.ndarray, cost_b: np.ndarray) -> np.ndarray:
    """Mask of the points no other point beats in both costs (lower is better in both)."""
    a = np.asarray(cost_a, dtype=float)
    b = np.asarray(cost_b, dtype=float)
    if a.shape != b.shape:
        raise ConfigError(f"pareto: expected two costs of one shape, got {a.shape} and {b.shape}")
    front = np.ones(a.size, dtype=bool)
    for i in range(a.size):
        dominated = (a <= a[i]) & (b <= b[i]) & ((a < a[i]) | (b < b[i]))
        front[i] = not np.any(dominated)
    return front


def pareto_panel(labels: list[str], n_updates: np.ndarray, iae: np.ndarray) -> Panel:
    """Transmissions against IAE_ss for every sweep point, the Pareto front as its own series.

    Points that agree to 2 significant digits (a parameter that barely changes a
    time-triggered run) would print their labels over each other, so they share one label
    (``first … last`` for more than two).
    """
    x = np.asarray(n_updates, dtype=float)
    y = np.asarray(iae, dtype=float)
    front = pareto_front(x, y)
    order = np.argsort(x[front], kind="stable")
    merged: dict[tuple[str, str], list[int]] = {}
    for i, (xi, yi) in enumerate(zip(x, y, strict=True)):
        merged.setdefault((f"{xi:.2g}", f"{yi:.2g}"), []).append(i)
    point_labels = [""] * x.size
    for members in merged.values():
        point_labels[members[0]] = (" / ".join(labels[i] for i in members) if len(members) <= 2
                                    else f"{labels[members[0]]} … {labels[members[-1]]}")
    series = (
        Series("sweep points", x, y, "scatter", point_labels=tuple(point_labels)),
        Series("Pareto front", x[front][order], y[front][order], "step"),
    )
    return Panel("pareto", "Transmissions against tracking error (lower left is better)",
                 "N_up (control updates, log scale)", "IAE_ss", series, log_x=True)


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


def grid_maps(points: list[dict], axes: list[dict]) -> list[GridMap]:
    """IAE_ss and N_up per trigger over a sweep of exactly two parameters (rows: the first).

    ``points`` and ``axes`` are those of a sweep's ``sweep.json``.
    """
    if len(axes) != 2:
        raise ConfigError(f"grid figure: expected a sweep of two parameters, got {len(axes)}")
    (row_key, row_values), (col_key, col_values) = ((a["key"], [str(v) for v in a["values"]]) for a in axes)
    maps = []
    for trigger in sorted({p["trigger"] for p in points}):
        for metric, label, fmt in (("iae_ss", "IAE_ss", ".3g"), ("n_updates", "N_up", ".0f")):
            values = np.full((len(row_values), len(col_values)), np.nan)
            for p in points:
                if p["trigger"] == trigger:
                    values[row_values.index(str(p[row_key])), col_values.index(str(p[col_key]))] = p[metric]
            maps.append(GridMap(f"{label}, {trigger}-triggered", row_key, tuple(row_values), col_key,
                                tuple(col_values), values, fmt, metric))
    return maps
