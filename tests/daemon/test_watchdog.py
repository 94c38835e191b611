"""dnacd.core.watchdog: one test per rule on the pure state machine, plus hold and ramp."""

import dataclasses

import pytest

from dnacd.control.base import Health
from dnacd.core.watchdog import CUT, ENGAGED, RAMPING, REASONS, Watchdog, WatchdogParams

P = WatchdogParams(hold_s=0.1, ramp_s=0.2, harm_hold_s=0.1, harm_ramp_s=0.2, heartbeat_timeout_s=1.5, saturation_s=0.5,
                   tracking_error_deg=10.0, tracking_error_s=0.3, overrun_window=10, overrun_limit=3,
                   hang_timeout_s=2.0)
DT_US = 4000


class Feed:
    """Drives a Watchdog like the daemon does: 250 Hz samples, FCU and monotonic time."""

    def __init__(self, params=P):
        self.wd = Watchdog(params)
        self.t_us = 0
        self.now = 100.0
        self.edges = []

    def step(self, n=1, *, attitude=True, target=True, torque=True, heartbeat=True, armed=True,
             u=(0.0, 0.0), err=0.0, fault=False, latency_us=100.0):
        for _ in range(n):
            self.t_us += DT_US
            self.now += DT_US * 1e-6
            wd = self.wd
            if heartbeat:
                wd.heartbeat(self.now, armed)
            if target:
                wd.target(self.t_us)
            if torque:
                wd.torque(self.t_us)
            if attitude:
                wd.attitude(self.now, self.t_us)
                wd.tracking(self.t_us, err)
            e = wd.evaluate(self.now)
            if e:
                self.edges += e
            if attitude and wd.authority > 0:
                wd.output(self.t_us, u[0], u[1], 0.2, fault)
            else:
                wd.not_running()
            wd.latency(latency_us)
            e = wd.evaluate(self.now)
            if e:
                self.edges += e
        return self.wd

    def engage(self):
        self.step(100)
        assert self.wd.state == ENGAGED and self.wd.authority == 1.0
        self.edges.clear()


def test_starts_cut_then_holds_and_ramps():
    f = Feed()
    wd = f.wd
    assert wd.state == CUT and wd.authority == 0.0
    f.step(1)
    assert wd.state == CUT  # hold time not yet over
    f.step(25)  # 0.104 s > hold 0.1 s
    assert wd.state == RAMPING
    a = []
    for _ in range(50):
        f.step(1)
        a.append(wd.authority)
    assert all(x <= y for x, y in zip(a, a[1:])), "ramp must be monotonic"
    assert 0.0 < a[0] < 0.1 and a[-1] == 1.0 and wd.state == ENGAGED
    assert wd.cuts == {}


def expect_cut(f, reason):
    assert f.wd.state == CUT and f.wd.authority == 0.0
    assert f.wd.last_cut_reason == reason
    assert f.wd.cuts == {reason: 1}
    assert f.edges[0] == reason


def recovers(f, **kw):
    f.step(60, **kw)
    assert f.wd.state in (RAMPING, ENGAGED)
    f.step(60, **kw)
    assert f.wd.state == ENGAGED


def test_attitude_stale_on_the_fcu_clock_between_two_samples():
    """Samples lost for more than attitude_timeout_ms of FCU time cut at the
    sample after the hole, even though it arrived promptly (monotonic fresh):
    the vehicle's offset hold may have run out, so the offsets come back
    through hold and ramp. A hole of exactly the timeout, or the FCU clock
    going backwards (a reboot's own rule), is no such cut."""
    f = Feed()
    f.engage()
    f.t_us += 50_000 - DT_US  # the next sample comes exactly 50 ms of FCU time after the last
    f.step()
    assert f.wd.state == ENGAGED and not f.edges
    f.t_us += 50_001 - DT_US
    f.step()
    assert f.edges == ["attitude_stale"] and f.wd.state == CUT and f.wd.authority == 0.0
    f.step()  # the next sample clears it: the hold starts
    assert "attitude_stale" not in f.wd.active and f.wd.state == CUT
    recovers(f)
    assert f.wd.cuts == {"attitude_stale": 1}
    f.t_us -= 10_000_000
    f.step()
    assert "attitude_stale" not in f.wd.active


