"""The configuration examples in the documentation load as written."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

import numpy as np
import pytest

from ncs.config.loading import load_config

ROOT = Path(__file__).resolve().parent.parent
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
EXAMPLES = [(path.name, i, block) for path in DOCS
            for i, block in enumerate(re.findall(r"```toml\n(.*?)```", path.read_text(), re.S))]


def test_the_docs_have_toml_examples() -> None:
    assert EXAMPLES


#: A few units written out by hand (not core.units): what a documented value must come to.
UNITS = {"ns": 1e-9, "us": 1e-6, "ms": 1e-3, "s": 1.0, "%": 0.01,
         "bit": 1.0, "kbit": 1e3, "mbit": 1e6, "gbit": 1e9}
DIRECTION_TABLES = ("uplink", "downlink")


def _si(value):
    """A documented value in SI: '20ms' -> 0.02, '2%' -> 0.02, '54mbit' -> 5.4e7; others as written."""
    if isinstance(value, str):
        match = re.fullmatch(r"([0-9.]+)([a-z%]+)", value.strip().lower())
        if match and match[2] in UNITS:
            return float(match[1]) * UNITS[match[2]]
    return value


def _expected_settings(table: dict) -> list[tuple[tuple, object]]:
    """(path into the loaded config, value) for every key of a TOML example.

    ``[network]`` keys apply to both directions unless a direction's own table sets them;
    ``[[network.channels]]`` are the channels in order.
    """
    out = []
    for key, value in table.items():
        if key == "network":
            own = {d: value.get(d, {}) for d in DIRECTION_TABLES}
            for sub, v in value.items():
                if sub in DIRECTION_TABLES:
                    out += [(("network", sub, k), x) for k, x in v.items()]
                elif sub == "channels":
                    out += [(("network", "channels", i, k), x)
                            for i, channel in enumerate(v) for k, x in channel.items()]
                elif sub == "profile":
                    out.append((("network", "profile"), v))
                else:
                    out += [(("network", d, sub), v) for d in DIRECTION_TABLES if sub not in own[d]]
        elif isinstance(value, dict):
            out += [((key, k), x) for k, x in value.items()]
        else:
            out.append(((key,), value))
    return out


@pytest.mark.parametrize(("name", "index", "block"), EXAMPLES, ids=[f"{n}-{i}" for n, i, _ in EXAMPLES])
def test_toml_example_loads_and_takes_effect(tmp_path: Path, name: str, index: int, block: str) -> None:
    path = tmp_path / "example.toml"
    path.write_text(block)
    config = load_config(path)
    settings = _expected_settings(tomllib.loads(block))
    assert settings
    for where, value in settings:
        got = config
        for step in where:
            got = got[step] if isinstance(step, int) else getattr(got, step)
        expected = _si(value)
        if isinstance(expected, float | int) and not isinstance(expected, bool):
            np.testing.assert_allclose(got, expected, rtol=1e-12, atol=0, err_msg=".".join(map(str, where)))
        else:
            if isinstance(got, dict):  # e.g. [fleet.robot.rN] overrides: models, compared as the TOML wrote them
                got = {k: v.model_dump(exclude_none=True) if hasattr(v, "model_dump") else v for k, v in got.items()}
            assert got == expected, where
