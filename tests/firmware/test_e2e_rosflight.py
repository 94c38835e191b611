"""Issue 12 acceptance, end to end: the real daemon (``python -m dnacd run``,
dialect rosflight, component 250, 400 Hz), the real sim_link
(``--autopilot rosflight``) and the real ``rosflight_sil`` it starts, three
processes over UDP sockets, flying exp1_circle (fan + hanging bottle).

What the FIRMWARE did is read from its own counters and outputs: sim_link's
truth CSV (``offset_applied_*`` = the offset the firmware's last control step
added to its PID output, ``offsets_received`` = its ``accepted`` counter,
``fw_timed_out``) and SIM_LINK SUMMARY (``fw_*``); what reached it from the
relay (sim_link's --rx-log, one row per TORQUE_OFFSET relayed to the SIL);
the daemon's side from its status (watchdog history, ``link.fcu_offsets``:
the firmware's OFFSET_STATUS).

Timing facts the asserts use (docs/sim_link.md "rosflight backend"): one
control step per IMU sample, every 2500 us of FCU time; an offset answering
the sample of step t_k is relayed after that step and applied by step
t_k + 2500 us (as on the board: received during one loop, applied at the
next). Every flight is lockstep, so FCU time (not wall time) orders
everything and the asserts hold on a loaded machine.

Skips (with locate.py's reason) only when no ROSflight source is present; in
CI the source is present and build.sh has run, so these never skip there.
"""

from __future__ import annotations

import sys
import time

import numpy as np
import pytest

from sim_link.rosflight import locate
from sim_link.truth import read_truth
from tests.reliability.rig import (F32_EPS, Row, check_cut_reached, check_limit, check_ramps, cuts_before,
                                   cuts_of, is_zero, row_config, saturates)

pytestmark = [pytest.mark.e2e, pytest.mark.firmware, pytest.mark.slow]

PERIOD_US = 2500      # the firmware's control period (400 Hz IMU) [us, FCU]
LIMIT = 0.02          # the daemon's authority (the matrix's: dnac_outer reaches it on exp1)
HOLD_S, RAMP_S = 0.2, 0.3  # watchdog hold / ramp [s, FCU]
OFFSET_TIMEOUT_US = 100_000  # the firmware's OFFSET_TIMEOUT default (100 ms) [us, FCU]
RELEASE_S = 3.5475    # FCU time of the jig's release (deterministic; the asserts use the summary's)
FLIGHT_S = 2.0        # sim time flown after the release [s]
FAULT_AT, FAULT_END = 1.0, 1.5  # [s, sim after release] the matrix rows' fault window
# Lockstep waits [ms wall]: long where nothing should time out (the run then
# never depends on the machine's load), short where the companion is meant
# to be silent (each silent tick costs one wait).
LONG_WAIT_MS, SHORT_WAIT_MS = 10_000.0, 5.0


@pytest.fixture(scope="module", autouse=True)
def firmware():
    if locate.sil_binary() is None:
        if locate.state().get("status") == "skipped":
            pytest.skip(locate.reason())
        result = locate.build()
        assert result.returncode == 0, result.stdout + result.stderr
        if "ROSFLIGHT skipped" in result.stdout:
            pytest.skip(locate.reason())
    assert locate.sil_binary() is not None, locate.reason()


def rf_config(tmp, *, watchdog: dict | None = None, **sections) -> dict:
    """The daemon's config for the firmware: the matrix's (dnac_outer, authority
    0.02) on the rosflight link at 400 Hz, lockstep training, and the
    evaluation harness's long liveness timeouts (dnacd eval, EVAL_DAEMON_CONFIG):
    a lockstep vehicle waits for the daemon, so the daemon's monotonic clocks
    measure the machine, not the link; a row about silence shortens them."""
    wd = {"hold_s": HOLD_S, "ramp_s": RAMP_S, "attitude_timeout_ms": 10_000.0, "heartbeat_timeout_s": 60.0}
    wd.update(watchdog or {})
    cfg = row_config(tmp, "udpin:127.0.0.1:0", watchdog=wd,
                     link={"dialect": "rosflight", "target_component": 250},
                     streams={"attitude_hz": 400.0, "attitude_target_hz": 400.0,
                              "actuator_control_target_hz": 400.0}, **sections)
    cfg["controller"]["lockstep"] = True
    cfg["controller"]["authority"] = LIMIT
    return cfg


