"""Familiar units (core.units): parsing to SI, tc's conventions, errors, formatting."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import TypeAdapter

from ncs.core.errors import ConfigError
from ncs.core.units import (
    Duration,
    Fraction,
    Rate,
    Size,
    format_duration,
    format_fraction,
    format_rate,
    format_size,
    parse_duration,
    parse_fraction,
    parse_rate,
    parse_size,
)


@pytest.mark.parametrize("text, seconds", [
    ("20ms", 0.02), ("1.5s", 1.5), ("250us", 250e-6), ("250µs", 250e-6), ("3ns", 3e-9), ("0", 0.0),
    (" 20 ms ", 0.02), ("2MS", 0.002), (0.25, 0.25), (3, 3.0), ("1e-3s", 1e-3), ("0.5", 0.5),
])
def test_parse_duration(text, seconds):
    np.testing.assert_allclose(parse_duration(text), seconds, rtol=1e-15, atol=0)


@pytest.mark.parametrize("text, fraction", [
    ("2%", 0.02), ("0.5%", 0.005), ("100%", 1.0), ("0%", 0.0), (0.02, 0.02), ("0.02", 0.02), (1, 1.0),
])
def test_parse_fraction(text, fraction):
    np.testing.assert_allclose(parse_fraction(text), fraction, rtol=1e-15, atol=0)


@pytest.mark.parametrize("text, bits_per_second", [
    ("64kbit", 64e3), ("1.5mbit", 1.5e6), ("1gbit", 1e9), ("100bit", 100.0), ("2kibit", 2048.0),
    ("64kbps", 512e3),   # tc: bps are bytes per second
    ("1mbps", 8e6), ("10bps", 80.0), ("64KBIT", 64e3), (9600, 9600.0), ("0", 0.0),
])
def test_parse_rate_follows_tc(text, bits_per_second):
    np.testing.assert_allclose(parse_rate(text), bits_per_second, rtol=1e-15, atol=0)


@pytest.mark.parametrize("text, size", [
    ("1500b", 1500), ("2kb", 2048), ("1k", 1024), ("1mb", 1024**2), ("64bit", 8), ("1kbit", 128), (40, 40),
    ("0", 0),
])
def test_parse_size_follows_tc(text, size):
    assert parse_size(text) == size


@pytest.mark.parametrize("parse, value, match", [
    (parse_duration, "abc", r'^delay: expected a duration like "20ms", got "abc"$'),
    (parse_duration, "20 parsecs", r'expected a duration like "20ms" \(units .*ms.*\), got "20 parsecs"'),
    (parse_duration, "-5ms", r"expected a duration ≥ 0"),
    (parse_duration, float("nan"), r"expected a duration"),
    (parse_duration, True, r"expected a duration"),
    (parse_duration, [1], r'expected a duration like "20ms", got \[1\]'),
    (parse_fraction, "150%", r'expected a fraction like "2%" or 0.02 in \[0, 1\]'),
    (parse_fraction, 2, r"in \[0, 1\]"),
    (parse_fraction, "-1%", r"in \[0, 1\]"),
    (parse_fraction, "2 percent", r"expected a fraction"),
    (parse_rate, "64kbits", r'expected a rate like "64kbit"'),
    (parse_rate, "-1kbit", r"expected a rate ≥ 0"),
    (parse_rate, "fast", r'expected a rate like "64kbit", got "fast"'),
    (parse_size, "1.5b", r"whole bytes"),
    (parse_size, "3bit", r"whole bytes"),
    (parse_size, "-1b", r"whole bytes"),
    (parse_size, "1parsec", r'expected a size like "1500b"'),
])
def test_parse_errors(parse, value, match):
    with pytest.raises(ConfigError, match=match):
        parse(value, "delay")


def test_error_without_a_name_has_no_prefix():
    with pytest.raises(ConfigError, match=r'^expected a duration like "20ms", got "abc"$'):
        parse_duration("abc")


@pytest.mark.parametrize("value, text", [(0.02, "20ms"), (1.5, "1.5s"), (250e-6, "250us"), (0.0, "0s"),
                                         (0.27, "270ms")])
def test_format_duration_reads_back(value, text):
    assert format_duration(value) == text
    np.testing.assert_allclose(parse_duration(text), value, rtol=1e-12, atol=0)


@pytest.mark.parametrize("value, text", [(64e3, "64kbit"), (1.5e6, "1.5mbit"), (2e9, "2gbit"), (300.0, "300bit"),
                                         (0.0, "unlimited")])
def test_format_rate(value, text):
    assert format_rate(value) == text


def test_format_fraction_and_size():
    assert format_fraction(0.02) == "2%"
    assert format_fraction(0.001) == "0.1%"
    np.testing.assert_allclose(parse_fraction(format_fraction(0.123)), 0.123, rtol=1e-12, atol=0)
    assert format_size(1500) == "1500B"


@pytest.mark.parametrize("field, parse, values", [
    (Duration, parse_duration, ("20ms", 0.25, 3, "1.5s")),
    (Fraction, parse_fraction, ("2%", 0.02, 1)),
    (Rate, parse_rate, ("64kbit", "64kbps", 9600)),
    (Size, parse_size, ("1500b", "2kb", 40)),
])
def test_field_types_parse_with_the_one_parser_of_their_unit(field, parse, values):
    adapter = TypeAdapter(field)
    for value in values:
        assert adapter.validate_python(value) == parse(value)
        assert type(adapter.validate_python(value)) is type(parse(value))
    schema = adapter.json_schema()
    assert {option["type"] for option in schema["anyOf"]} <= {"number", "integer", "string"} and schema["description"]


def test_field_types_refuse_with_the_parsers_words():
    with pytest.raises(ValueError, match=r'expected a duration like "20ms", got "abc"'):
        TypeAdapter(Duration).validate_python("abc")
    with pytest.raises(ValueError, match="expected a rate"):
        TypeAdapter(Rate).validate_python(True)  # a bool is not a number
