"""Attitude representations for sim_link: quaternion, ZYX Euler angles, rotation matrix.

Plain Python floats (the physics steps them per RK4 stage; see physics.py on
why not numpy). Quaternions are (w, x, y, z), unit, rotating body FRD vectors
into NED; Euler angles are ZYX (roll, pitch, yaw) [rad]. sim_link's one home
for these conversions (it never imports dnacd, which has its own in
dnacd/core/attitude.py).
"""

from __future__ import annotations

import math


def quat_to_rot(qw: float, qx: float, qy: float, qz: float) -> tuple[float, ...]:
    """Row-major 3x3 rotation body->NED of a unit quaternion (w, x, y, z)."""
    return (
        1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qw * qz), 2 * (qx * qz + qw * qy),
        2 * (qx * qy + qw * qz), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qw * qx),
        2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), 1 - 2 * (qx * qx + qy * qy),
    )


def quat_to_euler(qw: float, qx: float, qy: float, qz: float) -> tuple[float, float, float]:
    """ZYX Euler angles (roll, pitch, yaw) [rad] of a unit quaternion (not normalized here)."""
    roll = math.atan2(2 * (qw * qx + qy * qz), 1 - 2 * (qx * qx + qy * qy))
    s = 2 * (qw * qy - qz * qx)
    pitch = math.asin(s if -1.0 < s < 1.0 else math.copysign(1.0, s))
    yaw = math.atan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
    return roll, pitch, yaw


def euler_to_quat(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """Unit quaternion (w, x, y, z) of ZYX Euler angles [rad]."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )
