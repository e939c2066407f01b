"""Scenario configuration (config.scenario) and its TOML loading (config.loading)."""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest

from ncs.config.loading import (
    apply_overrides,
    config_from_dict,
    config_to_dict,
    dumps_toml,
    load_config,
    parse_override,
)
from ncs.config.scenario import (
    PAPER_LIPSCHITZ_L,
    ControllerConfig,
    DisturbanceConfig,
    PlantConfig,
    ReferenceConfig,
    ScenarioConfig,
    SurfaceConfig,
    TriggerConfig,
    check_design_constraints,
)
from ncs.core.errors import ConfigError, ConstraintViolation, TestbedError


def test_defaults_are_the_papers():
    cfg = ScenarioConfig()
    np.testing.assert_allclose([cfg.dt, cfg.duration], [0.01, 50.0], rtol=0, atol=0)
    assert cfg.n_steps == 5000 and cfg.n_samples == 5001
    s, trig, ctrl = cfg.surface, cfg.trigger, cfg.controller
    np.testing.assert_allclose([s.k1, s.k2, s.c], [1.0, 1.0, 0.1], rtol=0, atol=0)
    assert trig.kind == "event"
    np.testing.assert_allclose(
        [trig.c1, trig.c2, trig.c3, trig.alpha], [2.1, 1.0, 1.1, 0.15], rtol=0, atol=0
    )
    assert ctrl.law == "cl_smc"
    np.testing.assert_allclose(
        [ctrl.K, ctrl.gamma1, ctrl.sigma, ctrl.gamma], [2.5, 0.8, 0.01, 0.15], rtol=0, atol=0
    )
    assert ctrl.n_neurons == 5
    np.testing.assert_allclose(ctrl.rbf_centres, [-2.0, -1.0, 0.0, 1.0, 2.0], rtol=0, atol=0)
    np.testing.assert_allclose(ctrl.rbf_variance, 1.0, rtol=0, atol=0)
    np.testing.assert_allclose(cfg.plant.initial_error, [0.2, 0.2, 0.2 * math.pi], rtol=0, atol=0)
    ref = cfg.reference
    assert ref.kind == "ellipse"
    np.testing.assert_allclose([ref.rate, ref.l1, ref.l2], [0.5, 0.5, 0.8], rtol=0, atol=0)
    assert cfg.lipschitz_L == PAPER_LIPSCHITZ_L == 2.75
    assert cfg.allow_violations is False
    assert check_design_constraints(cfg) == []
    assert load_config() == cfg


def test_error_classes():
    assert issubclass(ConfigError, ValueError)
    assert issubclass(ConfigError, TestbedError)
    assert issubclass(ConstraintViolation, ConfigError)
    with pytest.raises(ValueError, match="unknown key"):
        load_config(overrides=["bogus=1"])


