"""What the figures show: panel data against trace.csv, spectra, Pareto fronts, and the drawn lines."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ncs.cli.app import app
from ncs.cli.errors import error_line
from ncs.cli.plot_commands import fig4_for, fig5_runs, plot_directory
from ncs.cli.scenario_options import ScenarioRecipe
from ncs.config.loading import load_config
from ncs.core.errors import ConfigError
from ncs.experiments.figure_data import RHO_HAT, RunData, amplitude_spectrum, fig4_panels, fig5_panels, pareto_front
from ncs.loop.simulation import simulate
from ncs.loop.tracefile import read_csv
from tests.cli_helpers import ROOT, RUNNER
from tests.cli_helpers import invoke_ok as _invoke

# Every test here draws figures with matplotlib (seconds each): left out of the fast unit tests.
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def compare_dir(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("cmp")
    for side in ("event", "time"):
        _invoke("simulate", "--json", "--duration", "2", "--trigger", side, "--out", root / side)
    return root


def test_fig4s_lambda_panel_leaves_the_initial_sample_off_scale_and_says_so() -> None:
    t = np.arange(0.0, 5.0, 0.01)
    lam = 0.1 * (1 + np.sin(t))
    lam[0] = 1.3
    columns = {"t": t, "lam": lam, "transmit": lam > 0.19, **{k: np.zeros_like(t) for k in (
        "x_e", "y_e", "theta_e", "s1", "s2", "x", "y", "w_norm", "rho", "v", "omega", "x_r", "y_r")}}
    panel = next(p for p in fig4_panels([RunData("event", columns, 0.15)]) if p.key == "f")
    assert panel.note == "λ(0) = 1.3, off scale"
    np.testing.assert_allclose(panel.ylim, (0.0, 1.05 * 1.5 * 0.15), rtol=1e-12)  # 1.5 α: above λ after 1 s
    lam[[0, 50]] = 0.2, 1.3  # a peak later in the first second is named at its instant
    panel = next(p for p in fig4_panels([RunData("event", columns, 0.15)]) if p.key == "f")
    assert panel.note == "λ(0.5 s) = 1.3, off scale"
    columns["lam"] = np.minimum(lam, 0.2)
    panel = next(p for p in fig4_panels([RunData("event", columns, 0.15)]) if p.key == "f")
    assert panel.ylim is None and panel.note == ""  # nothing off scale: the data's own range


def test_fig4_panels_hold_the_trace_columns(compare_dir):
    columns = read_csv(compare_dir / "event" / "trace.csv")
    panels = {p.key: p for p in fig4_panels([RunData("event", columns, 0.15)])}
    assert list(panels) == list("abcdefgh")
    pairs = {("a", "x_e"): "x_e", ("a", "y_e"): "y_e", ("a", "θ_e"): "theta_e", ("b", "s1"): "s1",
             ("b", "s2"): "s2", ("d", "‖Ŵ‖"): "w_norm", ("d", RHO_HAT): "rho", ("e", "v"): "v", ("e", "ω"): "omega",
             ("f", "λ"): "lam"}
    for (key, label), column in pairs.items():
        series = panels[key].find(label)
        np.testing.assert_allclose(series.x, columns["t"], rtol=0, atol=0)
        np.testing.assert_allclose(series.y, columns[column], rtol=0, atol=0, err_msg=label)
    np.testing.assert_allclose(panels["c"].find("robot").y, columns["y"], rtol=0, atol=0)
    np.testing.assert_allclose(panels["c"].find("reference").x, columns["x_r"], rtol=0, atol=0)
    np.testing.assert_allclose(panels["f"].find("α = 0.15").y, [0.15, 0.15], rtol=0, atol=0)
    events = columns["t"][columns["transmit"]]
    gaps = panels["g"].find("Δt")
    np.testing.assert_allclose(gaps.x, events[1:], rtol=0, atol=0)
    np.testing.assert_allclose(gaps.y, np.diff(events), rtol=0, atol=5e-10)  # to the ns
    updates = panels["h"].find("N_up").y
    assert updates[-1] == np.count_nonzero(columns["transmit"])
    np.testing.assert_array_equal(np.diff(updates) > 0, columns["transmit"][1:])


def test_plot_draws_the_trace_and_writes_png_and_svg(compare_dir, tmp_path):
    run = compare_dir / "event"
    fig, files = plot_directory(run, tmp_path, ("png", "svg"))
    assert [f.name for f in files] == ["fig4.png", "fig4.svg"]
    assert files[0].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert b"<svg" in files[1].read_bytes()[:500]
    columns = read_csv(run / "trace.csv")
    axes = [ax for ax in fig.axes if ax.get_visible() and ax.get_title()]  # a right y axis has no title
    assert len(axes) == 8
    # (a): x_e and y_e in m on the left axis, θ_e in rad on a right one of its own.
    siblings = axes[0].get_shared_x_axes().get_siblings(axes[0])
    assert len(siblings) == 2 and {a.get_ylabel() for a in siblings} == {"x_e, y_e [m]", "θ_e [rad]"}
    lines = {line.get_label(): line for a in siblings for line in a.get_lines()}
    np.testing.assert_allclose(lines["x_e"].get_xdata(), columns["t"], rtol=0, atol=0)
    np.testing.assert_allclose(lines["θ_e"].get_ydata(), columns["theta_e"], rtol=0, atol=0)
    assert axes[0].get_xlabel() == "t [s]" and axes[0].get_ylabel()
    assert all(ax.get_xlabel() and ax.get_ylabel() for ax in axes)
    trajectory = {line.get_label(): line for line in axes[2].get_lines()}
    np.testing.assert_allclose(trajectory["robot"].get_xdata(), columns["x"], rtol=0, atol=0)


def test_plot_of_a_compare_directory_overlays_both_and_states_the_reduction(compare_dir, tmp_path):
    panels, title = fig4_for(compare_dir)
    event = read_csv(compare_dir / "event" / "trace.csv")
    n_event = int(np.count_nonzero(event["transmit"]))
    reduction = 1 - n_event / 201
    assert f"{100 * reduction:.2f} % fewer control updates" in title
    h = panels[-1]
    assert h.find("event: N_up").y[-1] == n_event and h.find("time: N_up").y[-1] == 201
    assert f"reduction {100 * reduction:.2f} %" in h.note
    payload = json.loads(_invoke("plot", compare_dir, "--out", tmp_path, "--format", "png", "--json").stdout)
    assert payload["files"] == [str(tmp_path / "fig4.png")]


def test_a_time_triggered_runs_inter_event_panel_is_dt_on_a_decade_and_a_long_title_wraps(compare_dir):
    """Δt of a time-triggered run was drawn with its float noise (1e-16 s) as steps, on a log axis whose
    every tick read 10⁻²; a compare's long title was cut at both ends (found by a new-user helper)."""
    from ncs.experiments.plots import draw_panels

    columns = read_csv(compare_dir / "time" / "trace.csv")
    gaps = next(p for p in fig4_panels([RunData("time", columns, 0.15)]) if p.key == "g")
    # One line at dt, not a stem a sample, which hid the event-triggered run's short intervals.
    line = gaps.find("Δt = 0.01 s")
    assert (line.style, line.y.tolist(), line.x.tolist()) == ("line", [0.01, 0.01], [0.0, 2.0])
    title = "Fig. 4: event- vs time-triggered (50 s, seed 0, lockstep, network wifi-congested): " * 2
    figure = draw_panels([gaps], title, ncols=1)
    low, high = figure.axes[0].get_ylim()
    assert low < 0.01 < high and high / low >= 10 ** 0.999  # at least a decade, around dt
    from ncs.experiments.figure_data import Panel, Series

    narrow = Panel("x", "a narrow range", "t [s]", "v [m/s] (log)",
                   (Series("v", np.arange(5.0), np.array([0.5, 0.5001, 0.5, 0.4999, 0.5])),), log_y=True)
    low, high = draw_panels([narrow], "narrow", ncols=1).axes[0].get_ylim()
    assert low < 0.4999 and high > 0.5001 and high / low >= 10 ** 0.999
    lines = figure._suptitle.get_text().split("\n")
    assert len(lines) >= 3 and " ".join(lines) == title.strip()
    renderer = figure.canvas.get_renderer()
    assert figure._suptitle.get_window_extent(renderer).width <= figure.bbox.width  # as drawn, within the figure
    one_line = "Sweep of network.loss × network.delay (1 seed, means, 50 s): N_up against IAE_ss"
    wide = draw_panels([narrow], one_line, ncols=1, panel_size=(7.5, 5.0))
    assert wide._suptitle.get_text() == one_line  # it fits: not wrapped (it was, at 10 characters an inch)


