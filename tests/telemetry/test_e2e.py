"""End to end: sim_link and the real daemon as processes over loopback UDP.

1. save: the .rrd read back with rerun's reader holds every expected entity,
   one row per control step the daemon ran, with values equal to sim_link's
   ground truth (the FCU estimate it sent) and within noise of the true state.
2. serve: the daemon serves the web viewer on loopback only; headless
   Chromium opens it and the screenshot shows the dashboard with data.
"""

from __future__ import annotations

import csv
import io
import math
import shutil
import time

import numpy as np
import psutil
import pytest

from dnacd.telemetry import entities as E
from dnacd.telemetry import read_rrd
from dnacd.telemetry.telemetry import COLOR_ACTUAL, COLOR_ADDED, COLOR_TARGET
from tests.telemetry.cdp import Browser, find_chromium
from dnacd.link.ports import free_port
from tests.telemetry.conftest import ARTIFACTS

pytestmark = pytest.mark.e2e
DEG = 180.0 / math.pi
ATT_NOISE_RAD = 0.003  # exp1_circle's sensor_noise att_noise_rad


def _truth_by_fcu_us(path) -> dict[int, dict]:
    with open(path, newline="") as fh:
        return {int(float(r["fcu_time_usec"])): r for r in csv.DictReader(fh)}


def _paired(series, truth: dict, col: str):
    got, want = [], []
    vals = series.values if series.values is not None else series.translation
    for t, v in zip(series.t_fcu_s, vals):
        r = truth.get(int(round(t * 1e6)))
        if r is not None:
            got.append(v)
            want.append(float(r[col]))
    return np.asarray(got), np.asarray(want)


def test_rrd_of_a_real_run_matches_sim_link_truth(run_pair, tmp_path):
    rrd = tmp_path / "run.rrd"
    # The daemon needs a few s to come up (torch import); stop the sim once it flew 6 s.
    sim, d = run_pair("exp1_circle", 120.0, {"mode": "save", "path": str(rrd), "rate_hz": 30})
    d.wait_status(lambda s: s.get("loop", {}).get("steps", 0) >= 1500, timeout=90)
    sim.stop()  # SIGTERM: truth file complete, no more ATTITUDE, so the step count is final
    time.sleep(0.5)
    steps = d.wait_status(lambda s: True)["loop"]["steps"]
    assert d.stop() == 0
    truth = _truth_by_fcu_us(tmp_path / "truth.csv")
    rec = read_rrd(str(rrd))

    expected = E.step_entities() + [E.WATCHDOG_LOG, E.LINK_RATE.format(msg="ATTITUDE"),
                                    E.LINK_RATE.format(msg="LOCAL_POSITION_NED"), E.VEHICLE, E.VELOCITY, E.PATH]
    missing = [e for e in expected if e not in rec]
    assert not missing, f"missing entities {missing}; have {sorted(rec)}"
    # One row per control step the daemon ran: the telemetry lost nothing.
    assert steps >= 250, steps  # at least 1 s at 250 Hz
    for ent in E.step_entities():
        assert len(rec[ent].t_fcu_s) == steps, (ent, len(rec[ent].t_fcu_s), steps)
    # Link rates about once a second, ATTITUDE near its 250 Hz default.
    att = rec[E.LINK_RATE.format(msg="ATTITUDE")]
    assert len(att.values) >= steps / 250 - 2
    assert 200 < np.median(att.values) < 300
    # The watchdog's transitions are there as text, on the FCU timeline.
    assert any(t.startswith(("cut:", "watchdog")) for t in rec[E.WATCHDOG_LOG].texts)

    # Values against ground truth, joined on FCU time.
    for ent, col in ((E.TRACKING_ACTUAL.format(axis="roll"), "roll_est"),
                     (E.TRACKING_ACTUAL.format(axis="pitch"), "pitch_est"),
                     (E.TRACKING_TARGET.format(axis="roll"), "roll_target"),
                     (E.TRACKING_TARGET.format(axis="pitch"), "pitch_target")):
        got, want = _paired(rec[ent], truth, col)
        assert len(got) >= 0.95 * steps, (ent, len(got))
        # MAVLink floats are float32: 1e-4 deg is far above their rounding.
        np.testing.assert_allclose(got, want * DEG, atol=1e-4, err_msg=ent)
    for axis in ("roll", "pitch"):
        got, want = _paired(rec[E.TRACKING_ACTUAL.format(axis=axis)], truth, axis)
        assert np.max(np.abs(got - want * DEG)) < 6 * ATT_NOISE_RAD * DEG, axis  # true state, within noise
        assert np.std(got) > 0.05, axis  # the circle moves the attitude: not a constant
        got, want = _paired(rec[E.OFFSET_TOTAL.format(axis=axis)], truth, f"tau_total_{axis}")
        np.testing.assert_allclose(got, want, atol=1e-6, err_msg=axis)
        err = rec[E.TRACKING_ERROR.format(axis=axis)].values
        np.testing.assert_allclose(err, rec[E.TRACKING_ACTUAL.format(axis=axis)].values
                                   - rec[E.TRACKING_TARGET.format(axis=axis)].values, atol=1e-9)
    veh = rec[E.VEHICLE]
    assert len(veh.t_fcu_s) >= steps / 5 * 0.8  # LOCAL_POSITION_NED at 50 Hz
    for i, col in enumerate(("pos_n", "pos_e", "pos_d")):
        got = []
        want = []
        for t, p in zip(veh.t_fcu_s, veh.translation):
            r = truth.get(int(round(t * 1e6)))
            if r is not None:
                got.append(p[i])
                want.append(float(r[col]))
        assert len(got) >= 0.9 * len(veh.t_fcu_s)
        np.testing.assert_allclose(got, want, atol=1e-4, err_msg=col)