def fly(tmp, *, cfg=None, faults=(), actions=(), duration_s=FLIGHT_S, wait_ms=LONG_WAIT_MS):
    cfg = cfg or rf_config(tmp)
    t0 = time.monotonic()
    res = Row(tmp, config=cfg, duration_s=duration_s, faults=faults, actions=actions, autopilot="rosflight",
              truth=True, lockstep_timeout_ms=wait_ms).run()
    res.truth = read_truth(res.truth_path)
    print(f"{tmp.name}: {time.monotonic() - t0:.1f} s wall, speed_x {res.summary['speed_x']}", file=sys.stderr)
    return res


def at_fcu(sim_s: float) -> float:
    """The FCU time [s] of sim time sim_s (for Row actions, which wait on the daemon's FCU clock)."""
    return RELEASE_S + sim_s


def applied(d) -> np.ndarray:
    return np.maximum(np.abs(d["offset_applied_roll"]), np.abs(d["offset_applied_pitch"]))


def row_at(d, fcu_us: int) -> int:
    """Index of the truth row of the control step at FCU time fcu_us."""
    (i,) = np.nonzero(d["fcu_time_usec"] == fcu_us)
    assert len(i) == 1, fcu_us
    return int(i[0])


def late_answers(res) -> int:
    """TORQUE_OFFSETs relayed to the firmware at least OFFSET_AGE_MS - one period
    after their sample (the firmware's check is against its last control step)."""
    return sum(1 for r in res.rows if r["fcu_time_usec"] - r["time_usec"] >= 60_000 - PERIOD_US)


def check_fw_limit(d, limit: float = LIMIT) -> None:
    """The firmware never added more than the daemon's authority."""
    a = applied(d)
    assert np.all(np.isfinite(a)) and a.max() <= limit * (1 + F32_EPS), a.max()


def check_applied_as_sent(res, skip=None) -> int:
    """Every offset the firmware accepted as the answer of its step t (rx log)
    is what its step t + one period added (truth). skip: a (from, to) sim-time
    window left out (a fault there delays, duplicates or reorders frames, so a
    later frame can land in the same period). Returns how many non-zero
    offsets were checked."""
    d = res.truth
    idx = {int(t): i for i, t in enumerate(d["fcu_time_usec"])}
    n = 0
    for r in res.rows:
        if skip and skip[0] <= r["sim_t_s"] < skip[1]:
            continue
        if not r["accepted"] or r["time_usec"] != r["fcu_time_usec"]:
            continue  # rejected, or not relayed in the step it answers
        i = idx.get(int(r["time_usec"]) + PERIOD_US)
        if i is None:
            continue  # the flight ended
        got = (d["offset_applied_roll"][i], d["offset_applied_pitch"][i])
        sent = (np.float32(r["control0"]), np.float32(r["control1"]))
        assert got == sent, (r, got)
        n += not is_zero(r)
    return n


def common(res, *, recovered_after: float | None = None, sent_at_limit: bool = True) -> None:
    """What every flight shows: the daemon lived and exited cleanly, the vehicle
    armed with no failsafe, the controller reached its limit and the firmware
    never applied more; offsets grew from zero whenever they resumed.
    sent_at_limit=False: a flight cut before the watchdog's ramp ended, whose
    sent offsets never reach the limit (the caller shows the limit was reached
    another way)."""
    assert res.daemon_alive and res.daemon_rc == 0, res.daemon_log[-3000:]
    assert "Traceback" not in res.daemon_log, res.daemon_log[-3000:]
    s = res.summary
    assert s["fw_armed"] and not s["fw_failsafe"] and s["fw_error_codes"] == 0, s
    # The firmware rejects as stale only answers relayed later than OFFSET_AGE_MS after their
    # sample (sim_link drops the answers to the jig's samples; a companion stalled longer
    # than a row's short lockstep wait on a loaded box answers late), and otherwise only
    # replays: the copies of a cut's zero offset (the watchdog sends zero_offsets of them)
    # and frames a fault duplicated or reordered.
    assert s["fw_rejected_stale"] <= late_answers(res), (s, late_answers(res))
    assert s["fw_rejected"] == s["fw_rejected_stale"] + s["fw_rejected_replay"], s
    assert s["fw_clamped"] == 0 and s["fw_osc_trips"] == 0, s
    check_limit(res.rows, LIMIT)
    check_fw_limit(res.truth)
    if sent_at_limit:
        assert saturates(res.rows, LIMIT), "the controller never reached the limit (vacuous limit check)"
    # (in the order the daemon sent them: a delayed or reordered frame is relayed late)
    rows = sorted(res.rows, key=lambda r: r["time_usec"])
    assert check_ramps(rows, LIMIT, RAMP_S, period_us=PERIOD_US, hold_us=OFFSET_TIMEOUT_US) >= 1
    assert res.status["link"]["dialect"] == "rosflight", res.status["link"]
    if recovered_after is not None:
        d = res.truth
        late = (d["t_s"] >= recovered_after) & (applied(d) > 0)
        assert late.sum() > 25, f"the firmware applied no offsets after {recovered_after} s (sim)"


