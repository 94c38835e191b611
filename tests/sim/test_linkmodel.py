"""sim_link.linkmodel, pure: wire timing by baud, frame size and USB framing,
queueing behind the FCU's burst, the control step an offset lands at, the
compute draws and the spec parser. (End-to-end: test_linkmodel_e2e.py.)"""

import json
import math

import numpy as np
import pytest

from sim_link import linkmodel as lm


def test_serial_serialization_time_by_baud_and_size():
    # 10 bits per byte (8N1): 153 B at 921600 baud is 1.660 ms, at 115200 13.28 ms
    assert lm.SerialWire(921600).arrival(0.0, 153) == pytest.approx(153 * 10 / 921600)
    assert lm.SerialWire(921600).arrival(0.0, 153) == pytest.approx(1.66e-3, abs=1e-6)
    assert lm.SerialWire(115200).arrival(0.0, 153) == pytest.approx(13.28e-3, abs=1e-5)
    assert lm.SerialWire(57600).arrival(0.5, 20) == pytest.approx(0.5 + 200 / 57600)
    w = lm.SerialWire(921600)
    assert w.arrival(1.0, 40) - 1.0 == pytest.approx(2 * (w.arrival(2.0, 20) - 2.0))  # linear in size


def test_serial_queueing_behind_the_fcu_burst():
    # one tick's burst: ATTITUDE_TARGET 49 B, ACTUATOR_CONTROL_TARGET 53 B, ATTITUDE 40 B (last)
    m = lm.LinkModel("serial:921600,compute=0", seed=1, period_us=4000)
    arr = m.fcu_send(0.0, [b"x" * 49, b"y" * 53, b"z" * 40], [None, None, 0])
    assert arr[2] == pytest.approx(142 * 10 / 921600)  # the sample waits for the two frames ahead
    assert m.sample_arrival(0) == arr[2]
    # a burst that does not fit in a period queues behind the previous one
    m2 = lm.LinkModel("serial:115200,compute=0", seed=1, period_us=2500)
    a1 = m2.fcu_send(0.0, [b"a" * 153], [0])[0]
    a2 = m2.fcu_send(0.0025, [b"b" * 153], [2500])[0]
    assert a1 == pytest.approx(13.28e-3, abs=1e-5)
    assert a2 == pytest.approx(2 * a1)  # behind the first, not 2.5 ms + 13.28 ms
    # the FCU's transmit buffer is bounded: a saturated wire drops, and counts it
    m3 = lm.LinkModel("serial:9600,compute=0", seed=1, period_us=4000)
    out = [m3.fcu_send(i * 0.004, [b"c" * 150])[0] for i in range(100)]
    assert m3.tx_dropped_buffer > 0 and out.count(None) == m3.tx_dropped_buffer
    assert all(a is None or a - i * 0.004 <= lm.FCU_TX_BUFFER_BYTES * 10 / 9600 + 1e-9 for i, a in enumerate(out))


def test_usb_framing():
    w = lm.UsbWire()
    assert w.arrival(0.0, 153) == pytest.approx(1e-3)  # written at a frame start: delivered at its end
    w = lm.UsbWire()
    assert w.arrival(0.3e-3, 153) == pytest.approx(2e-3)  # the next frame starts at 1 ms
    w = lm.UsbWire()
    assert w.arrival(2.5e-3, 20) == pytest.approx(4e-3)
    w = lm.UsbWire()
    assert w.arrival(0.0, lm.USB_FRAME_BYTES) == pytest.approx(1e-3)  # exactly one frame's worth
    w = lm.UsbWire()
    assert w.arrival(0.0, lm.USB_FRAME_BYTES + 1) == pytest.approx(2e-3)  # one byte more spills over
    w = lm.UsbWire()
    w.arrival(0.0, 1200)
    assert w.arrival(0.0, 100) == pytest.approx(2e-3)  # the frame is nearly full: the next one
    assert w.arrival(5e-3, 10) == pytest.approx(6e-3)  # an idle bus starts fresh


