"""indi on the ROSflight firmware in the loop (real daemon, sim_link --autopilot
rosflight, rosflight_sil, lockstep): it flies the effectiveness in the firmware's
torque unit (runner.backend_params: 90, not sim_link's 254.6) and is not cut;
and the record of a flight the firmware's oscillation guard latched off
counts that trip as a cut (runner.flight_cuts)."""

from __future__ import annotations

import math

import pytest

from dnacd.tools.eval import runner
from tests.firmware.test_e2e_rosflight import firmware  # noqa: F401  (autouse: builds the SIL or skips)

pytestmark = [pytest.mark.e2e, pytest.mark.firmware, pytest.mark.slow]


def test_indi_flies_on_the_firmware_without_a_cut(tmp_path):
    v = runner.make_variants("indi", backend="rosflight")[0]
    assert v.params["g_hat"] == pytest.approx(90.0, abs=0.02)
    rec = runner.run_one(runner.RunSpec("exp1_circle", v, 0, 3.0, warmup_s=1.0, backend="rosflight"), tmp_path)
    assert rec["ok"] and rec["backend"] == "rosflight" and rec["params"] == {"g_hat": v.params["g_hat"]}
    assert rec["cuts"] == {} and rec["lockstep_timeouts"] == 0 and rec["watchdog_latched"] is None
    assert rec["offsets_accepted"] >= 0.95 * rec["ticks"]
    assert math.isfinite(rec["attitude_l2_deg"]) and rec["effort_rms"] > 0.0
    fw = rec["fw_offset"]  # the firmware applied the offsets: no guard trip, most steps
    assert fw["osc_trips"] == 0 and fw["applied_share"] > 0.5, fw


def test_a_flight_the_firmware_guard_latched_off_is_a_cut(tmp_path):
    """DNAC-outer's feedback gain at 500x its default drives the offset bang-bang
    (tests/firmware/test_e2e_fw_guard.py); the daemon's saturation rules are
    pushed out of the way, so the firmware's guard is what acts. The tuner and
    what to fly read ``cuts``: the trip must be there."""
    v = runner.make_variants("dnac_outer", ["controller.dnac_outer.K=5000", "watchdog.saturation_s=30",
                                      "watchdog.saturation_share=1.0", "watchdog.oscillation_swings=1000"],
                             backend="rosflight")[0]
    rec = runner.run_one(runner.RunSpec("exp1_circle", v, 0, 1.5, warmup_s=0.5, backend="rosflight"), tmp_path)
    assert rec["fw_offset"]["osc_trips"] == 1 and rec["fw_offset"]["gated"] == "osc_guard", rec["fw_offset"]
    assert rec["cuts"].get(runner.FW_GUARD_CUT) == 1, rec["cuts"]
    assert rec["fw_offset"]["applied_share"] < 0.9
