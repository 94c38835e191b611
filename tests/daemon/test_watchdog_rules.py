"""The watchdog's harm rules (issue 19): oscillation, saturation share, divergence,
the tightened tracking error, and the back-off of repeated cuts.

Each rule is shown on a RECORDED trace (tests/data/wd_*.csv: what the daemon's
watchdog saw in a real sim_link flight; tests/helpers/wdtrace.py says how they
were cut) and shown able to fail: the same trace just under the rule's
threshold does not cut, and with the rule off the bad trace passes uncut.

The traces: exp1_circle, dnac2+pid_i at the README's tuned gains, latency fault
4 ms each way (``--fault latency:0:1e9:delay_ms=4``, 20 s, the same flights as
docs/watchdog.md's "Recorded traces"):
- wd_oscillation: seed 1, t = 3..5 s: the offset bang-bangs at ~8 Hz between the
  authority limits (at the limit ~80 % of the time, never 2 s on end);
- wd_divergence: seed 0, t = 6.3..6.8 s: the last half second before sim_link
  lost the vehicle (rate error 0.7 -> 7.5 rad/s within 12 ms at 6.57 s, then
  attitude error past 30 deg, then a non-finite state).
"""

import dataclasses
import math

import pytest

from dnacd.core.watchdog import CUT, ENGAGED, HARM_REASONS, RAMPING, REASONS, Watchdog, WatchdogParams
from tests.helpers.wdtrace import load, replay

D = WatchdogParams()  # the shipped defaults
OFF_OSC = dict(oscillation_swings=1000)  # more swings than any window holds: the rule off
OFF_SHARE = dict(saturation_share=1.0)  # a share cannot exceed 1: the rule off
OFF_SAT = dict(saturation_s=600.0)
TARGET_MS = 250.0  # issue 19: the applied offset zero within 250 ms of onset
LINK_MS = 8.0  # the recorded flights' sample-to-applied delay (4 ms each way)


def p(**kw):
    return dataclasses.replace(D, **kw)


# -- oscillation ------------------------------------------------------------------------------

def test_oscillation_recorded_trace_is_cut_within_target():
    r = replay(load("wd_oscillation"), D)
    assert r.reason == "oscillation"
    assert r.cut_after_ms + LINK_MS <= TARGET_MS


def test_oscillation_at_60_percent_of_authority_is_cut_and_no_limit_rule_sees_it():
    tr = load("wd_oscillation")
    r = replay(tr, D, scale=0.6)
    assert r.reason == "oscillation" and r.cut_after_ms + LINK_MS <= TARGET_MS
    # The same trace with the oscillation rule off: never at the limit, so nothing else cuts.
    off = replay(tr, p(**OFF_OSC), scale=0.6)
    assert off.cut_t_us is None
    assert off.wd.peaks["saturation_share"] == 0.0
    assert off.wd.peaks["oscillation_swings"] >= 8  # it kept swinging all along, uncut


def test_oscillation_just_under_the_swing_count_does_not_cut():
    tr = load("wd_oscillation")
    # The most swings any window of the trace holds at 60 %:
    n = replay(tr, p(**OFF_OSC), scale=0.6).wd.peaks["oscillation_swings"]
    assert replay(tr, p(oscillation_swings=n + 1), scale=0.6).cut_t_us is None
    assert replay(tr, p(oscillation_swings=n), scale=0.6).reason == "oscillation"


def test_oscillation_just_under_either_band_does_not_cut():
    tr = load("wd_oscillation")
    pk = replay(tr, p(**OFF_OSC), scale=0.6).wd.peaks
    hp_u = pk["oscillation_hp"]  # largest |high-passed offset| / limit at 60 %
    hp_w = pk["oscillation_rate_radps"]  # largest |high-passed body rate| [rad/s] at 60 %
    # The offset 2 % under its band (the body rate as at 60 %): no swing of the offset, no cut.
    k = 0.98 * D.oscillation_amplitude / hp_u
    assert replay(tr, D, scale=0.6 * k, rate_scale=0.6).cut_t_us is None
    # The body rate 2 % under its band (the offset as at 60 %): the vehicle does not follow, no cut.
    k = 0.98 * D.oscillation_rate_radps / hp_w
    assert replay(tr, D, scale=0.6, rate_scale=0.6 * k).cut_t_us is None
    # Both 25 % over their bands: cut.
    k = 1.25 * max(D.oscillation_amplitude / hp_u, D.oscillation_rate_radps / hp_w)
    assert replay(tr, D, scale=0.6 * k).reason == "oscillation"