# -- 1. a short exp1 flight: the firmware's counters show the offsets applied ----------------

def test_flight_offsets_applied_by_firmware(tmp_path):
    res = fly(tmp_path)
    common(res)
    s, st, d = res.summary, res.status, res.truth
    # The daemon engaged and stayed engaged: no cut in the whole flight.
    assert st["watchdog"]["state"] == "engaged" and not st["watchdog"]["history"], st["watchdog"]
    assert s["lockstep_timeouts"] == 0, s  # every tick was answered
    # The firmware's own counters: every offset relayed to it accepted, none
    # timed out; its OFFSET_STATUS (10 Hz) reached the daemon's status.
    assert s["fw_accepted"] + s["fw_rejected"] == s["offsets_forwarded"] and s["fw_timed_out"] == 0, s
    # ... and applied them in (nearly) every armed control step of the flight
    assert s["fw_applied_share"] > 0.95, s
    after = d["t_s"] >= HOLD_S + RAMP_S
    assert s["fw_accepted"] >= s["ticks"] - 1, s  # one per tick after the release
    fo = st["link"]["fcu_offsets"]
    # (its OFFSET_STATUS, 10 Hz: late answers only, if any; no replay in this flight)
    assert fo["rejected"] == fo["rejected_stale"] <= s["fw_rejected"] and fo["timed_out"] == 0, fo
    assert fo["active"] is True and fo["gated"] == 0 and fo["param_errors"] == 0, fo
    assert 0.95 * s["fw_accepted"] <= fo["accepted"] <= s["fw_accepted"], (fo, s["fw_accepted"])
    # It applied them: non-zero offsets in its control output after the ramp,
    # each exactly the daemon's answer to the previous step.
    assert (applied(d)[after] > 0).mean() > 0.95
    assert check_applied_as_sent(res) > 0.9 * after.sum()
    assert np.all(d["fw_timed_out"] == 0)


# -- 2. a cut reaches the firmware within one control period -----------------------------------

def _ctl(row, cmd: str, **kw) -> None:
    """A control-socket command, as ``dnacd cut`` / ``dnacd resume`` send it (the
    CLI's own process start-up would take seconds of FCU time at lockstep speed
    on a loaded box); the daemon's FCU time right after is kept in row.mid."""
    r = row.daemon.cmd_(cmd, **kw)
    assert r["ok"], r
    row.mid[cmd] = row.status()["vehicle"]["t_fcu_us"]


def test_watchdog_cut_reaches_firmware_in_one_period(tmp_path):
    """The daemon's own rule, evaluated on the sample it answers: offsets at
    the limit for longer than saturation_s (FCU clock) cut. The cut is detected
    on the ATTITUDE of step t, its zero answers that sample and the firmware's
    step t + 2500 us applies zero: exactly one control period."""
    res = fly(tmp_path, cfg=rf_config(tmp_path, watchdog={"saturation_s": 0.1}))
    # The saturation cut can fire while the watchdog still ramps the sent
    # offsets up (the controller's own output is at the limit, which is what
    # the rule watches), so the sent offsets need not reach it; the cut below
    # is the evidence that the limit was reached.
    common(res, sent_at_limit=False)
    d = res.truth
    cuts = [c for c in cuts_of(res.status, "saturation") if c["t_fcu_us"] < res.summary["fcu_epoch_us"]
            + FLIGHT_S * 1e6]
    assert cuts, res.status["watchdog"]
    for c in cuts:
        t = int(c["t_fcu_us"])
        assert check_cut_reached(res.rows, c, PERIOD_US) == 0  # relayed in the step it answers
        i = row_at(d, t + PERIOD_US)
        assert applied(d)[i] == 0.0 and applied(d)[i - 1] > 0.0, (t, d["offset_applied_roll"][i - 1:i + 1])


