"""``ncs config show`` and ``ncs config schema``, and the one-line errors of the command line."""

from __future__ import annotations

import json
import re
import sys
import tomllib

import pytest

from ncs.cli.app import main
from ncs.cli.scenario_options import build_config
from ncs.config.loading import config_from_dict, load_config
from ncs.config.profiles import list_profiles
from ncs.network.linkconfig import LinkConfig
from tests.cli_helpers import invoke_ok

SECTIONS = {"reference", "disturbance", "plant", "surface", "trigger", "controller", "network", "fleet"}


@pytest.mark.parametrize("args", [[], *(["--profile", name] for name in list_profiles()),
                                  ["--profile", "satellite", "--delay", "20ms", "--loss", "2%", "--trigger", "time"],
                                  ["--set", "network.uplink.outages=[[1, \"2s\"]]", "--set", "trigger.kind=lambda"]],
                         ids=lambda args: " ".join(args) or "defaults")
def test_show_prints_toml_that_loads_back_to_the_same_scenario(args, tmp_path):
    text = invoke_ok("config", "show", *args).stdout
    data = tomllib.loads(text)
    expected = build_config(None, None) if not args else _build(args)
    assert config_from_dict(data) == expected
    path = tmp_path / "config.toml"
    path.write_text(text)
    assert load_config(path) == expected
    assert set(data) >= SECTIONS
    for direction in ("uplink", "downlink"):  # every link value explicit, as in a run directory
        assert set(data["network"][direction]) == set(LinkConfig.model_fields)


def _build(args: list[str]):
    options = dict(zip(args[::2], args[1::2], strict=True))
    sets = [value for flag, value in zip(args[::2], args[1::2], strict=True) if flag == "--set"]
    return build_config(None, sets, options.get("--trigger"), profile=options.get("--profile"),
                        delay=options.get("--delay"), loss=options.get("--loss"))


def test_show_names_triggers_canonically():
    assert tomllib.loads(invoke_ok("config", "show", "--trigger", "lambda").stdout)["trigger"]["kind"] == "event"
    assert tomllib.loads(invoke_ok("config", "show", "--set", "trigger.kind=time-triggered").stdout)["trigger"][
        "kind"] == "time"


def test_schema_is_json_with_every_section():
    schema = json.loads(invoke_ok("config", "schema").stdout)
    assert SECTIONS | {"dt", "duration", "lipschitz_L", "allow_violations"} == set(schema["properties"])
    assert schema["additionalProperties"] is False
    network = schema["$defs"]["NetworkConfig"]["properties"]
    assert {"profile", "uplink", "downlink", "channels", "delay", "loss"} <= set(network)  # shared link keys too
    assert set(list_profiles()) <= set(network["profile"]["enum"])
    delay = schema["$defs"]["LinkConfig"]["properties"]["delay"]
    assert {option["type"] for option in delay["anyOf"]} == {"number", "string"}
    assert re.match(delay["anyOf"][1]["pattern"], "20ms")
    assert schema["$defs"]["TriggerConfig"]["properties"]["kind"]["enum"] == ["event", "time", "relative", "periodic"]


def _main(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str]:
    monkeypatch.setattr(sys, "argv", ["ncs", *args])
    monkeypatch.setenv("COLUMNS", "200")
    with pytest.raises(SystemExit) as exited:
        main()
    # Typer frames a bad option's message in a box: read it as one line.
    return exited.value.code, re.sub(r"[\s│╭╮╰╯─]+", " ", capsys.readouterr().err)


@pytest.mark.parametrize("args, pattern", [
    (["--set", "network.delay=abc"], r'error: network\.uplink\.delay: expected a duration like "20ms", got "abc"'),
    (["--set", "network.uplink.los=2%"], r"error: network\.uplink\.los: unknown key; did you mean loss\?"),
    (["--set", "controller.epsilom=0.3"], r"error: controller\.epsilom: unknown key; did you mean epsilon\?"),
    (["--set", "bogus=1"], r"error: bogus: unknown key; expected one of allow_violations, controller, "),
    (["--set", "trigger.kind=sometimes"], r'error: trigger\.kind: expected one of event, time, relative, periodic'),
    (["--set", "disturbance.n_tones=2.5"], r"error: disturbance\.n_tones: expected an integer ≥ 1, got 2\.5"),
    (["--set", "allow_violations=1"], r"error: allow_violations: expected true or false, got 1"),
    (["--set", "network.channels=[{name=\"air\"}]"], r"error: network\.channels\[0\]\.rate: expected a value"),
    (["--set", "trigger.c1=1.0"], r"error: design constraints violated .*\(19\) expected trigger\.c1 ≥ 2\.1"),
    (["--law", "pid"], r"error: --law: expected one of cl_smc, smc, kanayama, got 'pid'"),
    (["--profile", "mars"], r"error: --profile: expected one of ideal, .*, got 'mars'"),
    (["--delay", "abc"], r'error: --delay: expected a duration like "20ms", got "abc"'),
    (["--loss", "200%"], r"error: --loss: expected a fraction"),
    (["--trigger", "sometimes"], r"error: --trigger: expected one of event, time"),
    (["--distribution", "cauchy"], r"error: --distribution: expected one of uniform"),
])
def test_bad_values_and_unknown_keys_exit_2_with_one_line(monkeypatch, capsys, args, pattern):
    code, err = _main(monkeypatch, capsys, "config", "show", *args)
    assert code == 2
    assert re.search(pattern, err), err


def test_a_file_with_an_unknown_key_exits_2(monkeypatch, capsys, tmp_path):
    path = tmp_path / "scenario.toml"
    path.write_text("[trigger]\nalfa = 0.2\n")
    code, err = _main(monkeypatch, capsys, "config", "show", "--config", str(path))
    assert code == 2 and "error: trigger.alfa: unknown key; did you mean alpha?" in err


@pytest.mark.parametrize("args", [[], ["--profile", "wifi-fleet"], ["--set", "fleet.robots=3", "--trigger", "time"]],
                         ids=lambda args: " ".join(args) or "defaults")
def test_show_json_is_the_same_scenario_as_the_toml(args):
    data = json.loads(invoke_ok("config", "show", "--json", *args).stdout)
    expected = build_config(None, None) if not args else _build(args)
    assert config_from_dict(data) == expected

    def without_nulls(value):  # TOML has no null: it leaves such keys out, JSON says null
        if isinstance(value, dict):
            return {k: without_nulls(v) for k, v in value.items() if v is not None}
        return value

    assert without_nulls(data) == tomllib.loads(invoke_ok("config", "show", *args).stdout)
    assert data["plant"]["v_limit"] is None


def test_show_json_writes_a_non_finite_number_as_toml_does():
    from ncs.cli.config_commands import json_numbers

    value = {"a": [1.5, float("inf")], "b": {"c": float("-inf"), "d": float("nan")}, "e": "inf", "f": 2}
    assert json_numbers(value) == {"a": [1.5, "inf"], "b": {"c": "-inf", "d": "nan"}, "e": "inf", "f": 2}
    assert json.dumps(json_numbers(value), allow_nan=False)  # strict JSON


def test_keygen_json_names_the_key_file_and_its_mode(tmp_path):
    path = tmp_path / "run.key"
    payload = json.loads(invoke_ok("keygen", str(path), "--json").stdout)
    assert payload == {"key_file": str(path.resolve()), "mode": "600"}
    assert len(path.read_text().strip()) == 64