def _sine(wd_params, f_hz, amp, n_s, limit=0.2, dt_us=4000, rate_per_u=5.0):
    """An engaged watchdog fed u = amp sin(2 pi f t) on roll and a body rate
    answering it, rate_per_u x u [rad/s] a quarter period later (the vehicle's:
    a full-authority 0.2 torque at 8 Hz swings sim_link's quad by ~1 rad/s);
    (first swing of both, cut) FCU times [us]."""
    wd = Watchdog(dataclasses.replace(wd_params, hold_s=0.0, ramp_s=0.0))
    now, t = 10.0, 0
    first = cut = None
    for k in range(int(n_s * 1e6 / dt_us)):
        t += dt_us
        now += dt_us * 1e-6
        wd.heartbeat(now, True), wd.target(t), wd.torque(t), wd.attitude(now, t), wd.tracking(t, 0.0, 0.0)
        wd.evaluate(now)
        if wd.state != ENGAGED:
            continue
        ph = 2 * math.pi * f_hz * (t * 1e-6 - 0.1)
        u = amp * math.sin(ph) if t > 100_000 else 0.0
        w = rate_per_u * amp * -math.cos(ph) if t > 100_000 else 0.0
        wd.output(t, u, 0.0, limit, False, 1.0, w, 0.0)
        if first is None and wd.peaks["oscillation_swings"] >= 1:
            first = t
        wd.evaluate(now)
        if wd.state == CUT:
            cut = t
            break
    return first, cut, wd


def test_oscillation_sine_at_60_percent_8_hz_cut_within_target_of_first_swing():
    first, cut, wd = _sine(D, 8.0, 0.6 * 0.2, 3.0)
    assert cut is not None and wd.last_cut_reason == "oscillation"
    assert (cut - first) / 1000.0 + LINK_MS <= TARGET_MS


def test_slow_adaptation_swing_is_not_an_oscillation():
    # 1 Hz at 90 % of authority (an adaptive term following a slow disturbance):
    # one swing per half period, never 3 in a 0.5 s window.
    _, cut, wd = _sine(D, 1.0, 0.9 * 0.2, 4.0)
    assert cut is None and wd.peaks["oscillation_swings"] < D.oscillation_swings


# -- saturation share -------------------------------------------------------------------------

def test_saturation_share_recorded_trace():
    tr = load("wd_oscillation")
    r = replay(tr, p(**OFF_OSC))
    # The continuous rule never saw it: the offset leaves the limit at every reversal.
    assert r.reason == "saturation_share"
    assert r.wd.peaks["saturation_share"] > D.saturation_share
    off = replay(tr, p(**OFF_OSC, **OFF_SHARE))
    assert off.cut_t_us is None  # the old rules alone: uncut for the whole trace
    peak = off.wd.peaks["saturation_share"]
    assert peak > 0.75
    assert replay(tr, p(**OFF_OSC, saturation_share=round(peak + 0.01, 3))).cut_t_us is None
    assert replay(tr, p(**OFF_OSC, saturation_share=round(peak - 0.01, 3))).reason == "saturation_share"


# -- divergence -------------------------------------------------------------------------------

def _until(tr, t_us):
    m = tr["t_us"] < t_us
    return {k: v[m] for k, v in tr.items()}


def test_divergence_recorded_trace_cut_within_divergence_s_of_crossing():
    tr = load("wd_divergence")
    r = replay(tr, p(**OFF_OSC, **OFF_SHARE, **OFF_SAT))
    assert r.reason == "divergence"
    crossed = int(tr["t_us"][tr["rate_err"] > D.divergence_rate_radps][0])
    assert 0 <= (r.cut_t_us - crossed) / 1000.0 <= D.divergence_s * 1000.0 + 4.0
    assert (r.cut_t_us - crossed) / 1000.0 + LINK_MS <= TARGET_MS


def test_divergence_just_outside_the_envelope_does_not_cut():
    tr = _until(load("wd_divergence"), 6_716_000)  # up to the last finite stretch (then 10..50 rad/s)
    base = p(**OFF_OSC, **OFF_SHARE, **OFF_SAT, tracking_error_deg=40.0)
    off = replay(tr, dataclasses.replace(base, divergence_rate_radps=100.0, divergence_att_deg=180.0))
    assert off.cut_t_us is None
    rate, att = off.wd.peaks["rate_error_radps"], off.wd.peaks["attitude_error_deg"]
    assert rate > 5.0 and att > 30.0  # held for divergence_s (the trace's single-sample peak: 7.5 rad/s)
    assert replay(tr, dataclasses.replace(base, divergence_rate_radps=rate * 1.02,
                                          divergence_att_deg=att * 1.02)).cut_t_us is None
    assert replay(tr, dataclasses.replace(base, divergence_rate_radps=rate * 0.98,
                                          divergence_att_deg=180.0)).reason == "divergence"
    assert replay(tr, dataclasses.replace(base, divergence_rate_radps=100.0,
                                          divergence_att_deg=att * 0.98)).reason == "divergence"