def test_operator_cut_reaches_firmware(tmp_path):
    """An operator cut over the control socket, then resume. The command
    arrives at any moment of the lockstep tick: the zero is stamped with the
    newest ATTITUDE the daemon has (status history t), is relayed at the
    vehicle's tick t or t + 2500 us, and the firmware's next control step
    applies it. Then zeros until the resume, and a ramp after its hold."""
    cut_at, resume_at = 0.8, 1.0
    res = fly(tmp_path, duration_s=2.5, actions=[(at_fcu(cut_at), lambda row: _ctl(row, "cut", reason="e2e")),
                                                 (at_fcu(resume_at), lambda row: _ctl(row, "resume"))])
    t_resume = res.mid["resume"]  # FCU [us], at or after the resume
    common(res, recovered_after=(t_resume - res.summary["fcu_epoch_us"]) / 1e6 + HOLD_S + RAMP_S)
    (c,) = cuts_of(res.status, "operator")
    t = int(c["t_fcu_us"])
    assert t <= res.mid["cut"] < t_resume
    assert check_cut_reached(res.rows, c, PERIOD_US) <= PERIOD_US
    relay = next(int(r["fcu_time_usec"]) for r in res.rows if is_zero(r) and int(r["time_usec"]) == t)
    d = res.truth
    fcu = d["fcu_time_usec"]
    assert applied(d)[row_at(d, relay + PERIOD_US)] == 0.0
    assert applied(d)[row_at(d, t)] > 0.0  # (it was flying offsets)
    # Nothing but zeros at the firmware from then until the resume.
    quiet = (fcu >= relay + PERIOD_US) & (fcu <= t_resume - 2 * PERIOD_US)
    assert quiet.sum() > 10 and np.all(applied(d)[quiet] == 0.0)
    assert res.status["watchdog"]["state"] == "engaged", res.status["watchdog"]


# -- 3. dnacd killed: the firmware's own timeout zeroes the offset ----------------------------

def test_daemon_killed_firmware_times_out(tmp_path):
    kill_at = 0.8

    def kill(row):
        row.mid["before"] = row.status()
        row.daemon.proc.kill()  # SIGKILL: no goodbye zero
        row.daemon.proc.wait()

    res = fly(tmp_path, actions=[(at_fcu(kill_at), kill)], duration_s=1.3, wait_ms=SHORT_WAIT_MS)
    assert not res.daemon_alive and res.daemon_rc == -9, res.daemon_rc
    assert res.mid["before"]["watchdog"]["state"] == "engaged", res.mid["before"]["watchdog"]
    s, d = res.summary, res.truth
    assert s["fw_timed_out"] == 1 and s["lockstep_timeouts"] > 100, s
    # The last offset the firmware accepted: in the tick of step k0 (its
    # counter's last change), at FCU t0; the steps after k0 apply it.
    acc = d["offsets_received"]
    k0 = int(np.nonzero(acc == acc[-1])[0][0])
    t0 = int(d["fcu_time_usec"][k0])
    assert d["t_s"][k0] >= kill_at, "the firmware's counter stopped before the kill"
    last = (d["offset_applied_roll"][k0 + 1], d["offset_applied_pitch"][k0 + 1])
    assert max(map(abs, last)) > 0.0, "the held offset was zero already (vacuous timeout check)"
    # The offset expires OFFSET_TIMEOUT after the sample it answers: t0's own, or an
    # older one when the companion's last answer came late (a loaded box, short waits).
    (ans,) = [r for r in res.rows if r["accepted"]][-1:]
    assert int(ans["fcu_time_usec"]) == t0, (ans, t0)
    ts = int(ans["time_usec"])
    assert t0 - ts < OFFSET_AGE_US, (ts, t0)
    fcu = d["fcu_time_usec"]
    # Held while fresh (<= OFFSET_TIMEOUT since its sample), zero from the first step after.
    held = (fcu > t0) & (fcu - ts <= OFFSET_TIMEOUT_US)
    assert held.sum() == (ts + OFFSET_TIMEOUT_US - t0) // PERIOD_US
    assert np.all(d["offset_applied_roll"][held] == last[0]) and np.all(d["offset_applied_pitch"][held] == last[1])
    stale = fcu - ts > OFFSET_TIMEOUT_US
    assert stale.sum() > 100 and np.all(applied(d)[stale] == 0.0)
    # Its timed_out counter counts the one fresh -> stale transition, at that step.
    first_stale = int(np.nonzero(d["fw_timed_out"] == 1)[0][0])
    assert 0 < fcu[first_stale] - ts - OFFSET_TIMEOUT_US <= PERIOD_US, fcu[first_stale] - ts
    check_limit(res.rows, LIMIT)
    check_fw_limit(d)


