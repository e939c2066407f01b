"""Network configuration (network.linkconfig, config.network, config.profiles) and its scenario loading."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

from ncs.config.loading import config_from_dict, config_to_dict, dumps_toml, load_config
from ncs.config.network import load_profile, network_from_dict
from ncs.config.profiles import list_profiles
from ncs.config.scenario import ScenarioConfig
from ncs.core.errors import ConfigError
from ncs.network.linkconfig import ChannelConfig, LinkConfig, NetworkConfig

SHIPPED = ("ideal", "wifi-good", "wifi-congested", "lossy-bursty", "satellite", "lte")


def test_defaults_are_ideal():
    assert LinkConfig().is_ideal and NetworkConfig().is_ideal
    assert ScenarioConfig().network == NetworkConfig()
    assert not LinkConfig(delay=0.01).is_ideal
    assert not LinkConfig().has_gilbert_elliott


def test_gilbert_elliott_theory_properties():
    link = LinkConfig(loss=0.1, ge_p=0.05, ge_r=0.2, ge_loss_bad=0.7, ge_loss_good=0.02)
    np.testing.assert_allclose(link.ge_stationary_bad, 0.2, rtol=1e-12, atol=0)
    np.testing.assert_allclose(link.ge_stationary_loss, 0.8 * 0.02 + 0.2 * 0.7, rtol=1e-12, atol=0)
    np.testing.assert_allclose(link.mean_loss, 1 - 0.9 * (1 - 0.156), rtol=1e-12, atol=0)


@pytest.mark.parametrize("kwargs, match", [
    ({"delay": -0.01}, r'^delay: expected a duration ≥ 0 like "20ms", got -0.01$'),
    ({"jitter": float("inf")}, r'^jitter: expected a duration like "20ms", got inf'),
    ({"distribution": "cauchy"}, r"^distribution: expected one of uniform, normal, pareto, paretonormal, "
                                 r'got "cauchy"$'),
    ({"correlation": 1.0}, r"^correlation: expected a value in \[0, 1\)"),
    ({"loss": 1.5}, r'^loss: expected a fraction like "2%" or 0.02 in \[0, 1\], got 1.5$'),
    ({"ge_p": -0.1}, r"^ge_p: expected a fraction"),
    ({"ge_p": 0.1}, r"^ge_r: expected > 0 when ge_p > 0"),
    ({"duplicate": 2.0}, r"^duplicate: expected a fraction"),
    ({"corrupt": -1.0}, r"^corrupt: expected a fraction"),
    ({"rate": -1.0}, r'^rate: expected a rate ≥ 0 like "64kbit"'),
    ({"overhead": -1}, r"^overhead: expected a size .* of whole bytes ≥ 0"),
    ({"queue_limit": 2.5}, r"^queue_limit: expected an integer ≥ 0, got 2.5$"),
    ({"preserve_order": True, "reorder": 0.1}, r"^reorder: expected 0 with preserve_order = true"),
    ({"preserve_order": 1}, r"^preserve_order: expected true or false, got 1$"),
    ({"channel": "air", "rate": 1e6}, r'^rate: expected 0 on a link on channel "air"'),
    ({"outages": ((2.0, 1.0),)}, r"^outages\[0\]: expected t_end > t_start"),
    ({"outages": ((-1.0, 1.0),)}, r"^outages\[0\]\[0\]: expected a duration ≥ 0"),
    ({"outages": ((1.0, 2.0, 3.0),)}, r"^outages\[0\]: expected 2 values, got 3"),
    ({"bandwidth": 1e6}, r"^bandwidth: unknown key; expected one of .*rate"),
    ({"jiter": 0.1}, r"^jiter: unknown key; did you mean jitter\?$"),
    ({"outages": ((0.0, 3.0),), "outage_period": 2.0}, r"^outage_period: expected ≥ every window's length"),
])
def test_link_config_refuses(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        LinkConfig(**kwargs)


@pytest.mark.parametrize("make, match", [
    (lambda: ChannelConfig("", 1e6), r"^name: expected a channel name"),
    (lambda: ChannelConfig("air", 0.0), r"^rate: expected a rate > 0"),
    (lambda: ChannelConfig("air", 1e6, queue_limit=-1), r"^queue_limit: expected an integer ≥ 0"),
    (lambda: NetworkConfig(uplink=LinkConfig(channel="air")),
     r'^network.uplink.channel: expected one of the channels \(none defined\), got "air"$'),
    (lambda: NetworkConfig(channels=(ChannelConfig("a", 1e6), ChannelConfig("a", 2e6))),
     r'^network.channels: expected unique names, got "a" twice$'),
])
def test_channel_and_network_refuse(make, match):
    with pytest.raises(ConfigError, match=match):
        make()


@pytest.mark.parametrize("name", SHIPPED)
def test_every_shipped_profile_loads(name):
    assert name in list_profiles()
    network = load_profile(name)
    assert network.profile == name
    assert network == load_config(overrides=[f"network.profile={name}"]).network
    assert network.is_ideal == (name == "ideal")


def test_profile_values_are_as_written():
    satellite = load_profile("satellite")
    np.testing.assert_allclose([satellite.uplink.delay, satellite.uplink.rate, satellite.downlink.rate],
                               [0.27, 256e3, 2e6], rtol=1e-12, atol=0)
    assert satellite.uplink.overhead == satellite.downlink.overhead == 40


def test_unknown_profile_lists_the_profiles():
    with pytest.raises(ConfigError, match=r'network.profile: expected one of ideal, .*satellite.*, got "mars"'):
        load_profile("mars")
    with pytest.raises(ConfigError, match=r'got "mars"'):
        load_config(overrides=["network.profile=mars"])


def test_toml_network_section_with_profile_shared_keys_and_directions(tmp_path):
    path = tmp_path / "scenario.toml"
    path.write_text("""
