"""The airframes (sim_link/vehicles/*.toml): each file's numbers agree with its
own geometry and with the shared PID design rule, the firmware's gains are the
same physical gains in ROSflight's unit, the racer's scenarios keep exp1's and
exp2's disturbance tables, and the PID alone hovers each airframe (the firmware
backend in tests/firmware/test_sim_rosflight_racer.py)."""

from __future__ import annotations

import math

import pytest

from dnacd.tools.eval import runner
from sim_link.calibrate import fly
from sim_link.physics import load_vehicle
from sim_link.scenario import ScenarioError, load_raw, load_scenario

AIRFRAMES = ("quad_companion", "quad_racer")
OMEGA_N, ZETA = 12.0, 0.8  # the roll/pitch attitude PID's design rule [rad/s], [-]


@pytest.mark.parametrize("name", AIRFRAMES)
def test_torque_unit_is_the_mixers_full_differential_torque(name):
    vp = load_vehicle(name)
    d = vp.arm_m / math.sqrt(2.0)
    assert vp.torque_scale_nm[0] == pytest.approx(4 * d * vp.thrust_max_n, rel=2e-3)
    assert vp.torque_scale_nm[1] == vp.torque_scale_nm[0]
    assert vp.torque_scale_nm[2] == pytest.approx(4 * vp.yaw_moment_per_thrust_m * vp.thrust_max_n, rel=2e-3)


@pytest.mark.parametrize("name", AIRFRAMES)
def test_attitude_pid_follows_the_design_rule(name):
    """P * unit / I = omega_n^2 and D * unit / I = 2 zeta omega_n, per axis (1 %)."""
    vp = load_vehicle(name)
    ap = vp.autopilot
    for i, ax in enumerate(("roll", "pitch")):
        k = vp.torque_scale_nm[i] / vp.inertia_kgm2[i]  # (rad/s^2) per normalized torque
        assert ap[f"{ax}_p"] * k == pytest.approx(OMEGA_N ** 2, rel=0.01), ax
        assert ap[f"{ax}_d"] * k == pytest.approx(2 * ZETA * OMEGA_N, rel=0.01), ax
    assert ap["nominal_mass_kg"] == vp.mass_kg


@pytest.mark.parametrize("name", AIRFRAMES)
def test_firmware_gains_are_the_same_physical_gains(name):
    vp, raw = load_vehicle(name), {"vehicle": name}
    ratio = runner.rosflight_torque_ratio(raw)
    assert ratio == pytest.approx(2 * math.sqrt(2), rel=2e-3)  # any symmetric X in this convention
    fw, ap = vp.rosflight, vp.autopilot
    for ax in ("ROLL", "PITCH"):
        assert fw[f"PID_{ax}_ANG_P"] == pytest.approx(ap[f"{ax.lower()}_p"] * ratio, rel=0.01)
        assert fw[f"PID_{ax}_ANG_D"] == pytest.approx(ap[f"{ax.lower()}_d"] * ratio, rel=0.01)
    assert fw["PID_YAW_RATE_P"] == pytest.approx(ap["yaw_d"] * 4.0, rel=0.01)


def test_torque_ratio_comes_from_the_scenarios_vehicle():
    assert runner.rosflight_torque_ratio() == runner.ROSFLIGHT_TORQUE_RATIO  # quad_companion, bit for bit
    racer = runner.rosflight_torque_ratio({"vehicle": "quad_racer"})
    assert racer == 4.331 / (12.25 * 0.125) != runner.ROSFLIGHT_TORQUE_RATIO
    v = runner.make_variants("pid_i", backend="rosflight", scenario="exp1_circle_racer")[0]
    ki = v.scenario["autopilot"]["rosflight_params"]["PID_ROLL_ANG_I"]
    ki_py = runner.pid_i_gains({"vehicle": "quad_racer"})["roll"]
    assert ki == round(ki_py * racer, 6)
    # the untuned I keeps quad_companion's I/P corner: x the racer's P over quad_companion's
    assert ki_py == pytest.approx(runner.PID_I_GAIN * 0.0831 / 0.566, rel=2e-3)
    assert runner.pid_i_gains() == {"roll": runner.PID_I_GAIN, "pitch": runner.PID_I_GAIN}
    py = runner.make_variants("pid_i,pid_ff", backend="python", scenario="exp1_circle_racer")
    for v in py:  # the evaluation flies them on the racer's scenario
        assert v.scenario["autopilot"]["roll_i"] == ki_py
    with pytest.raises(runner.EvalError, match="no_such_frame"):
        runner.rosflight_torque_ratio({"vehicle": "no_such_frame"})


@pytest.mark.parametrize("racer, base, bottle, walls", [("exp1_circle_racer", "exp1_circle", 1, None),
                                                        ("exp2_rose_racer", "exp2_rose", 2, 1)])
def test_racer_scenarios_keep_the_disturbance_tables(racer, base, bottle, walls):
    """Every table of the paper's scenario but the bottle's attach point and volume and the
    walls' pull and tilt, scaled by the racer's hover thrust (and arm) (stated in the file)."""
    r, _ = load_raw(racer)
    b, _ = load_raw(base)
    assert r["vehicle"] == "quad_racer" and r["name"] == racer
    assert r["trajectory"] == b["trajectory"] and r["duration_s"] == b["duration_s"]
    assert len(r["disturbance"]) == len(b["disturbance"])
    for i, (dr, db) in enumerate(zip(r["disturbance"], b["disturbance"])):
        if i not in (bottle, walls):
            assert dr == db
    if walls is not None:
        wr, wb = r["disturbance"][walls], b["disturbance"][walls]
        assert wr["type"] == "walls" and {k for k in wb if wr[k] != wb[k]} == {"force_max_n", "torque_max_nm"}
        racer_v, comp = load_vehicle("quad_racer"), load_vehicle("quad_companion")
        weight = racer_v.mass_kg / comp.mass_kg
        assert wr["force_max_n"] == pytest.approx(wb["force_max_n"] * weight, rel=2e-3)
        assert wr["torque_max_nm"] == pytest.approx(
            wb["torque_max_nm"] * weight * racer_v.arm_m / comp.arm_m, rel=2e-3)
    changed = {k for k in b["disturbance"][bottle] if r["disturbance"][bottle][k] != b["disturbance"][bottle][k]}
    assert changed == {"attach_body_m", "liquid_volume_ml"}
    assert load_scenario(racer).vehicle == "quad_racer"


def test_scenario_base_errors_name_the_file(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text('base = "exp1_circle"\n[disturbance.7]\nliquid_volume_ml = 1.0\n')
    with pytest.raises(ScenarioError, match=r"bad.toml.disturbance.7: no such list item"):
        load_scenario(str(p))
    loop = tmp_path / "loop.toml"
    loop.write_text('base = "loop.toml"\n')
    with pytest.raises(ScenarioError, match="base chain longer"):
        load_scenario(str(loop))


@pytest.mark.parametrize("name", AIRFRAMES)
def test_pid_alone_hovers_each_airframe(tmp_path, name):
    """Lockstep (in-process) flight of the Python autopilot from a 0.1 rad roll and pitch:
    level within 0.5 deg and 5 cm of the set point after 2 s, on each airframe's own gains."""
    p = tmp_path / "h.toml"
    p.write_text(f'vehicle = "{name}"\n[trajectory]\ntype = "hover"\npos_ned = [0.0, 0.0, -1.0]\n'
                 '[initial]\nrpy_rad = [0.1, -0.1, 0.0]\n')
    t = fly(str(p), duration_s=3.0, seed=0)
    late = t["t_s"] >= 2.0
    assert max(abs(t["roll"][late]).max(), abs(t["pitch"][late]).max()) < math.radians(0.5)
    assert abs(t["pos_d"][late] + 1.0).max() < 0.05 and abs(t["pos_n"][late]).max() < 0.05
    assert abs(t["roll"][:25]).max() > 0.09  # it did start tilted