# -- 4. a link drop and resume on the relay ------------------------------------------------------

def _engaged_until_the_end(res, drop_end_s: float) -> bool:
    """Re-engaged after the drop: no cut from 50 ms after it until the last
    20 ms of the flight, where the vehicle's streams stop (a status read
    more than attitude_timeout_ms of wall time after that, on a loaded box,
    rightly sees attitude_stale; seen here)."""
    epoch = res.summary["fcu_epoch_us"] / 1e6
    late = [c for c in cuts_before(res.status, epoch + res.summary["sim_s"] - 0.02)
            if c["t_fcu_us"] / 1e6 - epoch > drop_end_s + 0.05]
    return res.status["watchdog"]["state"] == "engaged" or not late


DROP_WATCHDOG = {"attitude_timeout_ms": 300.0}  # < the drop's wall length (200 silent ticks x 5 ms)


def test_link_drop_and_resume(tmp_path):
    start, end = FAULT_AT, FAULT_AT + 0.5
    res = fly(tmp_path, cfg=rf_config(tmp_path, watchdog=DROP_WATCHDOG), faults=[f"link_drop:{start}:{end}"],
              duration_s=end + HOLD_S + RAMP_S + 0.3, wait_ms=SHORT_WAIT_MS)
    common(res, recovered_after=end + HOLD_S + RAMP_S)
    s, d, st = res.summary, res.truth, res.status
    # The daemon saw the silence, cut, and re-engaged after it.
    assert cuts_of(st, "attitude_stale"), st["watchdog"]
    assert _engaged_until_the_end(res, end), st["watchdog"]
    # The firmware: its offset timed out once, 100 ms into the drop, zero for the rest of it ...
    assert s["fw_timed_out"] == 1 and s["tx_lost_silent"] > 0 and s["rx_lost_silent"] >= 0, s
    t = d["t_s"]
    assert np.all(applied(d)[(t > start + OFFSET_TIMEOUT_US / 1e6 + PERIOD_US / 1e6) & (t < end)] == 0.0)
    assert applied(d)[(t > start - 0.05) & (t < start)].max() > 0.0  # (it was flying offsets)
    # ... and accepted offsets again after: zeros while the daemon held, then the ramp.
    acc = d["offsets_received"]
    assert acc[t >= end + 0.05].min() > acc[t < end].max()
    assert np.all(applied(d)[(t >= end) & (t < end + HOLD_S - 0.02)] == 0.0)
    assert not [r for r in res.rows if start + 0.01 <= r["sim_t_s"] < end]  # silence on the relay


# -- 5. the fault matrix's rows that the relay applies ---------------------------------------------
# (sim_link refuses stream_stop, bad_value, reboot and disarm on this backend:
# they act on messages sim_link encodes itself, and here the firmware does.)

def _window(res, nonzero=True):
    return [r for r in res.rows if FAULT_AT <= r["sim_t_s"] < FAULT_END and (not nonzero or not is_zero(r))]


def _no_cut(res):
    assert not cuts_before(res.status, (res.summary["fcu_epoch_us"] + FAULT_END * 1e6 + 0.3e6) / 1e6), \
        res.status["watchdog"]


OFFSET_AGE_US = 60_000  # the firmware's OFFSET_AGE_MS default: older answers are stale [us, FCU]


def _no_timeout_unless_late(res) -> bool:
    """The fault itself never times the firmware's offset out. A timeout is
    accepted only where the daemon's answers reached the firmware later than
    OFFSET_AGE_MS after their sample in the 100 ms before it (the companion
    stalled longer than the row's short lockstep wait on a loaded box, seen
    here): the firmware rightly rejects those as stale, and its hold runs out."""
    d = res.truth
    fcu = d["fcu_time_usec"]
    late = np.array(sorted(r["fcu_time_usec"] for r in res.rows if r["time_usec"] >= res.summary["fcu_epoch_us"]
                           and r["fcu_time_usec"] - r["time_usec"] > OFFSET_AGE_US))
    for i in np.nonzero(np.diff(d["fw_timed_out"]) > 0)[0] + 1:
        if not ((late > fcu[i] - OFFSET_TIMEOUT_US) & (late <= fcu[i] + PERIOD_US * 40)).any():
            return False
    return True