def test_amplitude_spectrum_recovers_a_sinusoid():
    dt = 0.01
    t = np.arange(1000) * dt
    f, amplitude = amplitude_spectrum(0.3 * np.sin(2 * np.pi * 5.0 * t) + 0.1 * np.cos(2 * np.pi * 12.0 * t) + 2.0,
                                      dt)
    np.testing.assert_allclose(f[[50, 120]], [5.0, 12.0], rtol=1e-12, atol=0)
    np.testing.assert_allclose(amplitude[[50, 120]], [0.3, 0.1], rtol=1e-9, atol=0)
    assert amplitude[0] < 1e-12  # mean removed
    others = np.delete(amplitude, [50, 120])
    assert others.max() < 1e-12


def test_pareto_front_keeps_only_undominated_points():
    n_up = np.array([10.0, 20.0, 15.0, 100.0, 100.0])
    iae = np.array([0.5, 0.3, 0.6, 0.2, 0.25])
    np.testing.assert_array_equal(pareto_front(n_up, iae), [True, True, False, True, False])
    # Within conditions: the point of a better network dominates nothing of a worse one's.
    conditions = ["delay=0", "delay=0", "delay=50ms", "delay=0", "delay=50ms"]
    np.testing.assert_array_equal(pareto_front(n_up, iae, conditions), [True, True, True, True, True])
    np.testing.assert_array_equal(pareto_front(n_up, iae + np.array([0, 0, 0, 0.2, 0]), conditions),
                                  [True, True, True, False, True])
    with pytest.raises(ConfigError, match=r"expected one condition per point \(5\), got 2"):
        pareto_front(n_up, iae, ["a", "b"])


