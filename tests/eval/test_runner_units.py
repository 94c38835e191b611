"""Runner pieces without processes: --set parsing, variants, generated files."""

import tomllib

import pytest

from dnacd.tools.eval import runner


def test_variants_and_sets():
    vs = runner.make_variants("none,dnac,tuned=dnac,pid_strong",
                              ["tuned:controller.dnac.gamma_w=30", "controller.authority=0.25",
                               "scenario.disturbance.0.outlet_speed_mps=10"])
    by = {v.label: v for v in vs}
    assert by["tuned"].controller == "dnac" and by["tuned"].params == {"gamma_w": 30}
    assert by["dnac"].params == {}
    assert by["none"].daemon == {"controller": {"authority": 0.25}}
    assert by["pid_strong"].controller == "none"
    assert by["pid_strong"].pid_scale == runner.PID_STRONG_SCALE
    raw, _ = runner.scenario_table("exp1_circle", {}, 2.0)
    base, _ = runner.scenario_table("exp1_circle", {})
    from sim_link.physics import load_vehicle
    ap = load_vehicle("quad_companion").autopilot
    assert raw["autopilot"]["roll_p"] == pytest.approx(4 * ap["roll_p"]) and raw["autopilot"]["pitch_d"] == pytest.approx(2 * ap["pitch_d"])
    assert "autopilot" not in base or "roll_p" not in base["autopilot"]
    assert by["none"].scenario == {"disturbance": {"0": {"outlet_speed_mps": 10}}}
    with pytest.raises(runner.EvalError, match="label 'x'"):
        runner.make_variants("dnac", ["x:controller.dnac.K=1"])
    with pytest.raises(runner.EvalError, match="expected"):
        runner.make_variants("dnac", ["novalue"])


def test_scenario_override_merges_and_validates():
    raw, traj = runner.scenario_table("exp1_circle", {"autopilot": {"roll_p": 3.0},
                                                      "disturbance": {"0": {"outlet_speed_mps": 10.0}}})
    assert raw["autopilot"]["roll_p"] == 3.0 and raw["disturbance"][0]["outlet_speed_mps"] == 10.0
    assert raw["disturbance"][1]["type"] == "bottle" and traj["period_s"] == 8.0
    back = tomllib.loads(runner.to_toml(raw))
    assert back == raw  # the generated scenario file is the merged table
    with pytest.raises(runner.EvalError, match="roll_q|unknown"):
        runner.scenario_table("exp1_circle", {"autopilot": {"roll_q": 3.0}})
    with pytest.raises(runner.EvalError, match="no such list item"):
        runner.scenario_table("exp1_circle", {"disturbance": {"9": {"mass_kg": 1.0}}})


def test_daemon_config_is_valid_for_the_daemon():
    from dnacd.config import load_config

    v = runner.make_variants("d=dnac", ["d:controller.dnac.gamma_w=30"])[0]
    spec = runner.RunSpec("exp1_circle", v, 3)
    text = runner.to_toml(runner.daemon_table(spec, "udpout:127.0.0.1:14560", "/tmp/x.sock"))
    import tempfile, os
    with tempfile.NamedTemporaryFile("w", suffix=".toml", delete=False) as f:
        f.write(text)
    try:
        cfg = load_config(f.name)
    finally:
        os.unlink(f.name)
    assert cfg.controller.name == "dnac" and cfg.controller.seed == 3 and cfg.controller.lockstep is True
    assert cfg.params_for() == {"gamma_w": 30, "trainer_timeout_s": runner.TRAINER_TIMEOUT_S}
    assert cfg.telemetry.mode == "off" and cfg.watchdog.hold_s == 0.0
    assert runner.RunSpec("exp1_circle", v, 3).key() == spec.key()
    assert runner.RunSpec("exp1_circle", v, 4).key() != spec.key()


def test_pid_i_is_built_in_for_both_backends():
    from sim_link.scenario import parse_scenario

    py = runner.make_variants("pid_i", backend="python")[0]
    assert (py.controller, py.base, py.pid_scale) == ("none", "pid_i", None)
    raw, _ = runner.scenario_table("exp1_circle", py.scenario, py.pid_scale)
    ap = raw["autopilot"]
    assert ap["roll_i"] == ap["pitch_i"] == runner.PID_I_GAIN and ap["integrator_limit"] == runner.PID_I_LIMIT
    assert parse_scenario(raw, "x").autopilot["integrator_limit"] == 0.12  # sim_link accepts what is flown
    rf = runner.make_variants("pid_i", backend="rosflight")[0]
    raw, _ = runner.scenario_table("exp1_circle", rf.scenario, rf.pid_scale)
    fw = raw["autopilot"]["rosflight_params"]
    ki = runner.PID_I_GAIN * 6.364 / 2.25  # the same physical gain in ROSflight's torque unit
    assert fw["PID_ROLL_ANG_I"] == pytest.approx(ki, rel=1e-6) and fw["PID_PITCH_ANG_I"] == fw["PID_ROLL_ANG_I"]
    assert "roll_i" not in raw["autopilot"]  # the firmware ignores sim_link's PID keys
    # pid_strong on the firmware scales the firmware's gains (the [autopilot] keys would be ignored there).
    st = runner.make_variants("pid_strong", backend="rosflight")[0]
    from sim_link.physics import load_vehicle
    fw0 = load_vehicle("quad_companion").rosflight
    assert st.pid_scale is None
    assert st.scenario["autopilot"]["rosflight_params"]["PID_ROLL_ANG_P"] == pytest.approx(fw0["PID_ROLL_ANG_P"] * 2.25)
    assert st.scenario["autopilot"]["rosflight_params"]["PID_PITCH_ANG_D"] == pytest.approx(fw0["PID_PITCH_ANG_D"] * 1.5)