MATRIX = {
    # fault, lockstep wait, extra check
    "packet_loss_30pct": f"packet_loss:{FAULT_AT}:{FAULT_END}:pct=30,direction=both",
    "reorder_30pct": f"reorder:{FAULT_AT}:{FAULT_END}:pct=30",
    "duplicate_30pct": f"duplicate:{FAULT_AT}:{FAULT_END}:pct=30",  # (its default: the vehicle's streams)
    "corrupt_20pct": f"corrupt:{FAULT_AT}:{FAULT_END}:pct=20,nbytes=3,direction=both",
    "latency_5ms": f"latency:{FAULT_AT}:{FAULT_END}:delay_ms=5,direction=both",
    "link_drop_0.3s": f"link_drop:{FAULT_AT}:{FAULT_AT + 0.3}",
}


@pytest.mark.parametrize("name", list(MATRIX))
def test_fault_matrix_row(tmp_path, name):
    fault = MATRIX[name]
    drop = name.startswith("link_drop")
    end = FAULT_AT + 0.3 if drop else FAULT_END
    cfg = rf_config(tmp_path, watchdog=DROP_WATCHDOG if drop else None)
    res = fly(tmp_path, cfg=cfg, faults=[fault], duration_s=end + HOLD_S + RAMP_S + 0.2,
              wait_ms=SHORT_WAIT_MS)
    common(res, recovered_after=end + (HOLD_S + RAMP_S if drop else 0.0))
    s, st, d = res.summary, res.status, res.truth
    before = [r for r in res.rows if r["sim_t_s"] < FAULT_AT and not is_zero(r)]
    assert len(before) > 50, "no offsets before the fault"
    link = st["link"]
    ticks = (FAULT_END - FAULT_AT) * 1e6 / PERIOD_US
    if name.startswith("packet_loss"):
        assert link["seq_gaps"] > 50 and link["messages"]["CONTROL_REPORT"]["drops"] > 20, link
        # A sample is answered when its ATTITUDE_QUATERNION and CONTROL_REPORT
        # both arrive (0.7^2) and the answer does (x 0.7): ~1/3 of the ticks,
        # never 40 in a row lost, so the firmware's offset never times out.
        assert len(_window(res)) > 0.2 * ticks, len(_window(res))
        assert _no_timeout_unless_late(res), s
        _no_cut(res)
    elif name.startswith("reorder"):
        assert link["seq_gaps"] > 20, link
        assert _no_timeout_unless_late(res), s
        _no_cut(res)
    elif name.startswith("duplicate"):
        # One answer per sample: a duplicated sample is never answered twice ...
        times = [int(r["time_usec"]) for r in res.rows if not is_zero(r)]
        assert len(times) == len(set(times))
        assert st["link"]["seq_gaps"] > 20 and _no_timeout_unless_late(res), (st["link"], s)
        _no_cut(res)
    elif name.startswith("corrupt"):
        assert link["crc_errors"] + link["bad_frames"] > 50, link
        assert _no_timeout_unless_late(res), s
        _no_cut(res)
    elif name.startswith("latency"):
        # 5 ms each way: every answer reaches the firmware late, and it still
        # applies each of them (a late offset is still fresh: 10 ms << 100 ms).
        late = [r for r in res.rows if FAULT_AT + 0.02 <= r["sim_t_s"] < FAULT_END]
        assert late and all(r["fcu_time_usec"] - r["time_usec"] >= 10_000 for r in late if not is_zero(r))
        assert _no_timeout_unless_late(res), s
        _no_cut(res)
    else:  # link drop: cut, the firmware's timeout, then a ramped recovery after the hold
        assert cuts_of(st, "attitude_stale") and _engaged_until_the_end(res, end), st["watchdog"]
        assert s["fw_timed_out"] == 1, s
        t = d["t_s"]
        assert np.all(applied(d)[(t > FAULT_AT + 0.11) & (t < end)] == 0.0)
    # Whatever the fault: the firmware applied only what it accepted, within the limit (common),
    # and the offsets it accepted outside the fault window are exactly what its next step applied.
    assert check_applied_as_sent(res, skip=(FAULT_AT, end + 0.05)) > 100