def test_a_sweeps_pareto_flag_and_figure_are_per_network_condition(tmp_path):
    from ncs.cli.plot_commands import sweep_figure_panel
    from ncs.experiments.sweep import condition_of, is_condition

    assert [is_condition(k) for k in ("network.delay", "fleet.robots", "duration", "plant.initial_error",
                                      "trigger.alpha", "dt", "controller.epsilon", "plant.derivative_estimator")] == \
        [True, True, True, True, False, False, False, False]
    assert condition_of({"trigger.alpha": 0.1, "network.delay": "25ms", "network.loss": "10%"}) == \
        "delay=25ms loss=10%"
    _invoke("sweep", "alpha=0.1,0.3", "delay=0,50ms", "--duration", "4", "--out", tmp_path / "s")
    points = json.loads((tmp_path / "s" / "sweep.json").read_text())["points"]
    for delay in ("0", "50ms"):
        mine = [p for p in points if str(p["network.delay"]) == delay]
        others = [p for p in points if str(p["network.delay"]) != delay]
        for p in mine:  # flagged exactly when no point of its own delay beats it in both costs
            beaten = any(q["n_updates"] <= p["n_updates"] and q["iae_ss"] <= p["iae_ss"] and
                         (q["n_updates"] < p["n_updates"] or q["iae_ss"] < p["iae_ss"]) for q in mine)
            assert p["pareto"] == (not beaten), (p, others)
    panel = sweep_figure_panel(tmp_path / "s")
    fronts = [s for s in panel.series if s.style == "front"]
    assert [s.label for s in fronts] == ["Pareto front, delay=0", "Pareto front, delay=50ms"]
    assert sum(s.x.size for s in fronts) == sum(p["pareto"] for p in points)


def test_a_pareto_figure_of_many_conditions_draws_no_front_and_says_where_they_are():
    from ncs.experiments.figure_data import MAX_FRONTS, pareto_panel

    n = MAX_FRONTS + 1
    panel = pareto_panel([f"p{i}" for i in range(2 * n)], np.arange(1.0, 2 * n + 1), np.linspace(0.1, 30.0, 2 * n),
                         ["event", "time"] * n, [f"delay={i}" for i in range(n) for _ in range(2)])
    assert not [s for s in panel.series if s.style == "front"]
    assert panel.legend_note == f"{n} conditions, a Pareto front each:\nthe Pareto column of sweep.md"
    assert panel.log_y and panel.ylabel.endswith("(log)")  # 0.1 … 30 spans decades