def test_divergence_single_sample_spike_is_debounced():
    wd = Watchdog(p(hold_s=0.0, ramp_s=0.0))
    for k in range(1, 200):
        t = k * 4000
        wd.heartbeat(k * 0.004, True), wd.target(t), wd.torque(t), wd.attitude(k * 0.004, t)
        wd.tracking(t, 0.0, 10.0 if k in (100, 150) else 0.1)  # two 1-sample target-rate spikes
        wd.evaluate(k * 0.004)
    assert wd.state == ENGAGED and wd.cuts == {}
    assert wd.peaks_now()["rate_error_radps"] == pytest.approx(0.1)  # the held value, not the spike


def test_divergence_holds_reengagement_while_cut():
    wd = Watchdog(p(hold_s=0.1, ramp_s=0.0))
    t = 0
    for k in range(1, 400):
        t = k * 4000
        wd.heartbeat(k * 0.004, True), wd.target(t), wd.torque(t), wd.attitude(k * 0.004, t)
        wd.tracking(t, 0.0, 5.0 if k >= 100 else 0.0)
        wd.evaluate(k * 0.004)
        if k >= 110:
            assert wd.state == CUT and "divergence" in wd.active


# -- tracking error (tightened) ----------------------------------------------------------------

def test_tracking_error_default_is_15_deg_for_half_a_second():
    assert (D.tracking_error_deg, D.tracking_error_s) == (15.0, 0.5)
    for err_deg, cuts in ((14.9, False), (15.1, True)):
        wd = Watchdog(p(hold_s=0.0, ramp_s=0.0))
        for k in range(1, 1 + int(0.6 / 0.004)):
            t = k * 4000
            wd.heartbeat(k * 0.004, True), wd.target(t), wd.torque(t), wd.attitude(k * 0.004, t)
            wd.tracking(t, math.radians(err_deg) if k > 10 else 0.0, 0.0)
            wd.evaluate(k * 0.004)
        assert (wd.last_cut_reason == "tracking_error") is cuts


# -- back-off ---------------------------------------------------------------------------------

