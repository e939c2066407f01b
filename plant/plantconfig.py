"""The plant section of a scenario: integration, actuator limits and sensor-side estimation."""

from __future__ import annotations

import math
from typing import Annotated, Literal

from ncs.core.validation import ConfigModel, Finite, Positive, SubstepCount, array

EstimatorKind = Literal["levant", "backward"]


class PlantConfig(ConfigModel):
    """Plant-side integration, actuators and sensor-side estimation.

    ``substeps`` fixed RK4 steps per sample under a zero-order hold on u. Actuator
    limits saturate |v| and |ω| when given. ``derivative_estimator`` produces ė̂ on the
    sensor side at every sample (see :mod:`plant.differentiator`).
    """

    section = "plant"

    substeps: SubstepCount = 2
    v_limit: Positive | None = None
    w_limit: Positive | None = None
    initial_error: Annotated[tuple[Finite, Finite, Finite], array(3)] = (0.2, 0.2, 0.2 * math.pi)
    derivative_estimator: EstimatorKind = "backward"
    levant_lipschitz: Positive = 2.0