def test_controller_on_a_base():
    vs = {v.label: v for v in runner.make_variants("dnac,dnac+pid_i,m=mrac+pid_strong,pid_i")}
    assert (vs["dnac"].base, vs["dnac"].scenario) == ("pid", {})
    assert vs["dnac+pid_i"].controller == "dnac" and vs["dnac+pid_i"].base == "pid_i"
    assert vs["dnac+pid_i"].scenario == vs["pid_i"].scenario != {}
    assert (vs["m"].controller, vs["m"].base, vs["m"].pid_scale) == ("mrac", "pid_strong", runner.PID_STRONG_SCALE)
    # tuned enters the run key only when set (older runs keep their keys); base never (a name:
    # its overrides are hashed), so pid_strong's runs made before bases existed stay valid.
    plain = runner.RunSpec("exp1_circle", runner.Variant("dnac", "dnac"), 0)
    assert runner.RunSpec("exp1_circle", runner.Variant("dnac", "dnac", base="pid_i"), 0).key() == plain.key()
    assert runner.RunSpec("exp1_circle", vs["dnac+pid_i"], 0).key() != plain.key()
    assert runner.RunSpec("exp1_circle", runner.Variant("dnac", "dnac", tuned={"sha256": "x"}), 0).key() != plain.key()
    with pytest.raises(runner.EvalError, match="base 'pid_x'"):
        runner.make_variants("dnac+pid_x")
    with pytest.raises(runner.EvalError, match="'dnacc' is not a controller"):
        runner.make_variants("dnacc+pid_i")


def _tuned_file(tmp_path, **over):
    from dnacd.tools.tune import tunedfile

    entry = {"controller": "dnac", "base": "pid_i", "backend": "python", "seeds": [100, 101],
             "scenario_name": "exp1_circle", "params": {"gamma_w": 31.5, "K": 12.0},
             "controller_params": {"gamma_w": 31.5, "K": 12.0},
             "scenario": {"autopilot": {"roll_i": 0.7, "pitch_i": 0.7, "integrator_limit": 0.2}}}
    entry.update(over)
    p = tunedfile.merge_write(tmp_path / "tuned.json", {"dnac+pid_i": entry})
    return tunedfile.load(p), entry


def test_the_tuned_file_is_what_eval_flies(tmp_path):
    tuned, entry = _tuned_file(tmp_path)
    vs = {v.label: v for v in runner.make_variants("dnac+pid_i,pid_i", tuned=tuned)}
    v = vs["dnac+pid_i"]
    assert v.tuned == {"label": "dnac+pid_i", "file": str(tmp_path / "tuned.json"), "sha256": tuned["sha256"]}
    assert vs["pid_i"].tuned is None  # not in the file: its defaults
    d = runner.daemon_table(runner.RunSpec("exp1_circle", v, 0), "udpout:127.0.0.1:1", "/tmp/x.sock")
    assert d["controller"]["dnac"] == {**entry["controller_params"], "trainer_timeout_s": runner.TRAINER_TIMEOUT_S}
    raw, _ = runner.scenario_table("exp1_circle", v.scenario, v.pid_scale)
    assert {k: raw["autopilot"][k] for k in ("roll_i", "pitch_i", "integrator_limit")} == entry["scenario"]["autopilot"]
    # --set still wins over the file
    v2 = runner.make_variants("dnac+pid_i", ["controller.dnac.K=3"], tuned=tuned)[0]
    assert v2.params["K"] == 3 and v2.params["gamma_w"] == 31.5
    with pytest.raises(runner.EvalError, match="backend 'python', here it is 'rosflight'"):
        runner.make_variants("dnac+pid_i", tuned=tuned, backend="rosflight")
    with pytest.raises(runner.EvalError, match="controller 'dnac', here it is 'mrac'"):
        runner.make_variants("dnac+pid_i=mrac+pid_i", tuned=tuned)


