"""`none`: zero added torque, the autopilot's PID alone (the baseline)."""

from __future__ import annotations

from dnacd.control.base import ControllerBase


class NoneController(ControllerBase):
    """Always returns a zero offset [normalized torque]."""

    name = "none"

    def _step(self, dt_s, adapt, x, x_dot, x_d, x_d_dot, u_total) -> tuple[float, float]:
        # A pair of floats, as the shell reads it: a numpy array here cost an allocation per step.
        return 0.0, 0.0
