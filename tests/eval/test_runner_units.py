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