@pytest.mark.parametrize(
    "args, exc, match",
    [
        # unknown keys name the dotted key
        (["bogus=1"], ConfigError, r"^bogus: unknown key"),
        (["trigger.c9=1.0"], ConfigError, r"^trigger\.c9: unknown key"),
        (["controller.adaptation.rate=1.0"], ConfigError, r"^controller\.adaptation: unknown key"),
        # ... with the closest valid name when there is one
        (["controller.epsilom=0.3"], ConfigError, r"^controller\.epsilom: unknown key; did you mean epsilon\?$"),
        (["trigger.alfa=0.3"], ConfigError, r"^trigger\.alfa: unknown key; did you mean alpha\?$"),
        # wrong types name the key
        (['dt="fast"'], ConfigError, r"^dt: expected a number"),
        (
            ["controller.history_capacity=2.5"],
            ConfigError,
            r"controller\.history_capacity: expected an integer",
        ),
        (["disturbance.n_tones=true"], ConfigError, r"disturbance\.n_tones: expected an integer"),
        (['allow_violations="yes"'], ConfigError, r"allow_violations: expected true or false"),
        (["trigger=3"], ConfigError, r"trigger: expected a table"),
        (
            ["plant.initial_error=[0.1, 0.2]"],
            ConfigError,
            r"plant\.initial_error: expected 3 values",
        ),
        (
            ['controller.rbf_centres=[1.0, "a"]'],
            ConfigError,
            r"controller\.rbf_centres\[1\]: expected a number",
        ),
        (['plant.v_limit="fast"'], ConfigError, r"plant\.v_limit: expected a number"),
        (["reference.kind=spiral"], ConfigError, r"reference\.kind: expected one of"),
        (["trigger.kind=sometimes"], ConfigError, r"trigger\.kind"),
        # range checks
        (["trigger.alpha=0.0"], ConfigError, r"trigger\.alpha"),
        (["disturbance.dv_scale=1.0"], ConfigError, r"disturbance\.dv_scale"),
        # malformed overrides
        (["nonsense"], ConfigError, r"expected key=value"),
        (["=3"], ConfigError, r"expected a key"),
        (["dt=0.01", "dt.x=1"], ConfigError, r"--set dt.x: expected dt to be a table, got a value"),
        # (19) with the paper's L = 2.75
        (["trigger.c1=1.0"], ConstraintViolation, r"\(19\) expected trigger\.c1 ≥ 2\.1"),
        (["trigger.c3=1.05"], ConstraintViolation, r"\(19\) expected trigger\.c3 ≥ 1\.1"),
        (["trigger.c2=0.9"], ConstraintViolation, r"\(19\) expected trigger\.c2 ≥ 1"),
        (["lipschitz_L=142.0"], ConstraintViolation, r"\(19\).*L = 142"),
        # k2 > v_M/π (Theorem 1) and k2 > v_M (det B ≠ 0)
        (["surface.k2=0.1"], ConstraintViolation, r"k2 > v_M/π = 0\.1273"),
        (["surface.k2=0.3"], ConstraintViolation, r"k2 > v_M = 0\.4 so that det B"),
        # Assumption 3: v_M > √χ
        (
            ["disturbance.chi=0.25"],
            ConstraintViolation,
            r"Assumption 3 expected v_M = 0\.4 > √χ = 0\.5",
        ),
        (["disturbance.chi=0.16"], ConstraintViolation, r"Assumption 3"),
        # Assumption 1: skid_gain ≤ 1
        (["disturbance.skid_gain=1.5"], ConstraintViolation, r"skid_gain ≤ 1"),
        # a whole number of dt steps
        (["duration=5.005"], ConfigError, r"duration: expected a whole number of dt"),
        (["dt=0.03"], ConfigError, r"duration: expected a whole number of dt = 0\.03"),
        (["dt=0.003", "duration=1.0001"], ConfigError, r"whole number"),
        (["duration=0.0"], ConfigError, r"duration: expected a finite value > 0"),
        (["dt=-0.01"], ConfigError, r"dt: expected a finite value > 0"),
    ],
)
def test_load_config_refuses(args, exc, match):
    with pytest.raises(exc, match=match):
        load_config(overrides=args)


@pytest.mark.parametrize(
    "overrides",
    [
        ["trigger.c1=1.0"],
        ["surface.k2=0.1"],
        ["disturbance.chi=0.25"],
        ["disturbance.skid_gain=1.5"],
        ["lipschitz_L=142.0"],
    ],
)
def test_allow_violations_lets_a_violating_config_load(overrides):
    cfg = load_config(overrides=[*overrides, "allow_violations=true"])
    assert cfg.allow_violations
    assert check_design_constraints(cfg)  # still reported, just not refused


def test_constraint_19_only_applies_to_the_lambda_trigger():
    cfg = load_config(overrides=['trigger.kind="time"', "trigger.c1=1.0"])
    assert cfg.trigger.kind == "time" and cfg.trigger.c1 == 1.0


def test_constraints_are_checked_on_direct_construction_too():
    cfg = ScenarioConfig()
    with pytest.raises(ConstraintViolation, match=r"\(19\)"):
        cfg.replace(trigger=cfg.trigger.replace(c1=2.0))
    # the paper's own c1 = 2.1 = 1 + 2.75·0.4 passes despite rounding
    assert (
        check_design_constraints(cfg.replace(trigger=TriggerConfig(c1=1 + 2.75 * 0.4)))
        == []
    )


def test_whole_number_of_steps_accepted():
    cfg = load_config(overrides=["dt=0.02", "duration=5"])
    assert cfg.duration == 5.0 and isinstance(cfg.duration, float)
    assert cfg.n_steps == 250 and cfg.n_samples == 251