def test_udp_latency_jitter_seeded():
    a = lm.LinkModel("udp:2:1,compute=0", seed=7, period_us=4000)
    b = lm.LinkModel("udp:2:1,compute=0", seed=7, period_us=4000)
    c = lm.LinkModel("udp:2:1,compute=0", seed=8, period_us=4000)
    ta = [a.up.arrival(0.0, 100) for _ in range(50)]
    assert ta == [b.up.arrival(0.0, 100) for _ in range(50)]
    assert ta != [c.up.arrival(0.0, 100) for _ in range(50)]
    assert min(ta) >= 2e-3 and max(ta) <= 3e-3 and len(set(ta)) > 40


@pytest.mark.parametrize("arrival_ms,period_ms,after,step", [
    (0.0, 4.0, False, 0),    # arrives with step 0: sim_link's autopilot uses it at step 0 (the ideal link)
    (2.6, 4.0, False, 1),
    (4.0, 4.0, False, 1),    # exactly at a step: that step
    (4.001, 4.0, False, 2),
    (2.6, 2.5, True, 2),     # ROSflight reads after its control step: strictly after the arrival
    (2.4, 2.5, True, 1),
    (5.0, 2.5, True, 3),     # exactly at step 2: read after it, acts at step 3
])
def test_landing_step(arrival_ms, period_ms, after, step):
    assert lm.landing_step(arrival_ms / 1e3, period_ms / 1e3, after) == step
    assert lm.due(arrival_ms / 1e3, step * period_ms / 1e3, after)
    assert step == 0 or not lm.due(arrival_ms / 1e3, (step - 1) * period_ms / 1e3, after)


def test_chain_sample_to_offset_lands_k1_at_250hz_and_k2_at_400hz():
    """The issue's chain at 921600 baud, compute 640 us, a 33 B offset frame."""
    def chain(period_us, burst, reads_after):
        m = lm.LinkModel("serial:921600,compute=640", seed=0, period_us=period_us)
        k = 10
        t_k = k * period_us / 1e6
        m.fcu_send(t_k, [b"s" * n for n in burst], [None] * (len(burst) - 1) + [k * period_us])
        r = m.companion_send(t_k, b"o" * 33, answers_us=k * period_us)
        return lm.landing_step(r, period_us / 1e6, reads_after) - k, r - t_k

    d250, r250 = chain(4000, [49, 53, 40], False)  # sim_link's autopilot, 142 B
    assert d250 == 1 and r250 == pytest.approx((142 + 33) * 10 / 921600 + 640e-6)
    d400, r400 = chain(2500, [60, 53, 40], True)  # the first contract's 153 B ROSflight burst: 1.66 + 0.64 + 0.36 ms > 2.5 ms
    assert d400 == 2 and r400 > 2.5e-3


def test_answers_keep_their_order_and_unscheduled_frames_never_delay_them():
    m = lm.LinkModel("serial:921600,compute=3000", seed=0, period_us=4000)
    m.fcu_send(0.0, [b"a" * 40], [0])
    m.fcu_send(0.001, [b"b" * 40], [1000])
    r1 = m.companion_send(0.0, b"o" * 33, answers_us=0)  # leaves at ~3.4 ms
    m.compute = lm.FixedCompute(0.0)
    r2 = m.companion_send(0.0, b"o" * 33, answers_us=1000)  # ready at ~1.4 ms, but sent after the first
    assert r2 == pytest.approx(r1 + 33 * 10 / 921600)
    # a heartbeat (answers no sample) is timed by its own size: it neither waits nor delays
    hb = m.companion_send(0.002, b"h" * 21)
    assert hb == pytest.approx(0.002 + 21 * 10 / 921600)
    m2 = lm.LinkModel("serial:921600,compute=3000", seed=0, period_us=4000)
    m2.fcu_send(0.0, [b"a" * 40], [0])
    for _ in range(50):
        m2.companion_send(0.0, b"c" * 40)  # a burst of commands received first
    assert m2.companion_send(0.0, b"o" * 33, answers_us=0) == pytest.approx(r1)
    assert m2.companion_send(0.0, b"x" * 10, answers_us=123456) == pytest.approx(10 * 10 / 921600)  # unknown sample


