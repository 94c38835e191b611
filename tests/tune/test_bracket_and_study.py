"""The tuning loop on synthetic objectives (no flights): the bracket rule, the
budget, resuming a study whose process died, the robustness verdict."""

import math

import pytest

optuna = pytest.importorskip("optuna")

from dnacd.tools.tune import bracket, objective, spaces, study as st  # noqa: E402

optuna.logging.set_verbosity(optuna.logging.WARNING)

X = spaces.Dim("x", 1.0, 10.0, True, "1", "synthetic log dim")
Y = spaces.Dim("y", 0.0, 1.0, False, "1", "synthetic linear dim", hard=(0.0, None))


def _study():
    return optuna.create_study(direction="minimize", sampler=optuna.samplers.TPESampler(seed=3))


def _fn(opt_x, opt_y):
    def fn(v):
        return (math.log10(v["x"]) - math.log10(opt_x)) ** 2 + (v["y"] - opt_y) ** 2, True, [], {}
    return fn


def test_position_status_widen():
    assert bracket.position(10.0, 1.0, 100.0, True) == pytest.approx(0.5)
    assert bracket.status(1.05, 1.0, 100.0, True) == "low" and bracket.status(95.0, 1.0, 100.0, True) == "high"
    assert bracket.status(10.0, 1.0, 100.0, True) == "bracketed"
    assert bracket.widen(1.0, 100.0, "high", True) == (1.0, 1000.0)
    assert bracket.widen(1.0, 100.0, "low", True) == (0.1, 100.0)
    assert bracket.widen(0.5, 1.5, "high", False) == (0.5, 2.5)
    assert bracket.widen(0.05, 1.0, "low", False, hard=(0.05, None)) is None  # at its hard limit


def test_optimum_on_a_bound_is_widened_then_bracketed():
    s = _study()
    # optimum at x = 40, outside [1, 10]: the first round's best sits on the high bound
    res = st.tune_label(s, (X, Y), 16, st.SyncExecutor(_fn(40.0, 0.5)), max_widen=2)
    assert res.widened and res.widened[0]["dim"] == "x" and res.widened[0]["to"] == [1.0, 100.0]
    assert res.bounds["x"] == [1.0, 100.0] and res.bracket == {"x": "bracketed", "y": "bracketed"}
    assert res.rounds == 2 and res.trials == 32  # the same budget again for the widened round
    assert 20.0 < res.best_params["x"] < 80.0


def test_optimum_inside_is_bracketed_without_widening():
    s = _study()
    res = st.tune_label(s, (X, Y), 16, st.SyncExecutor(_fn(3.0, 0.4)), max_widen=2)
    assert res.widened == [] and res.rounds == 1 and res.trials == 16
    assert res.bracket == {"x": "bracketed", "y": "bracketed"}


def test_hard_limit_and_widen_limit_are_reported():
    s = _study()
    res = st.tune_label(s, (X, Y), 30, st.SyncExecutor(_fn(3.0, -1.0)), max_widen=2)  # y wants < 0: hard 0
    assert res.bracket["y"] == "not bracketed (low bound at its hard limit)" and res.bracket["x"] == "bracketed"
    s = _study()
    res = st.tune_label(s, (X, Y), 12, st.SyncExecutor(_fn(1e6, 0.5)), max_widen=1)
    assert res.rounds == 2 and res.bracket["x"] == "not bracketed (high)"


def test_resume_keeps_complete_trials_and_reasks_the_dead_ones():
    s = _study()
    fn = _fn(3.0, 0.4)
    st.run_round(s, (X, Y), {"x": [1.0, 10.0], "y": [0.0, 1.0]}, 3, st.SyncExecutor(fn), 1)
    s.ask()  # a trial a killed process left RUNNING
    calls = []
    res = st.tune_label(s, (X, Y), 5, st.SyncExecutor(lambda v: calls.append(v) or fn(v)), max_widen=0)
    states = [t.state.name for t in s.trials]
    assert states.count("COMPLETE") == 5 and states.count("FAIL") == 1 and "RUNNING" not in states
    assert len(calls) == 2 and res.trials == 5  # only the missing ones flew
    again = st.tune_label(s, (X, Y), 5, st.SyncExecutor(lambda v: calls.append(v) or fn(v)), max_widen=0)
    assert len(calls) == 2 and again.best_number == res.best_number  # a rerun adds nothing
    # The wall time covers every trial flown, also those of the process before the crash.
    assert again.wall_s == pytest.approx(st.flown_s(s)) and again.wall_s >= res.wall_s > 0.0


