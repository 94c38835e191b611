"""Sensor models for firmware in the loop: what an FCU's chips would read,
computed from sim_link's physics state (pure functions, SI units, body FRD).
"""

from __future__ import annotations

import math

from sim_link.physics import quat_to_rot

P0_PA = 101325.0  # sea-level standard pressure [Pa]
# Earth field in NED [T] (mid-latitude: 22 uT north, 42 uT down; no declination).
MAG_NED_T = (2.2e-5, 0.0, 4.2e-5)


def _to_body(R, v):
    """NED vector -> body FRD with R (row-major body->NED): R^T v."""
    return (R[0] * v[0] + R[3] * v[1] + R[6] * v[2],
            R[1] * v[0] + R[4] * v[1] + R[7] * v[2],
            R[2] * v[0] + R[5] * v[1] + R[8] * v[2])


def specific_force_body(quat, acc_ned, g_mps2: float) -> tuple:
    """Accelerometer reading [m/s^2, body FRD]: R^T (a - g), a and g in NED
    (level at rest: (0, 0, -g))."""
    R = quat_to_rot(*quat)
    return _to_body(R, (acc_ned[0], acc_ned[1], acc_ned[2] - g_mps2))


def mag_body(quat) -> tuple:
    """Magnetometer reading [T, body FRD] of MAG_NED_T."""
    return _to_body(quat_to_rot(*quat), MAG_NED_T)


def baro_pressure_pa(pos_d_m: float) -> float:
    """ISA static pressure [Pa] at altitude -pos_d_m above the sea-level origin."""
    h = -pos_d_m
    return P0_PA * (1.0 - 2.25577e-5 * h) ** 5.25588


def battery(thrust_total_n: float, v_full: float = 16.8) -> tuple[float, float]:
    """(voltage [V], current [A]): a 4S pack held full, current ~ 0.9 A per N
    of thrust (a rough figure for 10 in props; the firmware only logs it)."""
    return v_full, 0.9 * max(0.0, thrust_total_n)


def euler_from_quat(w: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    """ZYX roll, pitch, yaw [rad]."""
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw
