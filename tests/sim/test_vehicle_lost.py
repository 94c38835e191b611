"""A lost vehicle ends the flight (sim_link.core.Sim.lost()): a diverging
state would otherwise overflow what MAVLink can carry and stall a lockstep
run. Unit level here; through sim_link's CLI and the evaluation harness in
tests/eval/test_vehicle_lost_run.py."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from sim_link.core import LOST_DISTANCE_M, CrashLimits, Sim
from sim_link.scenario import ScenarioError, load_scenario, parse_scenario


def lost_scenario(tmp_path: Path) -> Path:
    """exp1_circle's disturbances with no roll/pitch attitude gains: the
    bottle's torque tips the vehicle over and it falls away."""
    from sim_link.scenario import resolve_path

    text = resolve_path("exp1_circle").read_text()
    p = tmp_path / "lost.toml"
    p.write_text(text.replace('name = "exp1_circle"', 'name = "lost"')
                 + "\n[autopilot]\nroll_p = 0.0\nroll_d = 0.0\npitch_p = 0.0\npitch_d = 0.0\n")
    return p


def test_hover_is_not_lost():
    sim = Sim(load_scenario("hover"), seed=0)
    for _ in range(250):
        sim.advance(sim.tick_s)
        assert sim.lost() is None


def test_no_attitude_gains_lose_the_vehicle(tmp_path):
    sim = Sim(load_scenario(str(lost_scenario(tmp_path))), seed=0)
    why, t = None, 0.0
    while why is None and t < 20.0:
        sim.advance(sim.tick_s)
        t += sim.tick_s
        why = sim.lost()
    assert why is not None and ("non-finite" in why or f"> {LOST_DISTANCE_M:g} m" in why), why
    assert t < 20.0


# -- would have crashed (sim_link.core.CrashLimits) --------------------------------------------

def _hover(**crash):
    raw = {"name": "h", "duration_s": 5.0, "trajectory": {"type": "hover", "pos_ned": [0.0, 0.0, -1.0]}}
    if crash:
        raw["crash"] = crash
    return Sim(parse_scenario(raw), seed=0)


def _tilt(sim, deg, axis=0):
    """Set the attitude to ``deg`` of roll (axis 0) or pitch (axis 1), unit quaternion."""
    h = math.radians(deg) / 2
    y = sim.phys.y
    y[6], y[7], y[8], y[9] = math.cos(h), math.sin(h) if axis == 0 else 0.0, math.sin(h) if axis == 1 else 0.0, 0.0


def test_crash_limits_defaults():
    assert CrashLimits() == CrashLimits(tilt_deg=80.0, rate_radps=34.9, floor_d_m=0.0)


def test_each_crash_limit_fires_and_not_just_inside_it():
    sim = _hover()
    assert sim.crash() is None
    # ground contact: the centre at the floor (pos_d >= 0), not 1 cm above it
    sim.phys.y[2] = -0.01
    assert sim.crash() is None
    sim.phys.y[2] = 0.0
    assert "ground contact" in sim.crash()
    sim.phys.y[2] = -1.0
    # tilt: roll or pitch (or both) past 80 deg from the vertical
    for axis in (0, 1):
        _tilt(sim, 79.5, axis)
        assert sim.crash() is None
        _tilt(sim, 80.5, axis)
        assert sim.crash().startswith("tilt ") and "(> 80 deg)" in sim.crash()
    _tilt(sim, 179.0)  # upside down
    assert sim.crash().startswith("tilt 179")
    _tilt(sim, 0.0)
    # body rate on any axis past 34.9 rad/s (the gyro's 2000 deg/s range)
    for i in (10, 11, 12):
        sim.phys.y[i] = 34.8
        assert sim.crash() is None
        sim.phys.y[i] = -35.0
        assert "body rate 35.0 rad/s" in sim.crash()
        sim.phys.y[i] = 0.0
    assert sim.crash() is None


def test_scenario_crash_table_overrides_and_is_checked():
    sim = _hover(tilt_deg=45.0, rate_radps=10.0, floor_d_m=2.0)
    assert sim.crash_limits == CrashLimits(45.0, 10.0, 2.0)
    _tilt(sim, 50.0)
    assert sim.crash().startswith("tilt 50")
    with pytest.raises(ScenarioError, match=r"unknown key crash\.'tilt'"):
        _hover(tilt=45.0)
    with pytest.raises(ScenarioError, match=r"crash\.tilt_deg=-5: expected a number in \(0, 180\]"):
        _hover(tilt_deg=-5)


def test_nominal_flights_do_not_crash():
    # The PID alone on exp1_circle's disturbances (the bottle, the fan), no offsets: 15 s.
    sim = Sim(load_scenario("exp1_circle"), seed=0)
    worst = {"tilt": 0.0, "rate": 0.0, "alt": 1e9}
    for _ in range(int(15.0 / sim.tick_s)):
        sim.advance(sim.tick_s)
        assert sim.lost() is None and sim.crash() is None, sim.crash()
        r, p, _ = sim.phys.euler()
        worst["tilt"] = max(worst["tilt"], abs(math.degrees(r)), abs(math.degrees(p)))
        worst["rate"] = max(worst["rate"], *(abs(w) for w in sim.phys.rates))
        worst["alt"] = min(worst["alt"], -sim.phys.pos_ned[2])
    # The margins (docs/sim_link.md quotes them): far inside every limit.
    assert worst["tilt"] < 40.0 and worst["rate"] < 10.0 and worst["alt"] > 0.5, worst


def test_no_attitude_gains_would_have_crashed_before_it_is_lost(tmp_path):
    sim = Sim(load_scenario(str(lost_scenario(tmp_path))), seed=0)
    crashed = lost = None
    t = 0.0
    while lost is None and t < 20.0:
        sim.advance(sim.tick_s)
        t += sim.tick_s
        lost = sim.lost()
        if lost is None and crashed is None and sim.crash() is not None:
            crashed = (t, sim.crash())
    assert crashed is not None and lost is not None and crashed[0] < t, (crashed, lost, t)


def test_an_overflow_in_the_integration_is_a_loss_not_a_crash(monkeypatch):
    """A diverging state overflowed a float power in the fan's air speed (OverflowError,
    found tuning quad_racer) before it turned non-finite: sim_link crashed with rc 1."""
    sim = Sim(load_scenario("exp1_circle"), seed=0)
    sim.advance(sim.tick_s)
    assert sim.lost() is None
    calls = []

    def boom():
        calls.append(1)
        raise OverflowError(34, "Numerical result out of range")

    monkeypatch.setattr(sim, "_physics_step", boom)
    sim.advance(sim.tick_s)  # no exception
    assert "non-finite vehicle state" in sim.lost() and "overflowed" in sim.lost()
    sim.advance(sim.tick_s)
    assert len(calls) == 1  # a lost state is not integrated further