def test_infeasible_trials_count_in_the_budget_but_are_never_best():
    s = _study()
    # feasible only for y > 0.5, while the objective prefers y = 0
    ex = st.SyncExecutor(lambda v: (v["y"], v["y"] > 0.5, [] if v["y"] > 0.5 else ["y too small"], {}))
    res = st.tune_label(s, (X, Y), 12, ex, max_widen=0)
    assert res.trials == 12 and 0 < res.feasible < 12
    assert res.best_params["y"] > 0.5
    bad = [t for t in s.trials if t.user_attrs["reasons"]]
    assert bad and all(t.constraints[st.CONSTRAINT] > 0 for t in bad)


def test_judge_applies_one_rule():
    F = objective.Flight
    ok = [F(100, False, 1.0), F(101, False, 2.0), F(100, True, 0.5, overshoot=0.05)]
    assert objective.judge(ok) == (1.5, True, [])
    v, feas, why = objective.judge([F(100, False, 1.0, cuts=1), F(100, True, 0.5, overshoot=0.2)])
    assert (v, feas) == (1.0, False) and why == ["seed 100: 1 cut(s) (the daemon's watchdog or the firmware's guard)", "step test: overshoot 20.0 % > 10 %"]
    v, feas, why = objective.judge([F(100, False, 1.0, saturation_pct=6.0), F(100, True, 0.5, overshoot=0.0)])
    assert not feas and "authority limit 6.0 % > 5 %" in why[0]
    v, feas, why = objective.judge([F(100, False, error="EvalError: boom"), F(100, True, overshoot=0.0)])
    assert (v, feas) == (objective.PENALTY_DEG, False) and "flight failed" in why[0]
    assert objective.overshoot([0.0, 0.0, 0.0], [0.2, 0.0, -0.03]) == pytest.approx(0.15)


def test_judge_delay_margin():
    F = objective.Flight
    nominal = [F(100, False, 1.0), F(101, False, 2.0)]
    # just under 1.5 x the same seed's nominal L2: feasible, and the margin flight is not in the objective
    assert objective.judge(nominal + [F(100, False, 1.49, margin=True)]) == (1.5, True, [])
    # saturation at twice the delay is not the rule's
    assert objective.judge(nominal + [F(100, False, 1.2, saturation_pct=40.0, margin=True)])[1]
    v, feas, why = objective.judge(nominal + [F(100, False, 1.51, margin=True)])
    assert (v, feas) == (1.5, False) and why == [
        "delay margin: attitude L2 1.510 deg > 1.5 x 1.000 deg (seed 100 at the nominal delay)"]
    v, feas, why = objective.judge(nominal + [F(100, False, 1.1, cuts=2, margin=True)])
    assert not feas and why == ["delay margin: 2 cut(s) (the daemon's watchdog or the firmware's guard)"]
    v, feas, why = objective.judge(nominal + [F(100, False, margin=True, lost="vehicle lost at t = 5.9 s")])
    assert (v, feas) == (1.5, False) and why == ["delay margin: vehicle lost at t = 5.9 s"]
    v, feas, why = objective.judge(nominal + [F(100, False, math.nan, margin=True)])
    assert not feas and "delay margin" in why[0]


def test_spaces_cover_the_registered_controllers():
    from dnacd.control import CONTROLLER_NAMES

    from dnacd.control import controller_params

    for name in ("mrac", "dmrac", "dnac", "dnac_aw", "dnac2"):
        assert name in CONTROLLER_NAMES and spaces.space_for(name, "pid_i", "python")
        # every dim is a key of the controller's table, and its default lies inside the bounds
        defaults = controller_params(name, {})
        for d in spaces.SPACES[name]:
            assert d.lo < getattr(defaults, d.name) < d.hi, (name, d.name)
    assert [d.name for d in spaces.space_for("none", "pid_i", "python")] == ["ki", "i_limit", "scale"]
    assert [d.name for d in spaces.space_for("none", "pid_i", "rosflight")] == ["ki", "scale"]  # no clamp there
    with pytest.raises(spaces.TuneError, match="nothing to tune"):
        spaces.space_name("none", "pid_strong")
    for dims in spaces.SPACES.values():
        for d in dims:
            assert d.lo < d.hi and (not d.log or d.lo > 0) and d.unit


