"""Reference trajectories for the vehicle's position loop.

One contract (rotorpy style): a trajectory is built from its parameters and
``update(t_s) -> dict`` returns ``pos_ned`` (3,) [m], ``vel_ned`` (3,) [m/s],
``acc_ned`` (3,) [m/s^2] as tuples of floats, and ``yaw`` [rad], for any
t_s >= 0 (sim time since boot). Periodic trajectories start at rest and ramp
their phase rate up over ``ramp_s`` (phase theta(t) = w t^2 / (2 ramp) for
t < ramp, then w (t - ramp/2)), so velocity is continuous at t = 0.
"""

from __future__ import annotations

import math


class TrajectoryError(ValueError):
    """Bad trajectory parameters (the message names the key)."""


def _phase(t: float, w: float, ramp: float) -> tuple[float, float, float]:
    """theta [rad], theta_dot [rad/s], theta_ddot [rad/s^2] of the ramped phase."""
    if t <= 0.0:
        return 0.0, 0.0, 0.0
    if ramp > 0.0 and t < ramp:
        return w * t * t / (2.0 * ramp), w * t / ramp, w / ramp
    return w * (t - ramp / 2.0), w, 0.0


class Hover:
    """Hold ``pos_ned`` [m] and ``yaw_rad`` [rad]."""

    def __init__(self, pos_ned=(0.0, 0.0, -1.0), yaw_rad: float = 0.0) -> None:
        self.p = tuple(float(a) for a in pos_ned)
        self.yaw = float(yaw_rad)

    def update(self, t_s: float) -> dict:
        return {"pos_ned": self.p, "vel_ned": (0.0, 0.0, 0.0), "acc_ned": (0.0, 0.0, 0.0), "yaw": self.yaw}


class _Planar:
    """A planar curve c(theta) around ``center_ned`` at constant altitude."""

    def __init__(self, center_ned, period_s: float, ramp_s: float, yaw_rad: float) -> None:
        if not period_s > 0:
            raise TrajectoryError(f"period_s={period_s!r}: must be > 0")
        if not ramp_s >= 0:
            raise TrajectoryError(f"ramp_s={ramp_s!r}: must be >= 0")
        self.c = tuple(float(a) for a in center_ned)
        self.w = 2.0 * math.pi / float(period_s)
        self.ramp = float(ramp_s)
        self.yaw = float(yaw_rad)

    def curve(self, th: float) -> tuple[float, float, float, float, float, float]:
        """(n, e, dn/dth, de/dth, d2n/dth2, d2e/dth2) relative to the centre."""
        raise NotImplementedError

    def update(self, t_s: float) -> dict:
        th, thd, thdd = _phase(t_s, self.w, self.ramp)
        n, e, dn, de, ddn, dde = self.curve(th)
        c = self.c
        return {
            "pos_ned": (c[0] + n, c[1] + e, c[2]),
            "vel_ned": (dn * thd, de * thd, 0.0),
            "acc_ned": (ddn * thd * thd + dn * thdd, dde * thd * thd + de * thdd, 0.0),
            "yaw": self.yaw,
        }


class Circle(_Planar):
    """Circle of ``radius_m`` around ``center_ned``, one lap per ``period_s``,
    starting at the north-most point and going clockwise seen from above
    (north -> east). The paper's experiment 1 uses radius 1 m."""

    def __init__(self, center_ned=(0.0, 0.0, -1.0), radius_m: float = 1.0, period_s: float = 8.0,
                 ramp_s: float = 3.0, yaw_rad: float = 0.0) -> None:
        super().__init__(center_ned, period_s, ramp_s, yaw_rad)
        if not radius_m > 0:
            raise TrajectoryError(f"radius_m={radius_m!r}: must be > 0")
        self.r = float(radius_m)

    def curve(self, th):
        r = self.r
        c, s = math.cos(th), math.sin(th)
        return r * c, r * s, -r * s, r * c, -r * c, -r * s


