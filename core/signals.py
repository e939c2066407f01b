"""The signals that cross the plant–controller boundary, independent of any wire format."""

from __future__ import annotations

from typing import NamedTuple


class SensorSample(NamedTuple):
    """What the sensor side transmits at an event.

    ``e`` is the posture error (5), ``e_dot`` the sensor-side estimate of ė (valid when
    ``rate_valid``), (``v_r``, ``omega_r``, ``v_r_dot``) the sampled reference inputs and
    ``u_applied`` the input the actuator held just before the sample.
    """

    k: int
    t: float
    e: tuple[float, float, float]
    e_dot: tuple[float, float, float]
    rate_valid: bool
    v_r: float
    omega_r: float
    v_r_dot: float
    u_applied: tuple[float, float]
