"""dnacd.core.state: kinematic map, quaternion -> Euler, FCU clock, reboot, bad input."""

import math

import pytest

from dnacd.core.attitude import quat_to_euler
from dnacd.core.state import INVALID, OK, OUT_OF_ORDER, REBOOT, VehicleState, euler_rates


def quat_from_euler(r, p, y):
    cr, sr = math.cos(r / 2), math.sin(r / 2)
    cp, sp = math.cos(p / 2), math.sin(p / 2)
    cy, sy = math.cos(y / 2), math.sin(y / 2)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


def test_euler_rates_level_equals_body_rates():
    assert euler_rates(0.0, 0.0, 0.1, -0.2, 0.3) == pytest.approx((0.1, -0.2))


def test_euler_rates_tilted_and_yawing_differs_from_body_rates():
    phi, theta, p, q, r = 0.3, 0.2, 0.0, 0.0, 1.0
    pd, td = euler_rates(phi, theta, p, q, r)
    assert pd == pytest.approx(math.cos(phi) * math.tan(theta))
    assert td == pytest.approx(-math.sin(phi))


def test_quaternion_roundtrip():
    for r, p, y in [(0.1, -0.2, 0.3), (-0.5, 0.4, 2.0), (0.0, 0.0, -3.0)]:
        assert quat_to_euler(*quat_from_euler(r, p, y)) == pytest.approx((r, p, y), abs=1e-9)
    assert all(math.isnan(v) for v in quat_to_euler(0, 0, 0, 0))


def test_attitude_sample_and_fcu_clock():
    s = VehicleState()
    assert s.on_attitude(1000, 0.1, -0.1, 0.0, 0.0, 0.0, 0.0) == OK
    assert s.t_us == 1_000_000
    assert s.on_attitude(1000, 0.1, -0.1, 0.0, 0.0, 0.0, 0.0) == OUT_OF_ORDER  # duplicate
    assert s.on_attitude(900, 0.1, -0.1, 0.0, 0.0, 0.0, 0.0) == OUT_OF_ORDER   # reordered, small step back
    assert s.on_attitude(10, 0.1, -0.1, 0.0, 0.0, 0.0, 0.0) == REBOOT           # big step back
    assert s.reboots == 1 and s.t_us == 10_000


@pytest.mark.parametrize("bad", [dict(roll=math.nan), dict(pitch=math.inf), dict(roll=7.0),
                                 dict(pitch=2.0), dict(p=1e4)])
def test_invalid_attitude_dropped(bad):
    s = VehicleState()
    s.on_attitude(1000, 0.1, 0.2, 0.0, 0.0, 0.0, 0.0)
    v = dict(roll=0.0, pitch=0.0, yaw=0.0, p=0.0, q=0.0, r=0.0)
    v.update(bad)
    assert s.on_attitude(1004, v["roll"], v["pitch"], v["yaw"], v["p"], v["q"], v["r"]) == INVALID
    assert list(s.x) == [0.1, 0.2] and s.invalid_attitude == 1


def test_target_body_rates_mapped_at_target_attitude():
    s = VehicleState()
    q = quat_from_euler(0.3, 0.2, 0.5)
    assert s.on_target(1000, q, 0.0, 0.0, 1.0, 0)
    assert list(s.x_d) == pytest.approx([0.3, 0.2])
    assert list(s.x_d_dot) == pytest.approx(list(euler_rates(0.3, 0.2, 0.0, 0.0, 1.0)))
    assert s.target_rate_source == "body_rates"


def test_target_rates_ignored_falls_back_to_filtered_derivative():
    s = VehicleState(rate_filter_tau_s=0.0)  # no filtering: the plain difference
    for k in range(5):
        assert s.on_target(1000 + 4 * k, quat_from_euler(0.01 * k, -0.02 * k, 0.0), 9.0, 9.0, 9.0, 0x07)
    assert list(s.x_d_dot) == pytest.approx([0.01 / 0.004, -0.02 / 0.004], rel=1e-6)
    assert s.target_rate_source == "derivative"


def test_bad_target_and_torque_dropped():
    s = VehicleState()
    assert not s.on_target(1000, (math.nan, 0, 0, 0), 0, 0, 0, 0)
    assert not s.on_target(1000, (1, 0, 0, 0), 0, 0, 0, 0x80)  # attitude ignored
    assert not s.on_torque(1000, 0, [math.nan, 0.0] + [0.0] * 6)
    assert not s.on_torque(1000, 0, [2.0, 0.0] + [0.0] * 6)
    assert not s.on_torque(1000, 1, [0.1, 0.0] + [0.0] * 6)  # other group
    assert s.on_torque(1000, 0, [0.1, -0.2] + [0.0] * 6)
    assert list(s.u_total) == [0.1, -0.2] and s.t_torque_us == 1000