def test_load_from_toml_file_with_overrides(tmp_path):
    path = tmp_path / "scenario.toml"
    path.write_text(
        "duration = 20\n"
        "[trigger]\nalpha = 0.2\nc1 = 2.5\n"
        '[controller]\nlaw = "smc"\nrbf_centres = [-1.0, 0.0, 1.0]\nhistory_capacity = 6\n'
        "[plant]\nv_limit = 1\n"
    )
    cfg = load_config(path)
    assert cfg.duration == 20.0 and cfg.n_samples == 2001
    assert cfg.trigger.alpha == 0.2 and cfg.trigger.c1 == 2.5
    assert cfg.trigger.c3 == 1.1  # untouched keys keep the paper's defaults
    assert cfg.controller.law == "smc"
    assert cfg.controller.rbf_centres == (-1.0, 0.0, 1.0) and cfg.controller.n_neurons == 3
    assert cfg.controller.history_capacity == 6
    assert cfg.plant.v_limit == 1.0 and isinstance(cfg.plant.v_limit, float)
    assert cfg.surface == SurfaceConfig() and cfg.reference == ReferenceConfig()
    # --set style overrides are applied after the file
    cfg2 = load_config(
        path, overrides=["trigger.alpha=0.25", "controller.law=cl_smc", 'reference.kind="circle"']
    )
    assert cfg2.trigger.alpha == 0.25 and cfg2.trigger.c1 == 2.5
    assert cfg2.controller.law == "cl_smc"  # a bare word is read as a string
    assert cfg2.reference.kind == "circle"


@pytest.mark.parametrize(
    "text, match",
    [
        ("[trigger]\nalpha = \n", r"expected valid TOML"),
        ("[trigger]\ngain = 2.0\n", r"^trigger\.gain: unknown key"),
        ('[surface]\nk1 = "one"\n', r"surface\.k1: expected a number"),
    ],
)
def test_load_from_bad_toml_file(tmp_path, text, match):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=match):
        load_config(path)


def test_load_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="expected an existing TOML file"):
        load_config(tmp_path / "nope.toml")


@pytest.mark.parametrize(
    "text, expected",
    [
        ("a.b=1", ("a.b", 1)),
        ("a.b = 0.5", ("a.b", 0.5)),
        ("x=true", ("x", True)),
        ("x=[1, 2]", ("x", [1, 2])),
        ('x="word"', ("x", "word")),
        ("x=word", ("x", "word")),
        ("x=a=b", ("x", "a=b")),
    ],
)
def test_parse_override(text, expected):
    assert parse_override(text) == expected


def test_apply_overrides_does_not_mutate_its_input():
    data = {"trigger": {"alpha": 0.2}}
    merged = apply_overrides(data, ["trigger.c1=3.0", "controller.K=1.0"])
    assert data == {"trigger": {"alpha": 0.2}}
    assert merged == {"trigger": {"alpha": 0.2, "c1": 3.0}, "controller": {"K": 1.0}}


def _variants() -> list[ScenarioConfig]:
    base = ScenarioConfig()
    return [
        base,
        base.replace(
            duration=12.5,
            plant=PlantConfig(v_limit=0.5, w_limit=1.2, substeps=4, derivative_estimator="levant"),
        ),
        base.replace(trigger=TriggerConfig(kind="relative", c1=1.0), allow_violations=True),
        base.replace(
            reference=ReferenceConfig(kind="circle", l1=0.7, heading=-0.3),
            controller=ControllerConfig(
                law="smc", rbf_centres=(-1.5, 0.0, 1.5), history_capacity=4, rank_tolerance=1e-9
            ),
        ),
        base.replace(disturbance=DisturbanceConfig(dv_scale=0.1, n_tones=5, chi=0.01)),
    ]


@pytest.mark.parametrize("cfg", _variants())
def test_toml_round_trip(cfg, tmp_path):
    text = dumps_toml(config_to_dict(cfg))
    assert config_from_dict(tomllib.loads(text)) == cfg
    path = tmp_path / "resolved.toml"
    path.write_text(text)
    assert load_config(path) == cfg


