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
    assert set(gaps.find("Δt").y.tolist()) == {0.01}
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
    assert len(lines) >= 3 and all(len(line) <= 52 for line in lines)  # 10 characters an inch, 5.2 in wide
    assert " ".join(lines) == title.strip()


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


def test_fig5_panels_hold_rho_and_steady_state_spectra(tmp_path):
    runs, dt = fig5_runs(ScenarioRecipe(duration=2.0), 1)
    assert [r.name for r in runs] == ["with CL", "without CL"]
    for law, run in zip(("cl_smc", "smc"), runs, strict=True):
        config = load_config(overrides=[f'controller.law="{law}"', "duration=2.0"])
        np.testing.assert_allclose(run.columns["rho"], simulate(config, 1).trace.rho, rtol=0, atol=0)
    panels = {p.key: p for p in fig5_panels(runs, dt)}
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