def test_eval_refuses_to_evaluate_on_tuning_seeds(tmp_path):
    from dnacd.tools.eval.cli import check_tuning_seeds
    from dnacd.tools.tune import objective
    from dnacd.tools.tune.cli import parse_seeds

    tuned, _ = _tuned_file(tmp_path, seeds=[3, 100])
    vs = runner.make_variants("dnac+pid_i,dnac", tuned=tuned)
    check_tuning_seeds(vs, tuned, [0, 1, 2])
    with pytest.raises(runner.EvalError, match=r"tuned on seeds \[3\]"):
        check_tuning_seeds(vs, tuned, list(range(5)))
    with pytest.raises(ValueError, match="4 overlap the evaluation seeds"):
        parse_seeds("100,4")
    assert parse_seeds("100,101") == [100, 101] and min(objective.DEFAULT_TUNING_SEEDS) >= objective.FIRST_TUNING_SEED


def test_ablations_and_untuned_labels_on_a_tuned_base(tmp_path):
    """dnac_outer+pid_i without an entry flies dnac+pid_i's tuned gains (an
    ablation at the full controller's gains); a controller on a tuned base but
    not tuned itself flies its defaults on the base's tuned gains; on the plain
    PID an untuned label stays at its defaults."""
    from dnacd.tools.tune import tunedfile

    _, entry = _tuned_file(tmp_path)
    base = {"controller": "none", "base": "pid_i", "backend": "python", "seeds": [100, 101],
            "controller_params": {}, "scenario": {"autopilot": {"roll_i": 0.4, "pitch_i": 0.4}}}
    p = tunedfile.merge_write(tmp_path / "tuned.json", {"pid_i": base})
    tuned = tunedfile.load(p)
    vs = {v.label: v for v in runner.make_variants(
        "dnac_outer+pid_i,dnac_feedback+pid_i,paper+pid_i=dnac+pid_i,mrac+pid_i,dnac_outer", tuned=tuned)}
    for lab in ("dnac_outer+pid_i", "dnac_feedback+pid_i"):
        assert vs[lab].params == entry["controller_params"], lab
        assert vs[lab].scenario["autopilot"]["roll_i"] == 0.7
        assert vs[lab].tuned["label"] == "dnac+pid_i"
    for lab in ("paper+pid_i", "mrac+pid_i"):
        assert vs[lab].params == {} and vs[lab].scenario["autopilot"]["roll_i"] == 0.4, lab
        assert vs[lab].tuned["label"] == "pid_i"
    assert vs["dnac_outer"].tuned is None and vs["dnac_outer"].params == {}
    from dnacd.tools.eval.cli import check_tuning_seeds
    check_tuning_seeds(list(vs.values()), tuned, [0, 1])
    with pytest.raises(runner.EvalError, match="tuned on seeds"):
        check_tuning_seeds(list(vs.values()), tuned, [100])


def test_link_model_in_the_spec_key_and_the_record():
    from sim_link.linkmodel import DEFAULT_SPEC

    v = runner.make_variants("dnac")[0]
    default = runner.build_specs("exp1_circle", [v], [0])[0]
    ideal = runner.build_specs("exp1_circle", [v], [0], link_model="ideal")[0]
    usb = runner.build_specs("exp1_circle", [v], [0], link_model="usb")[0]
    assert default.link_model_spec == DEFAULT_SPEC and ideal.link_model_spec == "ideal"
    assert len({default.key(), ideal.key(), usb.key()}) == 3
    # runs from before the link model flew the ideal link: the ideal key is the old algorithm's (no link field)
    import dataclasses
    import hashlib
    import json

    d = dataclasses.asdict(ideal)
    del d["link_model"], d["variant"]["base"], d["variant"]["pid_scale"], d["variant"]["tuned"], d["backend"]
    d["faults"] = list(ideal.faults)
    d["eval"] = [runner.EVAL_DAEMON_CONFIG, runner.TRAINER_TIMEOUT_S, runner.LOCKSTEP_TIMEOUT_MS]
    assert ideal.key() == hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()[:16]
    with pytest.raises(runner.EvalError, match="serial"):
        runner.build_specs("exp1_circle", [v], [0], link_model="serial:0")
    d = {"delay": {"ms_p50": 4.0, "ms_p99": 8.0, "periods_p50": 1.0, "periods_p99": 2.0}}
    assert runner.link_delay_fields(d) == {"link_delay_ms_p50": 4.0, "link_delay_ms_p99": 8.0,
                                           "link_delay_periods_p50": 1.0, "link_delay_periods_p99": 2.0}
    assert runner.link_delay_fields(None)["link_delay_ms_p50"] is None