class Loop:
    """An engaged watchdog at 250 Hz whose controller oscillates on demand."""

    def __init__(self, **kw):
        kw = {"hold_s": 0.2, "ramp_s": 0.1, "harm_hold_s": 0.2, "harm_ramp_s": 0.1, **kw}
        self.wd = Watchdog(p(**kw))
        self.t = 0
        self.now = 10.0
        self.k = 0

    def run(self, s, *, osc=False, armed=True):
        wd = self.wd
        for _ in range(int(round(s / 0.004))):
            self.t += 4000
            self.now += 0.004
            self.k += 1
            wd.heartbeat(self.now, armed), wd.target(self.t), wd.torque(self.t), wd.attitude(self.now, self.t)
            wd.tracking(self.t, 0.0, 0.0)
            wd.evaluate(self.now)
            if wd.authority > 0:
                u = (0.15 if (self.k // 8) % 2 else -0.15) if osc else 0.0  # 15.6 Hz square at 75 %
                w = 5.0 * (0.15 if ((self.k - 4) // 8) % 2 else -0.15) if osc else 0.0  # the vehicle follows
                wd.output(self.t, u, 0.0, 0.2, False, 1.0, w, 0.0)
            else:
                wd.not_running()
            wd.evaluate(self.now)

    def until_cut(self, limit_s=5.0):
        n = 0
        while self.wd.state != CUT and n < limit_s / 0.004:
            self.run(0.004, osc=True)
            n += 1
        assert self.wd.state == CUT

    def time_to_ramp(self, limit_s=10.0):
        """FCU seconds from now until the ramp starts (not oscillating meanwhile)."""
        n = 0
        while self.wd.state == CUT and n < limit_s / 0.004:
            self.run(0.004)
            n += 1
        return n * 0.004 if self.wd.state != CUT else None


def test_repeated_cuts_double_the_hold_then_latch_until_resume():
    lp = Loop()
    lp.run(0.5)
    assert lp.wd.state == ENGAGED
    holds = []
    for i in range(2):
        lp.until_cut()
        assert lp.wd.last_cut_reason == "oscillation" and lp.wd.backoff == {"oscillation": i + 1}
        st = lp.wd.status()
        assert st["hold_s"] == pytest.approx(0.2 * 2 ** i) and st["latched"] is None
        holds.append(lp.time_to_ramp())
    assert holds[0] == pytest.approx(0.2, abs=0.009) and holds[1] == pytest.approx(0.4, abs=0.009)
    lp.until_cut()  # the third: latched off
    st = lp.wd.status()
    assert st["latched"] == "oscillation" and "latched" in st["active"] and st["reengage_in_s"] is None
    assert lp.wd.cuts == {"oscillation": 3}
    assert lp.time_to_ramp(limit_s=30.0) is None, "a latched augmentation stays off"
    lp.wd.operator_resume()
    assert lp.time_to_ramp() == pytest.approx(0.2, abs=0.009)  # back-off forgotten with the latch
    assert lp.wd.status()["latched"] is None and lp.wd.backoff == {}


def test_status_says_when_it_will_reengage():
    lp = Loop()
    lp.run(0.5)
    lp.until_cut()
    lp.run(0.004)  # the cause clears (the controller is off): the hold runs
    st = lp.wd.status()
    assert st["state"] == CUT and st["active"] == [] and 0.18 <= st["reengage_in_s"] <= 0.2
    assert st["backoff"] == {"oscillation": 1} and st["cuts"] == {"oscillation": 1}


def test_backoff_forgotten_after_backoff_reset_s_engaged():
    lp = Loop(backoff_reset_s=1.0)
    lp.run(0.5)
    lp.until_cut()
    assert lp.time_to_ramp() is not None
    lp.run(0.5)  # ramped and engaged, but not 1 s yet
    assert lp.wd.backoff == {"oscillation": 1}
    lp.run(0.7)
    assert lp.wd.state == ENGAGED and lp.wd.backoff == {}
    lp.until_cut()
    assert lp.wd.status()["hold_s"] == pytest.approx(0.2)  # a first cut again


def test_a_zero_startup_hold_and_ramp_do_not_shorten_the_harm_hold_and_ramp():
    """hold_s = ramp_s = 0 (the evaluation's start-up: full authority from the
    first sample) still holds harm_hold_s and ramps over harm_ramp_s after an
    oscillation cut: an immediate re-engagement at full authority pumped a
    swinging payload further (issue 19's lost flights at +20 ms)."""
    lp = Loop(hold_s=0.0, ramp_s=0.0, harm_hold_s=1.0, harm_ramp_s=2.0)
    lp.run(0.004)
    assert lp.wd.state == ENGAGED  # the start-up: no hold, no ramp
    lp.until_cut()
    assert lp.wd.status()["hold_s"] == pytest.approx(1.0)
    assert lp.time_to_ramp() == pytest.approx(1.0, abs=0.009)
    lp.run(1.0)
    assert lp.wd.state == RAMPING and lp.wd.authority == pytest.approx(0.5, abs=0.01)
    lp.run(1.004)
    assert lp.wd.state == ENGAGED
    lp.until_cut()  # the second: the harm hold backs off from harm_hold_s
    assert lp.wd.status()["hold_s"] == pytest.approx(2.0)


def test_the_harm_hold_is_not_shorter_than_hold_s():
    lp = Loop(hold_s=0.5, harm_hold_s=0.1)
    lp.run(0.6)
    lp.until_cut()
    assert lp.time_to_ramp() == pytest.approx(0.5, abs=0.009)


def test_a_non_harm_cut_keeps_the_zero_startup_hold():
    lp = Loop(hold_s=0.0, ramp_s=0.0, harm_hold_s=1.0, harm_ramp_s=2.0)
    lp.run(0.1)
    lp.run(0.1, armed=False)
    assert lp.wd.state == CUT and lp.wd.last_cut_reason == "disarmed"
    lp.run(0.004)
    assert lp.wd.state == ENGAGED  # disarm is not the augmentation's harm: no hold, no ramp


def test_non_harm_reasons_do_not_back_off():
    lp = Loop(latch_after=1)
    lp.run(0.5)
    for _ in range(3):
        lp.run(0.1, armed=False)
        assert lp.wd.state == CUT and lp.wd.last_cut_reason == "disarmed"
        assert lp.time_to_ramp() == pytest.approx(0.2, abs=0.009)
        lp.run(0.2)
    assert lp.wd.backoff == {} and lp.wd.latched is None and lp.wd.cuts == {"disarmed": 3}
    assert "disarmed" not in HARM_REASONS and set(HARM_REASONS) <= set(REASONS)


def test_latch_after_one_means_the_first_harm_cut_latches():
    lp = Loop(latch_after=1)
    lp.run(0.5)
    lp.until_cut()
    assert lp.wd.latched == "oscillation" and lp.time_to_ramp(limit_s=5.0) is None
    assert lp.wd.state == CUT and RAMPING != lp.wd.state


def test_dnacd_status_text_says_latched_and_when_it_reengages():
    from dnacd.service.cli import format_status

    lp = Loop()
    lp.run(0.5)
    lp.until_cut()
    lp.run(0.004)
    txt = format_status({"watchdog": lp.wd.status()})
    assert "back-off oscillation=1" in txt and "re-engages in 0.2 s (FCU)" in txt, txt
    for _ in range(2):
        lp.time_to_ramp()
        lp.until_cut()
    txt = format_status({"watchdog": lp.wd.status()})
    assert "LATCHED OFF after 3 oscillation cuts" in txt and "dnacd resume" in txt, txt