def test_config_to_dict_is_plain_data():
    data = config_to_dict(ScenarioConfig())
    assert data["trigger"]["c1"] == 2.1
    assert data["controller"]["rbf_centres"] == [-2.0, -1.0, 0.0, 1.0, 2.0]
    assert data["plant"]["v_limit"] is None
    assert "v_limit" not in tomllib.loads(dumps_toml(data))["plant"]  # None is omitted


def test_dumps_toml_refuses_non_finite():
    with pytest.raises(ConfigError, match="non-finite"):
        dumps_toml({"x": math.inf})


@pytest.mark.parametrize("name, canonical", [("event", "event"), ("lambda", "event"), ("event-triggered", "event"),
                                             ("time", "time"), ("time-triggered", "time"), ("relative", "relative"),
                                             ("periodic", "periodic")])
def test_trigger_names_normalise_to_the_canonical_kind(name, canonical, tmp_path):
    assert TriggerConfig(kind=name).kind == canonical
    cfg = load_config(overrides=[f'trigger.kind="{name}"'])
    assert cfg.trigger.kind == canonical
    assert config_to_dict(cfg)["trigger"]["kind"] == canonical  # only the canonical name is written
    old = tmp_path / "config.toml"  # a run directory written before the rename
    old.write_text(dumps_toml(config_to_dict(cfg)).replace(f'kind = "{canonical}"', f'kind = "{name}"'))
    assert load_config(old) == cfg


def test_typed_overrides_set_values_without_text():
    cfg = load_config(overrides=[("trigger.alpha", 0.2), ("network.delay", "20ms"), ("plant.initial_error", [0, 0, 0])])
    assert cfg.trigger.alpha == 0.2 and cfg.network.uplink.delay == cfg.network.downlink.delay == 0.02
    assert cfg.plant.initial_error == (0.0, 0.0, 0.0)
    assert cfg == load_config(overrides=["trigger.alpha=0.2", "network.delay=20ms", "plant.initial_error=[0, 0, 0]"])
    with pytest.raises(ConfigError, match=r"^trigger\.alpha: expected a number, got \"0.2\"$"):
        load_config(overrides=[("trigger.alpha", "0.2")])  # a typed value is not read again


def test_sections_are_frozen_and_replace_validates():
    cfg = ScenarioConfig()
    with pytest.raises(ValueError, match="frozen"):
        cfg.trigger.alpha = 0.3  # type: ignore[misc]
    assert cfg.replace(duration=10.0).n_samples == 1001
    with pytest.raises(ConfigError, match=r"^controller\.K: expected a finite value > 0, got -1\.0$"):
        cfg.controller.replace(K=-1.0)
    assert ControllerConfig(law="smc") == ControllerConfig().replace(law="smc")


@pytest.mark.parametrize(("text", "overrides", "match"), [
    ('duration = "five"\n', [("duration", 1.0)], r'^--config .*: duration: expected a number, got "five" \(replaced on '
                                                 r"the command line, but a bad value all the same\)$"),
    ('[trigger]\nkind = "sometimes"\n', ['trigger.kind="time"'],
     r"--config .*: trigger\.kind: expected one of event"),
    ('[fleet]\nrobots = 0\n', [("fleet.robots", 2)], r"--config .*: fleet\.robots: expected an integer ≥ 1, got 0"),
])
def test_a_bad_value_in_the_file_is_refused_even_where_an_override_replaces_it(tmp_path, text, overrides, match):
    path = tmp_path / "scenario.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=match):
        load_config(path, overrides)


def test_a_file_value_that_only_its_override_makes_consistent_is_taken(tmp_path):
    # Three centres need a history of at least 3: the file's 2 is a good integer that its override repairs.
    path = tmp_path / "scenario.toml"
    path.write_text("[controller]\nrbf_centres = [-1.0, 0.0, 1.0]\nhistory_capacity = 2\n")
    with pytest.raises(ConfigError, match="history_capacity"):
        load_config(path)
    assert load_config(path, [("controller.history_capacity", 3)]).controller.history_capacity == 3


def test_a_toml_file_with_a_byte_order_mark_is_read_as_without(tmp_path):
    """Some editors write UTF-8 with a BOM first; before, it was "Invalid statement (at line 1, column 1)"."""
    path = tmp_path / "bom.toml"
    path.write_bytes(b"\xef\xbb\xbf[trigger]\nalpha = 0.2\n")
    assert load_config(path).trigger.alpha == 0.2
