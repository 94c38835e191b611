"""Metrics on synthetic truth columns with answers known in closed form."""

import math

import numpy as np
import pytest

from dnacd.tools.eval import metrics

DEG = 180.0 / math.pi


def cols(n=1000, dt=0.004, **over):
    t = np.arange(n) * dt
    z = np.zeros(n)
    c = {k: z.copy() for k in metrics.REQUIRED}
    c["t_s"] = t
    c.update(over)
    return c


def test_attitude_l2_is_rms_of_error_norm_in_deg():
    n = 1000
    c = cols(n, roll_target=np.full(n, 0.03), pitch_target=np.full(n, -0.04))  # |e| = 0.05 rad
    m = metrics.compute(c, warmup_s=0.0, authority=0.2)
    assert m["attitude_l2_deg"] == pytest.approx(0.05 * DEG)
    assert m["sigma_roll_deg"] == pytest.approx(0.0, abs=1e-12)  # a constant bias has no spread
    assert m["roll_rms_deg"] == pytest.approx(0.03 * DEG)


def test_sigma_is_std_of_error_and_sign_is_target_minus_true():
    n = 4000
    t = np.arange(n) * 0.004
    roll = 0.1 * np.sin(2 * math.pi * t)  # true attitude oscillates; target 0
    c = cols(n, roll=roll)
    m = metrics.compute(c, warmup_s=0.0, authority=0.2)
    assert m["sigma_roll_deg"] == pytest.approx(0.1 / math.sqrt(2) * DEG, rel=1e-3)
    er, _ = metrics.attitude_errors(c)
    assert np.allclose(er, -roll)


def test_window_excludes_warmup():
    n = 2000
    t = np.arange(n) * 0.004
    rt = np.where(t < 4.0, 1.0, 0.01)  # huge error only during the warm-up
    m = metrics.compute(cols(n, roll_target=rt), warmup_s=4.0, authority=0.2)
    assert m["attitude_l2_deg"] == pytest.approx(0.01 * DEG)
    with pytest.raises(metrics.MetricsError, match="no truth rows"):
        metrics.compute(cols(n), warmup_s=100.0, authority=0.2)


def test_position_velocity_3d_in_cm():
    n = 500
    c = cols(n, pos_d_n=np.full(n, 0.03), pos_d_d=np.full(n, 0.04), vel_e=np.full(n, 0.2))
    m = metrics.compute(c, warmup_s=0.0, authority=0.2)
    assert m["position_l2_cm"] == pytest.approx(5.0)
    assert m["velocity_l2_cms"] == pytest.approx(20.0)


def test_effort_and_saturation():
    n = 1000
    u = np.where(np.arange(n) < 250, 0.2, 0.0)  # at the 0.2 limit a quarter of the time
    m = metrics.compute(cols(n, offset_applied_pitch=u), warmup_s=0.0, authority=0.2)
    assert m["saturation_pct"] == pytest.approx(25.0)
    assert m["effort_rms"] == pytest.approx(math.sqrt(0.25 * 0.04))


def test_laps_and_learning_shape():
    n = 2500  # 10 s
    t = np.arange(n) * 0.004
    rt = np.where(t < 6.0, 0.02, 0.01)
    laps = metrics.lap_errors(cols(n, roll_target=rt), warmup_s=2.0, lap_s=4.0)
    assert laps == pytest.approx([0.02 * DEG, 0.01 * DEG])  # 2-6 s, 6-10 s (complete laps only)


def test_moving_rms_and_time_to_adapt():
    n = 5000  # 20 s
    t = np.arange(n) * 0.004
    # error 5 deg from t = 5 s, decaying to 0.5 deg with time constant 1 s
    e = np.where(t < 5.0, 0.5, 0.5 + 4.5 * np.exp(-(t - 5.0))) / DEG
    c = cols(n, roll_target=e)
    mr = metrics.moving_rms(t, metrics.error_norm_deg(c), 1.0)
    assert mr[1000] == pytest.approx(0.5)
    ta = metrics.time_to_adapt(c, t_on_s=5.0, threshold_deg=1.0, win_s=1.0)
    # 0.5 + 4.5 exp(-x) = 1 at x = ln 9 = 2.2 s; the trailing 1 s RMS gets there a bit later
    assert 2.2 < ta < 3.4
    assert metrics.time_to_adapt(c, t_on_s=5.0, threshold_deg=0.1) == math.inf
    assert metrics.time_to_adapt(c, t_on_s=5.0, threshold_deg=10.0) == 0.0


def test_tracking_lost_and_missing_column():
    n = 1000
    c = cols(n)
    assert not metrics.tracking_lost(c, warmup_s=0.0, limit_deg=5.0)
    c["roll"][600] = np.nan
    assert metrics.tracking_lost(c, warmup_s=0.0, limit_deg=5.0)
    del c["pos_e"]
    with pytest.raises(metrics.MetricsError, match="pos_e"):
        metrics.compute(c, warmup_s=0.0, authority=0.2)