def test_unscheduled_fcu_frames_never_delay_the_sample():
    base = lm.LinkModel("serial:921600,compute=0", seed=0, period_us=4000)
    a0 = base.fcu_send(0.0, [b"x" * 49, b"z" * 40], [None, 0])
    m = lm.LinkModel("serial:921600,compute=0", seed=0, period_us=4000)
    a1 = m.fcu_send(0.0, [b"x" * 49, b"k" * 3000, b"z" * 40], [None, None, 0], [True, False, True])
    assert a1[2] == a0[1]  # a command's answer (3000 B) sent at a wall-dependent tick: not ahead of the sample
    assert a1[1] == pytest.approx(3000 * 10 / 921600) and m.tx_dropped_buffer == 0


def test_ideal_is_instant():
    m = lm.LinkModel("ideal", seed=0, period_us=4000)
    assert m.fcu_send(0.5, [b"a" * 1000, b"b" * 1000], [None, 500000]) == [0.5, 0.5]
    assert m.companion_send(0.5, b"o" * 33, answers_us=500000) == 0.5
    assert m.ideal and m.summary()["compute"] == "none"


def test_recorded_compute_draws_follow_the_record_and_scale():
    rec = lm.load_record("companion_dev.json")
    q = np.asarray(rec["quantiles_us"])
    draws = [lm.RecordedCompute(q, 1.0, np.random.default_rng(3)).draw_s() for _ in range(1)]
    rc = lm.RecordedCompute(q, 1.0, np.random.default_rng(3))
    d = np.array([rc.draw_s() for _ in range(20000)]) * 1e6
    assert draws[0] * 1e6 == pytest.approx(d[0])  # seeded
    assert np.median(d) == pytest.approx(rec["p50_us"], rel=0.05)
    assert q[0] <= d.min() and d.max() <= q[-1]
    slow = lm.RecordedCompute(q, 4.13, np.random.default_rng(3))
    assert slow.draw_s() == pytest.approx(4.13 * draws[0])
    assert rec["samples"] >= 1000 and len(q) == 1001 and rec["command"].startswith("dnacd bench latency")


def test_companion_classes_are_documented_and_scaled():
    assert lm.COMPANIONS["dev"]["slowdown"] == 1.0
    for name in ("rpi4", "rpi5"):
        c = lm.COMPANIONS[name]
        assert c["slowdown"] > 1.0 and "ESTIMATE" in c["note"]
    assert lm.COMPANIONS["rpi4"]["slowdown"] > lm.COMPANIONS["rpi5"]["slowdown"]
    m = lm.LinkModel("serial:921600,companion=rpi5", seed=0, period_us=4000)
    assert m.compute.slowdown == lm.COMPANIONS["rpi5"]["slowdown"]


def test_delay_stats_in_ms_and_periods():
    s = lm.DelayStats(period_us=2500)
    for d in [5000] * 98 + [7500, 10000]:
        s.add(d)
    out = s.summary()
    assert out["n"] == 100 and out["ms_p50"] == 5.0 and out["periods_p50"] == 2.0
    assert 7.5 <= out["ms_p99"] <= 10.0 and out["ms_max"] == 10.0
    assert lm.DelayStats(4000).summary()["ms_p50"] is None