def test_trials_whose_flights_all_fail_are_not_counted_and_stop_the_campaign():
    s = _study()
    with pytest.raises(st.CampaignError, match="3 trials in a row.*no such binary"):
        st.tune_label(s, (X, Y), 5, st.SyncExecutor(lambda v: (None, False, ["seed 100: no such binary"], {})))
    assert [t.state.name for t in s.trials] == ["FAIL"] * 3


def test_a_trial_flies_the_seeds_and_the_step_test_with_the_same_parameters():
    from dnacd.tools.eval import runner

    raw, _ = runner.scenario_table("exp1_circle", {})
    base, tuned = spaces.base_variant("dnac+pid_i", "python", "exp1_circle", None)
    assert not tuned
    v = spaces.flight_variant(base, spaces.space_for("dnac", "pid_i", "python"),
                              {"gamma_w": 30.0, "K": 5.0, "g_hat": 50.0, "lr": 1e-3}, "python", raw)
    specs = objective.trial_specs("exp1_circle", v, [100, 101], 30.0, "python")
    assert [(s.scenario, s.seed, s.duration_s) for s in specs] == [
        ("exp1_circle", 100, 30.0), ("exp1_circle", 101, 30.0), ("hover", 100, objective.STEP_DURATION_S),
        ("exp1_circle", 100, 30.0)]
    # the delay margin: seed 100 again, same parameters, the nominal delay (4 ms = 1 period) added to every answer
    margin = specs[-1]
    assert margin.variant.label.endswith(objective.MARGIN_SUFFIX) and margin.variant.params == v.params
    assert margin.faults == ("latency:0:1e9:delay_ms=4,direction=rx",) and specs[0].faults == ()
    assert len(objective.trial_specs("exp1_circle", v, [100, 101], 30.0, "python", margin=False)) == 3
    step = specs[2].variant
    assert step.params == v.params == {"gamma_w": 30.0, "K": 5.0, "g_hat": 50.0, "lr": 1e-3}
    assert step.scenario["autopilot"] == v.scenario["autopilot"]  # pid_i's integrator in the step test too
    assert step.scenario["initial"]["rpy_rad"] == [objective.STEP_RAD, 0.0, 0.0]
    assert "vehicle" not in step.scenario  # quad_companion: the hover scenario's own vehicle
    # another airframe's step test flies on that airframe, not on quad_companion's hover
    rstep = objective.trial_specs("exp1_circle_racer", v, [100], 30.0, "python")[1]
    assert rstep.scenario == "hover" and rstep.variant.scenario["vehicle"] == "quad_racer"
    assert runner.scenario_table("hover", rstep.variant.scenario)[0]["vehicle"] == "quad_racer"
    rf = objective.trial_specs("exp1_circle", v, [100], 30.0, "rosflight")
    assert len(rf) == 3 and rf[1].scenario == "hover" and rf[1].backend == "rosflight"  # the step test there too
    assert rf[1].variant.scenario["initial"]["rpy_rad"] == [objective.STEP_RAD, 0.0, 0.0]
    assert rf[2].faults == ("latency:0:1e9:delay_ms=2.5,direction=rx",)  # 1 period of 400 Hz
    # pid_i's dims land in the autopilot's keys (sim_link units) or the firmware's (x 2.828)
    pv = spaces.flight_variant(spaces.base_variant("pid_i", "python", "exp1_circle", None)[0],
                               spaces.space_for("none", "pid_i", "python"),
                               {"ki": 0.5, "i_limit": 0.1, "scale": 2.0}, "python", raw)
    ap = pv.scenario["autopilot"]
    assert (ap["roll_i"], ap["integrator_limit"]) == (0.5, 0.1) and ap["roll_p"] == pytest.approx(0.566 * 4)
    fw = spaces.pid_overrides({"ki": 0.5, "scale": 1.0}, "rosflight", raw)["autopilot"]["rosflight_params"]
    assert fw["PID_ROLL_ANG_I"] == pytest.approx(0.5 * 6.364 / 2.25, rel=1e-5) and fw["PID_ROLL_ANG_P"] == 1.6