def test_fig5_panels_hold_rho_and_steady_state_spectra(tmp_path):
    runs, dt = fig5_runs(ScenarioRecipe(duration=2.0), 1)
    assert [r.name for r in runs] == ["with CL", "without CL"]
    for law, run in zip(("cl_smc", "smc"), runs, strict=True):
        config = load_config(overrides=[f'controller.law="{law}"', "duration=2.0"])
        np.testing.assert_allclose(run.columns["rho"], simulate(config, 1).trace.rho, rtol=0, atol=0)
    panels = {p.key: p for p in fig5_panels(runs, dt)}
    # ϱ̂ settles within a second: a log time axis from dt; spectra from 0 Hz to Nyquist, the window named,
    # the run with CL drawn above the one without (which hid it where they agree).
    assert panels["rho"].log_x and panels["rho"].xlim == (dt, 2.0)
    assert panels["rho"].find(f"with CL: {RHO_HAT}").x[0] == dt
    assert panels["rho"].note.startswith(f"final {RHO_HAT}: with CL ")
    assert panels["v"].xlim == panels["omega"].xlim == (0.0, 50.0) and "steady state 1–2 s" in panels["v"].title
    assert [s.on_top for s in panels["omega"].series] == [True, False]
    steady = runs[0].columns["v"][runs[0].columns["t"] >= 1.0 - 1e-9]
    f, a = amplitude_spectrum(steady, dt)
    np.testing.assert_allclose(panels["v"].find("with CL: |V(f)|").y, a[1:], rtol=0, atol=0)
    np.testing.assert_allclose(panels["v"].find("with CL: |V(f)|").x, f[1:], rtol=0, atol=0)
    payload = json.loads(_invoke("plot-fig5", "--duration", "2", "--out", tmp_path, "--format", "png,svg",
                                 "--json").stdout)
    assert sorted(Path(p).name for p in payload["files"]) == ["fig5.png", "fig5.svg"]


def test_plot_refuses_an_unknown_format(compare_dir, tmp_path):
    result = RUNNER.invoke(app, ["plot", str(compare_dir), "--out", str(tmp_path), "--format", "gif"])
    assert result.exit_code != 0
    assert "expected a comma-separated subset of png, svg" in str(result.exception)


@pytest.mark.parametrize(("damage", "match"), [
    (lambda text: b"\x84\xff\x00garbage", r"expected a trace as a run writes it .*got unreadable text \('utf-8' codec"),
    (lambda text: text.replace(b"\n0.01,", b"\nbanana,", 1), r"got unreadable text \(could not convert string to "
                                                            r"float: 'banana'\)"),
    (lambda text: text.split(b"\n", 1)[0] + b"\n", r"expected at least one row of numbers, got none$"),
    (lambda text: text.replace(b",omega_r", b",omegar", 1), r"expected the columns t, x, .*got none named omega_r$"),
])
def test_plot_of_a_damaged_trace_is_one_line_and_draws_nothing(tmp_path, damage, match):
    """Before: an unexpected UnicodeDecodeError or ValueError, reported as a bug (exit 1)."""
    run = tmp_path / "run"
    _invoke("simulate", "--duration", "1", "--out", run)
    trace = run / "trace.csv"
    trace.write_bytes(damage(trace.read_bytes()))
    result = RUNNER.invoke(app, ["plot", str(run), "--out", str(tmp_path / "figs")])
    line, status = error_line(result.exception)
    assert status == 2 and "\n" not in line and line.startswith(str(trace)), line
    assert re.search(match, line), line
    assert not (tmp_path / "figs").exists()


def test_the_core_and_the_cli_do_not_import_matplotlib():
    modules = ("ncs.cli.app", "ncs.loop.simulation", "ncs.experiments.table", "ncs.experiments.sweep",
               "ncs.experiments.figure_data", "ncs.experiments.baseline")
    code = f"import sys, {', '.join(modules)}; sys.exit('matplotlib' in sys.modules)"
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=False)
    assert done.returncode == 0, done.stderr or "matplotlib was imported"


def test_grid_maps_place_every_sweep_point_in_its_cell() -> None:
    from ncs.experiments.figure_data import grid_maps

    axes = [{"key": "network.loss", "values": [0, "10%"]}, {"key": "network.delay", "values": [0, "25ms", "50ms"]}]
    points = [{"network.loss": loss, "network.delay": delay, "trigger": trigger,
               "iae_ss": 1.0 + i + 10 * j + (100 if trigger == "time" else 0), "n_updates": 7.0 * (i + 1) * (j + 1)}
              for i, loss in enumerate([0, "10%"]) for j, delay in enumerate([0, "25ms", "50ms"])
              for trigger in ("event", "time")]
    maps = {m.title: m for m in grid_maps(points, axes)}
    assert sorted(maps) == ["IAE_ss, event-triggered", "IAE_ss, time-triggered",
                            "N_up, event-triggered", "N_up, time-triggered"]
    iae = maps["IAE_ss, time-triggered"]
    assert iae.rows == ("0", "10%") and iae.columns == ("0", "25ms", "50ms")
    np.testing.assert_allclose(iae.values, [[101, 111, 121], [102, 112, 122]], rtol=0, atol=0)
    np.testing.assert_allclose(maps["N_up, event-triggered"].values, [[7, 14, 21], [14, 28, 42]], rtol=0, atol=0)
    with pytest.raises(ConfigError, match="expected a sweep of two parameters, got 1"):
        grid_maps(points, axes[:1])