def test_attitude_stale_uses_monotonic_clock():
    f = Feed()
    f.engage()
    f.now += 0.049
    assert f.wd.evaluate(f.now) is None and f.wd.state == ENGAGED
    f.now += 0.002
    assert f.wd.evaluate(f.now) == ["attitude_stale"]
    expect_cut_state = f.wd
    assert expect_cut_state.state == CUT and f.wd.cuts == {"attitude_stale": 1}
    recovers(f)


def test_target_stale_on_fcu_clock():
    f = Feed()
    f.engage()
    f.step(12, target=False)  # 48 ms: still fresh
    assert f.wd.state == ENGAGED
    f.step(1, target=False)  # 52 ms > 50 ms
    expect_cut(f, "target_stale")
    recovers(f)


def test_torque_stale_on_fcu_clock():
    f = Feed()
    f.engage()
    f.step(13, torque=False)
    expect_cut(f, "torque_stale")
    recovers(f)


def test_heartbeat_lost():
    f = Feed()
    f.engage()
    f.step(370, heartbeat=False)  # 1.48 s
    assert f.wd.state == ENGAGED
    f.step(10, heartbeat=False)
    expect_cut(f, "heartbeat_lost")
    recovers(f)


def test_disarmed():
    f = Feed()
    f.engage()
    f.step(1, armed=False)
    expect_cut(f, "disarmed")
    f.step(100, armed=False)
    assert f.wd.state == CUT
    recovers(f)


def test_controller_fault_cuts_and_clears_at_next_valid_sample():
    f = Feed()
    f.engage()
    f.step(1, fault=True)
    expect_cut(f, "controller_fault")
    recovers(f)


def test_saturation_longer_than_limit():
    # The share rule off (a share cannot exceed 1): this is the continuous rule alone.
    f = Feed(dataclasses.replace(P, saturation_share=1.0))
    f.engage()
    f.step(120, u=(0.2, 0.0))  # 0.48 s at the limit
    assert f.wd.state == ENGAGED
    f.step(10, u=(0.0, -0.2))
    expect_cut(f, "saturation")
    recovers(f)


def test_saturation_timer_resets_below_limit():
    # The continuous rule alone (share off) is escaped by one step below the limit...
    f = Feed(dataclasses.replace(P, saturation_share=1.0))
    f.engage()
    for _ in range(5):
        f.step(100, u=(0.2, 0.0))
        f.step(1, u=(0.1, 0.0))
    assert f.wd.state == ENGAGED
    # ...which the share of a sliding window is not (issue 19: the hole an oscillation escaped by).
    f = Feed()
    f.engage()
    n = 0
    while f.wd.state == ENGAGED and n < 1000:
        f.step(1, u=(0.1, 0.0) if n % 101 == 100 else (0.2, 0.0))
        n += 1
    expect_cut(f, "saturation_share")
    assert 125 <= n <= 128  # > 0.5 s at the limit in the last 1 s: 126 steps of 4 ms, one below the limit


def test_tracking_error_longer_than_limit():
    f = Feed()
    f.engage()
    err = 0.2  # rad > 10 deg
    f.step(70, err=err)  # 0.28 s
    assert f.wd.state == ENGAGED
    f.step(10, err=err)
    expect_cut(f, "tracking_error")
    f.step(100, err=err)
    assert f.wd.state == CUT, "no re-engagement while the error persists"
    recovers(f)


def test_trainer_dead_and_hang():
    f = Feed()
    f.engage()
    f.wd.trainer(Health(trainer_alive=False, busy_s=0.0))
    f.step(1)
    expect_cut(f, "trainer_dead")
    f.wd.trainer(Health(trainer_alive=True, busy_s=0.0))
    recovers(f)
    f.edges.clear()
    f.wd.trainer(Health(trainer_alive=True, busy_s=2.5))
    f.step(1)
    assert f.wd.state == CUT and f.wd.last_cut_reason == "trainer_hang" and f.edges[0] == "trainer_hang"


