"""End to end, one test per watchdog rule that sim_link can script.

One real-time run of the real daemon (dnac, process trainer) against the real
sim_link with a fault timeline; each test checks its window: the cut's reason
code, the first zero offset sent within one control period (and one GIL switch
interval) of the detection (daemon side, wall clock) and answering the very sample
of the detection (vehicle side, FCU clock, exact), exactly
``zero_offsets`` zeros and then nothing, and after the fault clears the
authority ramping back from zero (|offset| <= authority x ramp fraction)."""

import itertools
import sys

import pytest

from dnacd.link.ports import free_port
from tests.daemon.dproc import DaemonProc, base_config, read_rx, write_config
from tests.helpers.simproc import SimProc

pytestmark = pytest.mark.e2e

PERIOD_S = 0.004
AUTH = 0.2
HOLD_S, RAMP_S = 0.3, 0.3
# (reason, sim_link --fault, window start [sim s], latest detection [sim s])
RULES = [
    ("attitude_stale", "packet_loss:1.5:2.0:pct=100,direction=tx", 1.5, 2.0),
    ("target_stale", "stream_stop:3.0:3.3:message=ATTITUDE_TARGET", 3.0, 3.3),
    ("torque_stale", "stream_stop:4.5:4.8:message=ACTUATOR_CONTROL_TARGET", 4.5, 4.8),
    ("disarmed", "disarm:6.0:6.5", 6.0, 7.1),
    ("bad_input", "bad_value:8.0:8.1:message=ATTITUDE,field=roll,value=nan", 8.0, 8.1),
    ("bad_input", "bad_value:9.5:9.6:message=ATTITUDE,field=roll,value=7.0", 9.5, 9.6),
    ("fcu_reboot", "reboot:11.0:11.02", 11.0, 11.2),
    ("heartbeat_lost", "stream_stop:12.5:14.5:message=HEARTBEAT", 12.5, 14.6),
]
DURATION_S = 16.5
REBOOT_AT_S = 11.0




@pytest.fixture(scope="module")
def run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("wd")
    port = free_port(udp=True)
    cfg = base_config(tmp, f"udpout:127.0.0.1:{port}", "dnac", controller={"authority": AUTH},
                      watchdog={"hold_s": HOLD_S, "ramp_s": RAMP_S, "heartbeat_timeout_s": 1.5,
                                # generous on a shared 2-core test box; the rules are what is tested
                                "attitude_timeout_ms": 250.0, "step_budget_us": 20000.0})
    # The daemon first (its trainer worker imports torch), then the real-time vehicle.
    with DaemonProc(write_config(tmp / "wd.toml", cfg), tmp / "dnacd.sock", timeout=90) as d:
        rx_path = tmp / "rx.csv"
        with SimProc("exp1_circle", link=f"udpin:127.0.0.1:{port}", duration=DURATION_S, rx_log=str(rx_path),
                     faults=[f for _, f, _, _ in RULES]) as sim:
            summary = sim.wait(DURATION_S + 60)
        status = d.status()
        assert d.stop() == 0
        log = d.log()
    return {"summary": summary, "status": status, "rx": read_rx(rx_path), "log": log}


def with_sim_time(hist, reboot_at_s):
    """Each cut's FCU time as sim time [s]: after the FCU clock restarted
    (FCU time dropping in the chronological history) add the reboot time."""
    out, shift, last = [], 0.0, -1.0
    for c in hist:
        t = c["t_fcu_us"] / 1e6
        if t < last - 1.0:
            shift = reboot_at_s
        last = t
        out.append(dict(c, sim_s=t + shift))
    return out


@pytest.mark.parametrize("i", range(len(RULES)), ids=[f"{r[0]}-{r[1].split(':')[0]}" for r in RULES])
def test_watchdog_rule_end_to_end(run, i):
    reason, _, start, latest = RULES[i]
    rx = run["rx"]
    hist = with_sim_time(run["status"]["watchdog"]["history"], REBOOT_AT_S)
    cuts = [c for c in hist if start - 0.02 <= c["sim_s"] <= latest]
    assert cuts, f"no cut in [{start}, {latest}] s; history {hist}"
    c = cuts[0]
    assert c["reason"] == reason, (c, hist)
    # Daemon side (wall clock): the first zero offset left within one control period of the
    # detection, plus one GIL switch interval: between the two stamps another thread of the
    # daemon (the flight record's writer, the trainer's sender and receiver) may hold the interpreter that long
    # on a loaded box (CI once saw 4.6 ms at a 4 ms period). The exact check is the FCU-clock one below.
    assert c["zero_sent_unix_s"] - c["detected_unix_s"] < PERIOD_S + sys.getswitchinterval()
    # Vehicle side, on the FCU clock (robust to stalls of this shared test box): the
    # first zero answers the very sample at which the cut was detected (or, when no
    # sample arrives, the last one), so no later sample got a non-zero offset.
    shift = c["sim_s"] - c["t_fcu_us"] / 1e6  # this boot's epoch [sim s]

    def epoch(r):  # a row answering a sample of the same boot, near this window
        return abs(r["time_usec"] / 1e6 + shift - r["sim_t_s"]) < 1.0 and r["sim_t_s"] >= start - 0.5

    z = next((k for k, r in enumerate(rx) if r["time_usec"] == c["t_fcu_us"] and r["control0"] == 0.0
              and r["control1"] == 0.0 and epoch(r)), None)
    assert z is not None, f"vehicle never received the zero offset answering FCU {c['t_fcu_us']} us"
    early = [r for r in rx[:z] if epoch(r) and r["time_usec"] > c["t_fcu_us"]]
    assert not early, f"offsets answering samples after the detection arrived first: {early[:3]}"
    after = rx[z:]
    zeros = 0
    while zeros < len(after) and after[zeros]["control0"] == 0.0 and after[zeros]["control1"] == 0.0:
        zeros += 1
    assert zeros == 3, f"expected exactly 3 zero offsets then silence, got {zeros}"
    assert zeros < len(after), "augmentation never re-engaged"
    back = after[zeros]
    # Nothing between the zeros and the re-engagement, which waits for the hold time (FCU clock).
    assert back["time_usec"] - after[zeros - 1]["time_usec"] >= (HOLD_S - 0.01) * 1e6, (after[zeros - 1], back)
    # The ramp: |offset| <= authority * elapsed / ramp_s (+ one step), from near zero.
    t0 = back["time_usec"] - PERIOD_S * 1e6
    ramp = list(itertools.takewhile(lambda r: epoch(r) and 0 <= r["time_usec"] - t0 <= RAMP_S * 1e6,
                                    after[zeros:]))
    assert len(ramp) >= 0.5 * RAMP_S / PERIOD_S
    for r in ramp:
        bound = AUTH * min(1.0, (r["time_usec"] - t0 + PERIOD_S * 1e6) / (RAMP_S * 1e6)) + 1e-9
        assert abs(r["control0"]) <= bound and abs(r["control1"]) <= bound, (r, bound)
    assert max(abs(r["control0"]) + abs(r["control1"]) for r in ramp) > 0.0


def test_cuts_logged_and_sent_as_statustext(run):
    st = run["status"]
    n = sum(st["watchdog"]["cuts"].values())
    assert n >= len(RULES)
    assert st["statustexts_sent"] >= n
    for reason in {r[0] for r in RULES}:
        assert f"augmentation CUT: {reason}" in run["log"]
    assert st["vehicle"]["reboots"] == 1
    assert st["vehicle"]["invalid_attitude"] >= 1
    assert run["summary"]["offsets_accepted"] > 1000