def test_dnac2_ablations_fly_dnac2s_tuned_entry(tmp_path):
    """dnac2_feedback+pid_i and dnac2_outer+pid_i without entries of their own fly
    dnac2+pid_i's tuned gains (ABLATION_OF), FIXED keys still forced by their class."""
    from dnacd.control import controller_params
    from dnacd.tools.tune import tunedfile

    e = {"controller": "dnac2", "base": "pid_i", "backend": "python", "seeds": [100, 101],
         "controller_params": {"K": 10.7, "Lambda": 49.4, "g_hat": 135.0, "gamma_w": 1.33},
         "scenario": {"autopilot": {"roll_i": 0.7}}}
    tuned = tunedfile.load(tunedfile.merge_write(tmp_path / "tuned.json", {"dnac2+pid_i": e}))
    vs = {v.label: v for v in runner.make_variants("dnac2_feedback+pid_i,dnac2_outer+pid_i", tuned=tuned)}
    for lab, name in (("dnac2_feedback+pid_i", "dnac2_feedback"), ("dnac2_outer+pid_i", "dnac2_outer")):
        assert vs[lab].params == e["controller_params"] and vs[lab].tuned["label"] == "dnac2+pid_i", lab
        assert controller_params(name, vs[lab].params).train_inner is False
    assert controller_params("dnac2_feedback", vs["dnac2_feedback+pid_i"].params).adapt_outer is False


def test_a_run_that_flew_a_since_re_recorded_step_record_is_flown_again(tmp_path):
    """load_done keeps a finished run only if the link model's step-time record is
    the one it flew (its sha256 in the record); a record without the field (made
    before it existed) is kept."""
    import json

    from sim_link.linkmodel import record_sha256

    spec = runner.RunSpec("exp1_circle", runner.make_variants("none")[0], 0, duration_s=1.0)
    rdir = tmp_path / "run"
    rdir.mkdir()

    def done_with(link_model):
        rec = {"spec_key": spec.key(), "ok": True, "link_model": link_model}
        (rdir / "metrics.json").write_text(json.dumps(rec))
        return runner.load_done(rdir, spec)

    now = record_sha256(spec.link_model_spec)
    assert done_with({"record_sha256": now}) is not None
    assert done_with({"record_sha256": "0" * 16}) is None  # flew another recording
    assert done_with({"record": "companion_dev.json"}) is not None  # before the field existed
    assert done_with(None) is not None


def test_the_firmware_guard_trips_are_cuts_of_the_flight():
    # rosflight backend: sim_link's summary carries the firmware's OFFSET_STATUS account
    fw = {"fw_gated": "osc_guard", "fw_osc_trips": 1, "fw_applied_share": 0.02, "fw_steps_armed": 1000,
          "fw_steps_applied": 20, "fw_rejected_stale": 0, "fw_rejected_replay": 0}
    assert runner.flight_cuts({}, fw) == {runner.FW_GUARD_CUT: 1}
    assert runner.flight_cuts({"oscillation": 2}, fw) == {"oscillation": 2, runner.FW_GUARD_CUT: 1}
    assert runner.flight_cuts({}, {**fw, "fw_osc_trips": 0}) == {}
    assert runner.fw_offset_fields(fw)["applied_share"] == 0.02
    assert runner.fw_offset_fields(fw)["osc_trips"] == 1
    # the Python autopilot has no firmware account
    assert runner.flight_cuts({"saturation": 1}, {"ticks": 10}) == {"saturation": 1}
    assert runner.fw_offset_fields({"ticks": 10}) is None
    # what every consumer then sees: the tuner's judge and what-to-fly's clean rule
    from dnacd.tools.eval import whattofly
    from dnacd.tools.tune import objective

    rec = {"cuts": runner.flight_cuts({}, fw), "would_have_crashed": None}
    assert not whattofly.clean([rec], 0)
    f = objective.Flight(seed=100, step=False, l2_deg=1.0, cuts=sum(rec["cuts"].values()))
    assert objective.judge([f])[1] is False


def test_flight_daemon_cuts_takes_the_final_status_without_the_silent_link():
    # a cut after the last poll (a short lockstep flight ending between two polls) counts
    assert runner.flight_daemon_cuts({}, {"oscillation": 1}) == {"oscillation": 1}
    assert runner.flight_daemon_cuts({"oscillation": 1}, {"oscillation": 2, "tracking": 1}) == \
        {"oscillation": 2, "tracking": 1}
    # what the wall-clock rules add after the end (sim_link has stopped) does not
    assert runner.flight_daemon_cuts({}, {"attitude_stale": 1, "heartbeat_lost": 1}) == {}
    assert runner.flight_daemon_cuts({"attitude_stale": 2}, {"attitude_stale": 3}) == {"attitude_stale": 2}
    # no final status: the polled one
    assert runner.flight_daemon_cuts({"saturation": 1}, None) == {"saturation": 1}