def test_overrun_repeated_not_single():
    f = Feed()
    f.engage()
    f.step(2, latency_us=5000)
    f.step(8)
    f.step(2, latency_us=5000)
    assert f.wd.state == ENGAGED  # 2 in any window of 10: below the limit of 3
    f.step(3, latency_us=5000)
    expect_cut(f, "overrun")
    recovers(f)


def test_fcu_reboot():
    f = Feed()
    f.engage()
    f.t_us = 0  # the FCU clock restarts; the daemon's order: attitude(), then reboot()
    f.wd.attitude(f.now, f.t_us)
    f.wd.reboot(None, None)
    e = f.wd.evaluate(f.now)
    assert e[0] == "fcu_reboot" and f.wd.state == CUT
    recovers(f)
    assert f.wd.cuts == {"fcu_reboot": 1}


def test_bad_input():
    f = Feed()
    f.engage()
    f.wd.bad_input()
    f.wd.evaluate(f.now)
    assert f.wd.state == CUT and f.wd.last_cut_reason == "bad_input"
    recovers(f)


def test_operator_cut_holds_until_resume():
    f = Feed()
    f.engage()
    f.wd.operator_cut()
    f.step(1)
    expect_cut(f, "operator")
    f.step(200)
    assert f.wd.state == CUT
    f.wd.operator_resume()
    recovers(f)


def test_link_lost():
    f = Feed()
    f.engage()
    f.wd.link(False)
    f.step(1)
    expect_cut(f, "link_lost")
    f.wd.link(True)
    recovers(f)


def test_cause_during_ramp_cuts_again_and_restarts_hold():
    f = Feed()
    f.step(30)
    assert f.wd.state == RAMPING
    f.step(1, armed=False)
    assert f.wd.state == CUT and f.wd.cuts == {"disarmed": 1}
    f.step(20)
    assert f.wd.state == CUT  # hold restarts from the clearing


def test_every_reason_has_a_unit_test():
    import inspect
    import sys
    from pathlib import Path
    src = inspect.getsource(sys.modules[__name__])
    # Rules added as separate pieces have their tests beside this file (test_watchdog_*.py).
    src += "".join(p.read_text() for p in Path(__file__).parent.glob("test_watchdog_*.py"))
    for r in REASONS:
        assert f'"{r}"' in src, r


def test_next_deadline_is_when_a_monotonic_rule_fires_and_nothing_changes_before_it():
    """The daemon sleeps until next_deadline_s() instead of polling: evaluating
    just before it must change nothing, just after it must cut."""
    f = Feed()
    f.step(int(0.4e6 / DT_US))  # hold 0.1 s + ramp 0.2 s: engaged
    assert f.wd.state == ENGAGED
    last_att = f.now
    d = f.wd.next_deadline_s()
    assert d == pytest.approx(last_att + P.attitude_timeout_ms * 1e-3)
    assert f.wd.evaluate(d - 1e-4) is None and f.wd.state == ENGAGED
    assert f.wd.evaluate(d + 1e-4) == ["attitude_stale"] and f.wd.state == CUT
    # ATTITUDE stale already: the next deadline is the heartbeat's.
    assert f.wd.next_deadline_s() == pytest.approx(last_att + P.heartbeat_timeout_s)
    assert f.wd.evaluate(last_att + P.heartbeat_timeout_s + 1e-4) == ["heartbeat_lost"]
    assert f.wd.next_deadline_s() is None


def test_no_deadline_before_any_data():
    wd = Watchdog(P)
    assert wd.next_deadline_s() is None
    wd.heartbeat(10.0, True)
    assert wd.next_deadline_s() == pytest.approx(10.0 + P.heartbeat_timeout_s)