def test_live_compute_only_in_real_time():
    assert lm.for_run("serial:921600", lockstep=True, seed=0, period_us=4000).spec.compute == "recorded"
    assert lm.for_run("serial:921600", lockstep=False, seed=0, period_us=4000).spec.compute == "live"
    assert lm.for_run("ideal", lockstep=False, seed=0, period_us=4000).spec.compute == "none"
    # real time: the answer leaves when sim_link received it (sim time), never before its sample arrived
    rt = lm.for_run("serial:921600", lockstep=False, seed=0, period_us=4000)
    a = rt.fcu_send(0.0, [b"a" * 40], [0])[0]
    assert rt.companion_send(0.003, b"o" * 33, answers_us=0) == pytest.approx(0.003 + 33 * 10 / 921600)
    rt.fcu_send(0.004, [b"a" * 40], [4000])
    assert rt.companion_send(0.004, b"o" * 33, answers_us=4000) == pytest.approx(0.004 + a + 33 * 10 / 921600)
    m = lm.LinkModel("serial:921600,compute=live", seed=0, period_us=4000)
    m.fcu_send(0.0, [b"a" * 40], [0])
    assert m.companion_send(0.0, b"o" * 33, answers_us=0, live_s=0.002) == pytest.approx(
        (40 + 33) * 10 / 921600 + 0.002)


@pytest.mark.parametrize("bad,word", [
    ("", "empty"), ("serial:0", "serial"), ("serial:abc", "serial"), ("usb:3", "usb"), ("udp:1", "udp"),
    ("udp:-1:0", "udp"), ("tcp", "tcp"), ("serial,companion=pi9", "pi9"), ("usb,compute=fast", "fast"),
    ("usb,foo=1", "foo"), ("usb,compute", "KEY=VALUE"),
])
def test_bad_specs_name_the_part(bad, word):
    with pytest.raises(lm.LinkModelError, match=word):
        lm.parse_spec(bad)


def test_default_spec():
    sp = lm.parse_spec(lm.DEFAULT_SPEC)
    assert (sp.transport, sp.baud, sp.companion, sp.compute) == ("serial", 921600, "dev", "recorded")
    assert not math.isnan(sp.baud)


@pytest.mark.parametrize("backend,spec,periods", [
    ("python", "ideal", 0), ("python", "udp:6:0,compute=0", 3),  # as tests/sim/test_linkmodel_e2e.py flies
    ("rosflight", "ideal", 1), ("rosflight", "udp:5:0,compute=0", 5),  # as tests/firmware/test_linkmodel_rosflight.py
])
def test_chain_figures_match_what_the_backends_fly(backend, spec, periods):
    f = lm.chain_figures(spec, samples=50, **lm.PRESETS[backend])
    assert f["periods_p50"] == f["periods_max"] == periods and f["answered"] == 50


def test_figures_command_prints_every_spec(capsys):
    assert lm.main(["--samples", "200", "ideal", "usb"]) == 0
    out = capsys.readouterr().out
    assert "ideal" in out and "\nusb" in out and "share of periods" in out
    assert lm.main(["--samples", "10", "bogus"]) == 2


def test_added_delay_shifts_both_directions_and_the_landing_step():
    """added_ms (the delay sweep's added one-way delay) comes after the wire time in
    each direction: sample -> applied grows by twice it, and the landing step with it."""
    def chain(spec):
        m = lm.LinkModel(spec, seed=0, period_us=4000)
        t_k = 10 * 4e-3
        up = m.fcu_send(t_k, [b"s" * 142], [10 * 4000])[0]
        r = m.companion_send(t_k, b"o" * 33, answers_us=10 * 4000)
        return up - t_k, r - t_k, lm.landing_step(r, 4e-3) - 10

    up0, r0, k0 = chain("serial:921600,compute=640")
    up5, r5, k5 = chain("serial:921600,compute=640,added_ms=5")
    assert up5 == pytest.approx(up0 + 5e-3)
    assert r5 == pytest.approx(r0 + 10e-3)
    assert (k0, k5) == (1, 4)  # 1.54 + 0.64 + 0.36 ms = 2.54 ms -> k+1; + 10 ms = 12.54 ms -> k+4 at 4 ms a step
    hb = lm.LinkModel("serial:921600,added_ms=2.5", seed=0, period_us=4000).companion_send(0.0, b"h" * 21)
    assert hb == pytest.approx(21 * 10 / 921600 + 2.5e-3)  # unscheduled frames too
    assert lm.LinkModel("usb,added_ms=2.5", 0, 4000).summary()["added_ms"] == 2.5


