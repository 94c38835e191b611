"""End to end, the watchdog rules about the daemon's own output and timing,
which no sim_link fault scripts: saturation, tracking error, divergence, overrun. Each
runs the real daemon against the real sim_link (exp1_circle, lockstep) with
that rule's threshold made tight, and checks on the vehicle's rx log that the
cut's zero offset arrived within one control period and that the authority
ramps back after (the causes clear when the cut removes the offset or when
the next samples are back under the threshold)."""

from pathlib import Path

import pytest

from tests.daemon.dproc import DaemonProc, base_config, read_rx, write_config
from tests.helpers.simproc import SimProc
from tests.reliability.rig import check_cut_reached, check_ramps, is_zero

pytestmark = pytest.mark.e2e
HOLD_S, RAMP_S = 0.2, 0.3


def _fly(tmp: Path, authority: float, watchdog: dict, faults=()) -> tuple[dict, list]:
    rx = tmp / "rx.csv"
    wd = {"hold_s": HOLD_S, "ramp_s": RAMP_S, "harm_hold_s": HOLD_S, "harm_ramp_s": RAMP_S,
          "attitude_timeout_ms": 1000.0, "step_budget_us": 1e6,
          "saturation_s": 600.0}
    wd.update(watchdog)
    with SimProc("exp1_circle", lockstep=True, duration=4.0, rx_log=str(rx), faults=faults,
                 extra=["--lockstep-timeout-ms", "20"]) as sim:
        # dnac_outer: adapts at once (no trainer process to start) and drives into a small limit.
        cfg = base_config(tmp, sim.endpoint.replace("udpin", "udpout"), "dnac_outer",
                          controller={"authority": authority}, watchdog=wd)
        with DaemonProc(write_config(tmp / "cfg.toml", cfg), tmp / "dnacd.sock") as d:
            sim.wait(120)
            status = d.status()
            assert d.stop() == 0
    return status, read_rx(rx)


@pytest.mark.parametrize("reason, authority, watchdog, faults", [
    # exp1's bias drives dnac_outer into a small limit.
    ("saturation", 0.004, {"saturation_s": 0.1}, []),
    # The FCU reports roll 0.4 rad (in range, so not bad input) for 0.4 s: ~23 deg off the target
    # (over the 10 deg limit set here, inside the 30 deg divergence envelope, which is faster).
    ("tracking_error", 0.2, {"tracking_error_deg": 10.0, "tracking_error_s": 0.1},
     ["bad_value:2.0:2.4:message=ATTITUDE,field=roll,value=0.4"]),
    # Roll 0.8 rad reported for 0.4 s: ~46 deg off, beyond the divergence envelope (30 deg): cut
    # after divergence_s (20 ms), long before the tracking rule's 0.5 s.
    ("divergence", 0.2, {}, ["bad_value:2.0:2.4:message=ATTITUDE,field=roll,value=0.8"]),
])
def test_output_rule_cuts_reach_the_vehicle_and_ramp_back(tmp_path, reason, authority, watchdog, faults):
    status, rows = _fly(tmp_path, authority, watchdog, faults)
    cuts = [c for c in status["watchdog"]["history"] if c["reason"] == reason]
    assert cuts, status["watchdog"]
    for c in cuts[:3]:
        check_cut_reached(rows, c)
    assert all(max(abs(float(r["control0"])), abs(float(r["control1"]))) <= authority * (1 + 1e-6) for r in rows)
    t_cut = cuts[0]["t_fcu_us"]
    assert [r for r in rows if int(r["time_usec"]) > t_cut and not is_zero(r)], "never re-engaged"
    assert check_ramps(rows, limit=authority, ramp_s=RAMP_S) >= 2  # the start and at least one re-engagement


def test_overrun_keeps_the_augmentation_off(tmp_path):
    """Every step over a 10 us budget: the overrun rule holds the augmentation
    off from the start (the daemon's own step time cannot be scripted from the
    vehicle, so this shows the rule's effect, not a mid-flight transition; the
    transition is unit-tested in test_watchdog.py)."""
    status, rows = _fly(tmp_path, 0.2, {"step_budget_us": 10.0, "overrun_window": 20, "overrun_limit": 5})
    assert "overrun" in status["watchdog"]["active"] and status["loop"]["overruns"] > 100
    assert status["loop"]["steps"] > 500  # it kept answering the stream
    assert not [r for r in rows if not is_zero(r)], "a non-zero offset went out while overrunning"