class Rose(_Planar):
    """Four-petal rose r = a sin(2 theta) (the paper's experiment 2, a = 2.8 m),
    theta running 0..2 pi once per ``period_s``. Petals are centred on the
    NE, SE, SW and NW diagonals; it starts (and passes) through the centre."""

    def __init__(self, center_ned=(0.0, 0.0, -1.0), a_m: float = 2.8, period_s: float = 40.0,
                 ramp_s: float = 3.0, yaw_rad: float = 0.0) -> None:
        super().__init__(center_ned, period_s, ramp_s, yaw_rad)
        if not a_m > 0:
            raise TrajectoryError(f"a_m={a_m!r}: must be > 0")
        self.a = float(a_m)

    def curve(self, th):
        a = self.a
        s2, c2 = math.sin(2 * th), math.cos(2 * th)
        c, s = math.cos(th), math.sin(th)
        rr, dr, ddr = a * s2, 2 * a * c2, -4 * a * s2
        n, e = rr * c, rr * s
        dn = dr * c - rr * s
        de = dr * s + rr * c
        ddn = ddr * c - 2 * dr * s - rr * c
        dde = ddr * s + 2 * dr * c - rr * s
        return n, e, dn, de, ddn, dde


class Figure8(_Planar):
    """Figure-8 (lemniscate of Gerono): north = A sin(theta), east = A sin(2 theta)/2,
    with A = ``half_length_m``."""

    def __init__(self, center_ned=(0.0, 0.0, -1.0), half_length_m: float = 1.5, period_s: float = 12.0,
                 ramp_s: float = 3.0, yaw_rad: float = 0.0) -> None:
        super().__init__(center_ned, period_s, ramp_s, yaw_rad)
        if not half_length_m > 0:
            raise TrajectoryError(f"half_length_m={half_length_m!r}: must be > 0")
        self.A = float(half_length_m)

    def curve(self, th):
        A = self.A
        s, c = math.sin(th), math.cos(th)
        s2, c2 = math.sin(2 * th), math.cos(2 * th)
        return A * s, A * s2 / 2, A * c, A * c2, -A * s, -2 * A * s2


TRAJECTORIES = {"hover": Hover, "circle": Circle, "rose": Rose, "figure8": Figure8}

# Keys each type accepts (besides "type"), with defaults, for the scenario loader and docs.
TRAJECTORY_KEYS = {
    "hover": {"pos_ned": [0.0, 0.0, -1.0], "yaw_rad": 0.0},
    "circle": {"center_ned": [0.0, 0.0, -1.0], "radius_m": 1.0, "period_s": 8.0, "ramp_s": 3.0, "yaw_rad": 0.0},
    "rose": {"center_ned": [0.0, 0.0, -1.0], "a_m": 2.8, "period_s": 40.0, "ramp_s": 3.0, "yaw_rad": 0.0},
    "figure8": {"center_ned": [0.0, 0.0, -1.0], "half_length_m": 1.5, "period_s": 12.0, "ramp_s": 3.0,
                "yaw_rad": 0.0},
}


def make_trajectory(table: dict, where: str = "[trajectory]"):
    """Build a trajectory from a scenario's [trajectory] table.

    Raises TrajectoryError naming the unknown type or key."""
    table = dict(table)
    typ = table.pop("type", "hover")
    if typ not in TRAJECTORIES:
        raise TrajectoryError(f"{where} type={typ!r}: unknown (allowed: {sorted(TRAJECTORIES)})")
    allowed = TRAJECTORY_KEYS[typ]
    for k in table:
        if k not in allowed:
            raise TrajectoryError(f"{where} unknown key {k!r} for type {typ!r} (allowed: {sorted(allowed)})")
    kw = {**allowed, **table}
    for k, v in kw.items():
        if k.endswith("_ned"):
            if not (isinstance(v, list) and len(v) == 3 and all(isinstance(a, (int, float)) for a in v)):
                raise TrajectoryError(f"{where} {k}={v!r}: expected a list of 3 numbers [m]")
        elif not isinstance(v, (int, float)) or isinstance(v, bool):
            raise TrajectoryError(f"{where} {k}={v!r}: expected a number")
    return TRAJECTORIES[typ](**kw)