[network]
profile = "wifi-congested"
delay = "20ms"
loss = "2%"
rate = 0

[network.uplink]
jitter = "5ms"
channel = "air"
queue_limit = 0
overhead = 0

[[network.channels]]
name = "air"
rate = "54mbit"
overhead = 34
queue_limit = 100
""")
    network = load_config(path).network
    congested = load_profile("wifi-congested")
    assert network.profile == "wifi-congested"
    assert network.channels == (ChannelConfig("air", 54e6, 34, 100),)
    assert network.uplink == congested.uplink.replace(delay=0.02, loss=0.02, rate=0.0, jitter=0.005,
                                                 channel="air", queue_limit=0, overhead=0)
    assert network.downlink == congested.downlink.replace(delay=0.02, loss=0.02, rate=0.0)


@pytest.mark.parametrize("overrides, expect", [
    (["network.loss=5%"], {"loss": 0.05}),
    (["network.loss=0.05"], {"loss": 0.05}),
    (["network.delay=20ms"], {"delay": 0.02}),
    (['network.delay="20ms"'], {"delay": 0.02}),
    (["network.rate=64kbit"], {"rate": 64e3}),
    (["network.distribution=pareto", "network.jitter=3ms"], {"distribution": "pareto", "jitter": 0.003}),
    (["network.outages=[[1, \"2s\"]]", "network.outage_period=10s"], {"outages": ((1.0, 2.0),), "outage_period": 10.0}),
    (["network.preserve_order=true"], {"preserve_order": True}),
])
def test_set_forms_apply_to_both_directions(overrides, expect):
    network = load_config(overrides=overrides).network
    assert network.uplink == network.downlink == LinkConfig(**expect)


def test_set_one_direction_and_profile():
    network = load_config(overrides=["network.uplink.jitter=5ms"]).network
    assert network.uplink == LinkConfig(jitter=0.005) and network.downlink == LinkConfig()
    network = load_config(overrides=["network.profile=satellite", "network.loss=5%"]).network
    satellite = load_profile("satellite")
    assert network.uplink == satellite.uplink.replace(loss=0.05)
    assert network.profile == "satellite"


def test_set_beats_the_files_per_direction_values(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text('[network.uplink]\ndelay = "10ms"\n')
    assert load_config(path, ["network.delay=30ms"]).network.uplink.delay == 0.03


def test_set_profile_restarts_a_resolved_config(tmp_path):
    path = tmp_path / "config.toml"
    path.write_text(dumps_toml(config_to_dict(load_config(overrides=["network.profile=lte"]))))
    network = load_config(path, ["network.profile=satellite"]).network
    assert network == load_profile("satellite")


@pytest.mark.parametrize("overrides, match", [
    (["network.delay=abc"], r'^network.uplink.delay: expected a duration like "20ms", got "abc"$'),
    (["network.loss=200%"], r"network.uplink.loss: expected a fraction"),
    (["network.uplink.bandwidth=1mbit"], r"^network.uplink.bandwidth: unknown key; expected one of .*rate"),
    (["network.speed=1"], r"^network.speed: unknown key; expected one of"),
    (["network.dealy=20ms"], r"^network.dealy: unknown key; did you mean delay\?$"),
    (["network.uplink.los=2%"], r"^network.uplink.los: unknown key; did you mean loss\?$"),
    (["network.uplink.distribution=cauchy"], r"network.uplink.distribution: expected one of uniform"),
    (["network.uplink.channel=air"], r"network.uplink.channel: expected one of the channels"),
    (["network.channels=[{name=\"air\"}]"], r"network.channels\[0\]"),
    (["network.uplink=3"], r"network.uplink: expected a table"),
    (["network.ge_p=10%"], r"network.uplink.ge_r: expected > 0 when ge_p > 0"),
])
def test_network_loading_errors(overrides, match):
    with pytest.raises(ConfigError, match=match):
        load_config(overrides=overrides)


def _network_variants() -> list[NetworkConfig]:
    air = ChannelConfig("air", 11e6, 30, 64)
    return [
        NetworkConfig(),
        load_profile("wifi-congested"),
        load_profile("satellite"),
        NetworkConfig(profile="", uplink=LinkConfig(delay=0.1, jitter=0.01, distribution="paretonormal",
                                                    outages=((1.0, 2.5), (7.0, 7.25)), outage_period=30.0,
                                                    corrupt=0.001, reorder=0.02, channel="air"),
                      downlink=LinkConfig(loss=1 / 3, ge_p=0.01, ge_r=0.3, preserve_order=True, jitter=0.002),
                      channels=(air, ChannelConfig("spare", 1e6))),
    ]


@pytest.mark.parametrize("network", _network_variants())
def test_network_round_trips_through_dumps_toml(network, tmp_path):
    cfg = ScenarioConfig().replace(network=network)
    text = dumps_toml(config_to_dict(cfg))
    assert config_from_dict(tomllib.loads(text)) == cfg
    path = tmp_path / "config.toml"
    path.write_text(text)
    assert load_config(path) == cfg
    section = tomllib.loads(text)["network"]
    assert set(section["uplink"]) == set(LinkConfig.model_fields)  # fully explicit


def test_network_from_dict_refuses_a_non_table():
    with pytest.raises(ConfigError, match="network: expected a table"):
        network_from_dict(3)  # type: ignore[arg-type]


def test_cli_network_flags_become_overrides():
    import typer

    from ncs.cli.scenario_options import build_config, network_overrides

    cfg = build_config(None, ["network.jitter=1ms"], profile="satellite", delay="20ms", loss="5%", rate="64kbit",
                       distribution="pareto")
    satellite = load_profile("satellite")
    expect = {"jitter": 0.001, "delay": 0.02, "loss": 0.05, "rate": 64e3, "distribution": "pareto"}
    assert cfg.network.uplink == satellite.uplink.replace(**expect)
    assert cfg.network.downlink == satellite.downlink.replace(**expect)
    assert build_config(None, None) == ScenarioConfig()
    # typed values, parsed once: never "key=value" text
    assert network_overrides(delay="50ms", loss="2%") == [("network.delay", 0.05), ("network.loss", 0.02)]
    for kwargs, hint in (({"delay": "abc"}, "--delay"), ({"distribution": "cauchy"}, "--distribution"),
                         ({"rate": "fast"}, "--rate"), ({"loss": "200%"}, "--loss")):
        with pytest.raises(typer.BadParameter) as caught:
            network_overrides(**kwargs)
        assert caught.value.param_hint == hint
