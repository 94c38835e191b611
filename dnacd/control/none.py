"""`none`: zero added torque, the autopilot's PID alone (the baseline)."""

from __future__ import annotations

import numpy as np

from dnacd.control.base import ControllerBase


class NoneController(ControllerBase):
    """Always returns a zero offset [normalized torque]."""

    name = "none"

    def _step(self, dt_s, adapt, x, x_dot, x_d, x_d_dot, u_total) -> np.ndarray:
        return np.zeros(2)