@pytest.mark.parametrize("bad", ["ideal,added_ms=1", "serial,added_ms=-1", "serial,added_ms=x", "usb,added_ms=1e5"])
def test_added_delay_bad_values_are_named(bad):
    with pytest.raises(lm.LinkModelError, match="added_ms"):
        lm.parse_spec(bad)


def test_record_option_flies_that_file_scaled_by_the_class(tmp_path):
    """record=PATH: the step times come from that file (not the class's
    recording), times the companion class's slowdown; the default is unchanged."""
    fast = tmp_path / "fast.json"
    fast.write_text(json.dumps({"quantiles_us": [100.0, 200.0]}))
    m = lm.LinkModel(f"serial:921600,record={fast}", seed=0, period_us=2500)
    d = [m.compute.draw_s() * 1e6 for _ in range(2000)]
    assert 100.0 <= min(d) and max(d) <= 200.0
    assert m.summary()["record"] == str(fast)
    slow = lm.LinkModel(f"serial:921600,companion=rpi4,record={fast}", seed=0, period_us=2500)
    assert slow.compute.draw_s() * 1e6 == pytest.approx(lm.COMPANIONS["rpi4"]["slowdown"] * d[0])
    default = lm.LinkModel(lm.DEFAULT_SPEC, seed=0, period_us=2500)
    assert default.spec.record is None and default.summary()["record"] == "companion_dev.json"
    assert np.median([default.compute.draw_s() for _ in range(2000)]) * 1e6 > 200.0  # not the file's


@pytest.mark.parametrize("spec,word", [
    ("serial,record=", "record needs a file"), ("serial,record=/nonexistent/x.json", "x.json"),
    ("serial,compute=none,record=companion_dev.json", "compute=none"),
    ("ideal,record=companion_dev.json", "compute=none"),
])
def test_record_option_bad_values_are_named(spec, word):
    with pytest.raises(lm.LinkModelError, match=word):
        lm.parse_spec(spec)


def test_record_option_rejects_a_file_without_quantiles(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"quantiles_us": [5.0, 1.0]}))
    with pytest.raises(lm.LinkModelError, match="quantiles_us"):
        lm.parse_spec(f"usb,record={bad}")
    bad.write_text(json.dumps({"p50_us": 3}))
    with pytest.raises(lm.LinkModelError, match="quantiles_us"):
        lm.parse_spec(f"usb,record={bad}")


def test_chain_figures_slowdown_what_if():
    """--slowdown scales the recorded step (not the wire): a slower step lands
    more offsets later; only with compute=recorded."""
    pre = lm.PRESETS["rosflight"]
    base = lm.chain_figures(lm.DEFAULT_SPEC, samples=2000, **pre)
    slow = lm.chain_figures(lm.DEFAULT_SPEC, samples=2000, slowdown=6.0, **pre)
    assert slow["compute_us_p50"] == pytest.approx(6.0 * base["compute_us_p50"], rel=0.01)
    assert slow["uplink_ms_p50"] == base["uplink_ms_p50"]
    assert slow["periods_p50"] > base["periods_p50"]
    with pytest.raises(lm.LinkModelError, match="compute=recorded"):
        lm.chain_figures("serial:921600,compute=none", samples=10, slowdown=2.0, **pre)


def test_record_sha256_names_the_content_of_the_record_flown(tmp_path):
    """The spec names a step-time record; record_sha256 says which content it had
    (a re-recording changes it), and a model without a record has none."""
    default = lm.record_sha256(lm.DEFAULT_SPEC)
    assert default is not None and len(default) == 16
    rec = tmp_path / "r.json"
    rec.write_text((lm.DATA_DIR / "companion_dev.json").read_text())
    same = lm.record_sha256(f"{lm.DEFAULT_SPEC},record={rec}")
    assert same == default  # the same bytes under another name
    rec.write_text(rec.read_text() + " ")
    assert lm.record_sha256(f"{lm.DEFAULT_SPEC},record={rec}") != default
    assert lm.record_sha256("ideal") is None
    assert lm.record_sha256("serial:921600,compute=live") is None
