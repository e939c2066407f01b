"""Scenario: the validated configuration, the in-process closed loop and its metrics.

This package is pure: no Zenoh, msgpack, files or clocks (loading TOML lives in
:mod:`scenario.loading`, which only parses text it is given or a path).
"""
