"""The search spaces follow the airframe (spaces.vehicle_factors): quad_companion's
bounds as written, another vehicle's moved by its control effectiveness and motor lag."""

import pytest

from dnacd.tools.eval import runner
from dnacd.tools.tune import spaces
from sim_link.physics import load_vehicle


def _g(name):
    vp = load_vehicle(name)
    return vp.torque_scale_nm[0] / vp.inertia_kgm2[0]


def test_quad_companion_bounds_are_the_written_ones():
    raw, _ = runner.scenario_table("exp1_circle", {})
    for ctrl, base in (("none", "pid_ff"), ("indi", "pid_ff"), ("dnac2", "pid_ff"), ("l1", "pid_ff"),
                       ("dnac", "pid_ff"), ("mrac", "pid_ff")):
        for backend in ("python", "rosflight"):
            assert spaces.space_for(ctrl, base, backend, raw) == spaces.space_for(ctrl, base, backend)


def test_racer_bounds_move_with_its_effectiveness():
    raw, _ = runner.scenario_table("exp1_circle_racer", {})
    ratio = _g("quad_racer") / _g("quad_companion")
    assert ratio == pytest.approx(1732.4 / 254.6, rel=1e-3)  # the vehicle files' roll G
    f = spaces.vehicle_factors(raw)
    assert f["g"] == pytest.approx(ratio) and f["inv_g"] == pytest.approx(1 / ratio)
    assert f["tau_m"] == pytest.approx(0.033 / 0.03)
    for ctrl in ("indi", "l1", "dnac2", "dnac"):
        written = {d.name: d for d in spaces.space_for(ctrl, "pid_ff", "python")}
        moved = {d.name: d for d in spaces.space_for(ctrl, "pid_ff", "python", raw)}
        g = moved["g_hat"]
        assert g.lo == pytest.approx(written["g_hat"].lo * ratio, rel=1e-3)
        assert g.hi == pytest.approx(written["g_hat"].hi * ratio, rel=1e-3)
        # the racer's truth lies inside every g_hat range (above DNAC's as written)
        assert g.lo < _g("quad_racer") < g.hi
        for name in set(written) - {"g_hat", "actuator_tau_s"}:
            assert moved[name] == written[name]  # rates, poles, learning rates: no vehicle unit
    pid = {d.name: d for d in spaces.space_for("none", "pid_ff", "python", raw)}
    ref = {d.name: d for d in spaces.space_for("none", "pid_ff", "python")}
    for name in ("p", "ki", "d", "ff"):
        assert pid[name].hi == pytest.approx(ref[name].hi / ratio, rel=1e-3)
    # the racer's own vehicle-file P lies inside its moved range
    assert pid["p"].lo < load_vehicle("quad_racer").autopilot["roll_p"] < pid["p"].hi
    assert pid["d_lpf_hz"] == ref["d_lpf_hz"] and pid["i_limit"] == ref["i_limit"]
    tau = {d.name: d for d in spaces.space_for("indi", "pid_ff", "python", raw)}["actuator_tau_s"]
    assert tau.lo == pytest.approx(0.0033) and tau.hard == (None, 1.0)


def test_unknown_vehicle_is_named():
    with pytest.raises(spaces.TuneError, match="no_such_frame"):
        spaces.vehicle_factors({"vehicle": "no_such_frame"})