def _near(img: np.ndarray, rgb, tol: int = 40) -> np.ndarray:
    return (np.abs(img[:, :, :3].astype(int) - np.array(rgb)) <= tol).all(axis=2)


def _dashboard_ok(png: bytes) -> tuple[bool, dict]:
    from PIL import Image

    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))
    h, w, _ = img.shape
    q = (img[::4, ::4] // 16).reshape(-1, 3)
    colours = len({tuple(c) for c in q})
    top_left = img[: h // 2, : w // 2]
    bottom_left = img[h // 2:, : w // 3]
    info = {
        "colours": colours,
        "actual_px_top_left": int(_near(top_left, COLOR_ACTUAL).sum()),
        "target_px_top_left": int(_near(top_left, COLOR_TARGET).sum()),
        "added_px_bottom_left": int(_near(bottom_left, COLOR_ADDED).sum()),
    }
    ok = (colours >= 40 and info["actual_px_top_left"] >= 300 and info["target_px_top_left"] >= 300
          and info["added_px_bottom_left"] >= 100)
    return ok, info


@pytest.mark.skipif(find_chromium() is None, reason="needs Debian's chromium (apt-get install -y chromium)")
def test_daemon_serves_the_dashboard_on_loopback_to_a_browser(run_pair, tmp_path):
    grpc_port, web_port = free_port(), free_port()
    sim, d = run_pair("exp1_circle", 60.0, {"mode": "serve", "bind": "127.0.0.1", "grpc_port": grpc_port,
                                            "web_port": web_port, "rate_hz": 30})
    st = d.wait_status(lambda s: s.get("telemetry", {}).get("sent_rows", 0) > 500, timeout=90)
    web = st["telemetry"]["urls"]["web"]
    assert web.startswith(f"http://127.0.0.1:{web_port}/")

    # Every listening socket of the daemon and its web-viewer child is on loopback.
    listening = []
    me = psutil.Process(d.proc.pid)
    for p in [me, *me.children(recursive=True)]:
        for c in p.net_connections(kind="tcp"):
            if c.status == psutil.CONN_LISTEN:
                listening.append((p.name(), c.laddr.ip, c.laddr.port))
    ports = {port for _, _, port in listening}
    assert {grpc_port, web_port} <= ports, listening
    assert all(ip == "127.0.0.1" for _, ip, _ in listening), listening

    ARTIFACTS.mkdir(exist_ok=True)
    shot = ARTIFACTS / "telemetry_dashboard.png"
    browser = Browser(str(tmp_path / "chromium-profile"))
    try:
        tab = browser.open(web)
        deadline = time.monotonic() + 60
        ok, info, png = False, {}, b""
        while time.monotonic() < deadline and not ok:
            time.sleep(2.0)
            png = tab.screenshot()
            ok, info = _dashboard_ok(png)
        shot.write_bytes(png)
        shutil.copy(shot, tmp_path / shot.name)
        print(f"dashboard screenshot: {shot} ({info})")
        tab.close()
    finally:
        browser.close()
    assert ok, f"screenshot does not show the dashboard with data: {info}; see {shot}"
    assert d.stop() == 0