@pytest.mark.parametrize(("texts", "expected"), [
    (("0", "25ms", "100ms"), (("0", "25", "100"), "ms")),
    (("0", "10%", "30%"), (("0", "10", "30"), "%")),
    (("0.05", "0.1"), (("0.05", "0.1"), "")),  # no unit: as they are
    (("1ms", "2s"), (("1ms", "2s"), "")),  # two units
    (("0.01", "25ms"), (("0.01", "25ms"), "")),  # 0.01 is in seconds, not ms
    (("wifi-good", "lte"), (("wifi-good", "lte"), "")),
])
def test_a_grids_ticks_are_numbers_and_its_unit_goes_on_the_label(texts, expected) -> None:
    from ncs.experiments.figure_data import split_unit

    assert split_unit(texts) == expected


def test_the_grid_figure_labels_its_axes_with_the_unit_and_its_cells_with_three_digits() -> None:
    from ncs.experiments.figure_data import grid_maps
    from ncs.experiments.plots import draw_grid_maps

    axes = [{"key": "network.loss", "values": ["0", "10%"]}, {"key": "network.delay", "values": ["0", "25ms"]}]
    cells = [("0", "0", 35.96), ("0", "25ms", 35.4), ("10%", "0", 0.1351), ("10%", "25ms", 1.592)]
    points = [{"network.loss": loss, "network.delay": delay, "trigger": "event", "n_updates": 100.0 + i,
               "iae_ss": value} for i, (loss, delay, value) in enumerate(cells)]
    ax = draw_grid_maps(grid_maps(points, axes), "grid").axes[0]
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("one-way delay, both links [ms]", "random loss, both links [%]")
    assert [t.get_text() for t in ax.get_xticklabels()] == ["0", "25"]
    assert sorted(t.get_text() for t in ax.texts) == ["0.135", "1.59", "35.4", "36.0"]


def test_a_fleet_robots_figure_says_which_robot_of_how_many(tmp_path) -> None:
    from ncs.cli.plot_commands import fig4_for

    _invoke("simulate", "--json", "--robots", "3", "--duration", "1", "--seed", "4", "--out", tmp_path / "fleet")
    _, title = fig4_for(tmp_path / "fleet" / "robots" / "r2")
    assert "(robot r2 of 3, 1 s, seed 4, in-process, network ideal)" in title


def test_a_panel_with_two_y_axes_puts_their_zeros_level() -> None:
    from ncs.experiments.figure_data import Panel, Series
    from ncs.experiments.plots import draw_panels

    t = np.linspace(0.0, 1.0, 50)
    panel = Panel("a", "two units", "t [s]", "x [m]", (Series("x", t, 0.2 * np.sin(6 * t) + 0.05),
                                                      Series("θ", t, 0.6 * np.cos(6 * t) - 0.1, axis="right")),
                  ylabel_right="θ [rad]")
    left, right = draw_panels([panel], "zeros", ncols=1).axes[:2]
    fraction = [-low / (high - low) for low, high in (left.get_ylim(), right.get_ylim())]
    np.testing.assert_allclose(fraction[1], fraction[0], rtol=1e-12)
    assert right.get_ylim()[0] <= -0.7 and right.get_ylim()[1] >= 0.5  # the data still inside


def test_an_overlays_later_runs_are_drawn_above_the_first(compare_dir) -> None:
    """The dashed time-triggered traces were drawn under the event-triggered run's chattering."""
    from ncs.experiments.plots import draw_panels

    runs = [RunData(side, read_csv(compare_dir / side / "trace.csv"), 0.15) for side in ("event", "time")]
    panel = next(p for p in fig4_panels(runs) if p.key == "e")
    assert [(s.label, s.on_top) for s in panel.series] == [("event: v", False), ("event: ω", False),
                                                           ("time: v", True), ("time: ω", True)]
    ax = draw_panels([panel], "e", ncols=1).axes[0]
    orders = {line.get_label(): line.get_zorder() for line in ax.get_lines()}
    assert orders["time: v"] > orders["event: v"]
