"""sim_link with the rosflight backend (issue 12 item 3): the firmware flies
sim_link's physics in lockstep against a small deterministic companion that
answers every CONTROL_REPORT with a TORQUE_OFFSET over the relayed link.
Skips (with locate.py's reason) only when no ROSflight source is present.
"""
from __future__ import annotations

import json
import math
import socket
import subprocess
import sys
import threading

import numpy as np
import pytest

from sim_link.rosflight import dialect
from sim_link.truth import read_truth

pytestmark = [pytest.mark.firmware, pytest.mark.e2e, pytest.mark.slow]

OFFSET = (0.02, -0.01)  # the companion's constant answer [ROSflight normalized torque]


@pytest.fixture(scope="module")
def built(sil_build):
    return dialect.load_dialect()


class Companion(threading.Thread):
    """Answers CONTROL_REPORT(time_usec) with TORQUE_OFFSET(time_usec, OFFSET)
    except while the FCU time is in silent_s = (from, to) [s]."""

    def __init__(self, mav, port, silent_s=None):
        super().__init__(daemon=True)
        self.mav, self.addr = mav, ("127.0.0.1", port)
        self.link = mav.MAVLink(None, srcSystem=1, srcComponent=191)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.2)
        self.silent = silent_s  # (from, to) [s, FCU time]
        self.answered = 0
        self.done = False

    def run(self):
        self.sock.sendto(self.link.heartbeat_encode(18, 8, 0, 0, 0).pack(self.link), self.addr)
        while not self.done:
            try:
                data = self.sock.recv(65536)
            except socket.timeout:
                self.sock.sendto(self.link.heartbeat_encode(18, 8, 0, 0, 0).pack(self.link), self.addr)
                continue
            except OSError:
                return
            for m in self.link.parse_buffer(data) or []:
                if m.get_type() != "CONTROL_REPORT":
                    continue
                t = m.time_usec / 1e6
                if self.silent and self.silent[0] <= t < self.silent[1]:
                    continue
                out = self.link.torque_offset_encode(m.time_usec, 1, 250, *OFFSET)
                self.sock.sendto(out.pack(self.link), self.addr)
                self.answered += 1


def fly(mav, tmp_path, name, scenario="exp1_circle", duration=4.0, silent_s=None, extra=(), timeout_ms=2000):
    """timeout_ms: sim_link's lockstep wait per tick [ms wall]: long where every tick
    must be answered (a loaded box may delay the companion by tens of ms), short
    where the companion is meant to fall silent."""
    truth = tmp_path / f"{name}.csv"
    rx = tmp_path / f"{name}_rx.csv"
    cmd = [sys.executable, "-m", "sim_link", "--scenario", scenario, "--autopilot", "rosflight",
           "--link", "udpin:127.0.0.1:0", "--lockstep", "--lockstep-timeout-ms", str(timeout_ms),
           "--duration", str(duration), "--truth", str(truth), "--rx-log", str(rx), *extra]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = proc.stdout.readline()
    assert line.startswith("SIM_LINK READY"), line + proc.stderr.read()
    comp = Companion(mav, int(line.split()[2].rsplit(":", 1)[1]), silent_s)
    comp.start()
    out, err = proc.communicate(timeout=120)
    comp.done = True
    assert proc.returncode == 0, err[-3000:]
    summary = json.loads(next(l for l in out.splitlines() if l.startswith("SIM_LINK SUMMARY"))[17:])
    print(f"{name}: speed_x {summary['speed_x']} (lockstep, {duration} s sim)", file=sys.stderr)
    return read_truth(truth), summary, rx


@pytest.fixture(scope="module")
def circle(built, tmp_path_factory):
    return fly(built, tmp_path_factory.mktemp("c1"), "circle")


def test_flies_exp1_circle_with_offsets(circle):
    d, s, rx = circle
    assert s["fw_armed"] and not s["fw_failsafe"] and s["fw_error_codes"] == 0
    assert s["ticks"] == 1600 and abs(d["t_s"][-1] - 3.9975) < 1e-9
    # offboard commands applied: the vehicle follows the circle
    pos_err = np.sqrt((d["pos_n"] - d["pos_d_n"]) ** 2 + (d["pos_e"] - d["pos_d_e"]) ** 2
                      + (d["pos_d"] - d["pos_d_d"]) ** 2)
    # the bottle (0.125 kg, unknown to the outer loop) sags the vehicle after the
    # release until the velocity integrator holds it: within the circle's radius,
    # then back near the path
    assert pos_err.max() < 1.0 and pos_err[d["t_s"] >= 3.0].max() < 0.3
    assert np.ptp(d["pos_d_e"]) > 0.5 and np.ptp(d["pos_e"]) > 0.5  # it moved with the setpoint
    # Attitude error bound from physics: without an integrator the hanging bottle's
    # moment (m g r = 0.175 kg * 9.81 * 0.25 m = 0.43 N m) is held by the angle P
    # (1.60 * 2.25 N m = 3.6 N m/rad): 0.12 rad steady; x1.5 RMS, x2.5 peak for the
    # fan gusts, the moving target and the estimator's lag.
    steady = 0.175 * 9.81 * 0.25 / (1.60 * 2.25)
    w = d["t_s"] >= 1.0
    e = np.hypot(d["roll_target"] - d["roll"], d["pitch_target"] - d["pitch"])[w]
    assert math.sqrt(np.mean(e ** 2)) < 1.5 * steady
    assert e.max() < 2.5 * steady
    # the firmware accepted the companion's offsets and applied them (no clamp at 0.02)
    assert s["fw_accepted"] >= 1590 and s["fw_clamped"] == 0 and s["fw_timed_out"] == 0
    assert s["lockstep_timeouts"] == 0
    assert np.allclose(d["offset_applied_roll"][10:], OFFSET[0], atol=1e-7)
    assert np.allclose(d["offset_applied_pitch"][10:], OFFSET[1], atol=1e-7)
    assert rx.read_text().count("\n") >= 1590


def test_lockstep_determinism(built, tmp_path, circle):
    d2, _, _ = fly(built, tmp_path, "circle2")
    d1 = circle[0]
    for k in ("pos_n", "pos_e", "pos_d", "roll", "pitch", "yaw", "motor0_n", "motor3_n", "tau_total_roll",
              "offset_applied_roll", "roll_est"):
        assert np.array_equal(d1[k], d2[k]), k


def test_hover_and_offset_timeout(built, tmp_path):
    # the companion is silent for 0.5 s of FCU time, ~1 s after the release (the jig
    # takes ~3.55 s): the firmware's offset times out (zero), then resumes
    rel = 3.55
    d, s, _ = fly(built, tmp_path, "hover", scenario="hover", duration=2.5, silent_s=(rel + 1.0, rel + 1.5),
                  timeout_ms=20)
    assert abs(s["fcu_epoch_us"] / 1e6 - rel) < 0.05
    assert s["fw_timed_out"] == 1 and s["lockstep_timeouts"] > 150
    t = d["fcu_time_usec"] / 1e6 - rel
    quiet = (t > 1.0 + 0.11) & (t < 1.49)
    assert np.all(d["offset_applied_roll"][quiet] == 0.0)
    # resumed: the firmware ramps it in again from zero over OFFSET_RAMP_MS (300 ms)
    back = (t > 1.5) & (t < 1.75)
    assert d["offset_applied_roll"][back].min() < 0.2 * OFFSET[0] and np.all(np.diff(d["offset_applied_roll"][back]) >= 0)
    assert np.allclose(d["offset_applied_roll"][t > 1.85], OFFSET[0], atol=1e-7)
    # hover: no disturbance, only the offset (0.02 * 2.25 N m, held by 3.6 N m/rad)
    e = np.hypot(d["roll_target"] - d["roll"], d["pitch_target"] - d["pitch"])
    assert e.max() < 2 * math.hypot(*OFFSET) * 2.25 / 3.6 + 0.01


def test_link_drop_on_relay(built, tmp_path):
    d, s, _ = fly(built, tmp_path, "drop", scenario="hover", duration=2.0,
                  extra=("--fault", "link_drop:0.5:1.0"), timeout_ms=20)
    assert s["tx_lost_silent"] > 0 and s["fw_timed_out"] == 1
    t = d["t_s"]
    assert np.all(d["offset_applied_roll"][(t > 0.62) & (t < 1.0)] == 0.0)
    assert np.allclose(d["offset_applied_roll"][t > 1.4], OFFSET[0], atol=1e-7)  # after the 300 ms ramp
    assert d["faults_active"][(t > 0.6) & (t < 0.9)].min() == 1


def test_sil_takes_a_burst_of_offsets(built):
    """A lockstep relay hands the SIL bursts (the companion's answers to the
    jig's samples all arrive at the release): every datagram of a burst of
    1000 TORQUE_OFFSETs reaches the firmware and is counted (the SIL's UDP receive buffer
    used to be the default one, ~200 such datagrams, and dropped the rest)."""
    from sim_link.backend_rosflight import SilProcess

    mav = built
    sil = SilProcess({})
    try:
        link = mav.MAVLink(None, srcSystem=1, srcComponent=191)
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        addr = ("127.0.0.1", sil.ports["mavlink"])
        n = 1000
        for k in range(n):
            sock.sendto(link.torque_offset_encode(k + 1, 1, 250, 0.0, 0.0).pack(link), addr)
        reply = sil.sim.poll()
        # none answers a sample of this FCU (it has not stepped): each is counted, as stale
        assert reply.accepted == 0 and reply.rejected == n, reply
        sock.close()
    finally:
        sil.stop()


def test_a_tilted_start_is_calibrated_level_and_released_at_its_pose(built, tmp_path):
    """The step test's upset on the firmware (dnacd.tools.tune.objective.STEP_BACKENDS):
    the jig shows the accelerometer calibration a level vehicle, then holds it at
    the scenario's 0.2 rad roll until the estimate is there; released, the PID
    brings it back. (Calibrated at the tilt, the firmware took it as level and the
    roll error stayed between -0.29 and -0.13 rad.)"""
    scn = tmp_path / "tilted.toml"
    scn.write_text('base = "hover"\n[initial]\nrpy_rad = [0.2, 0.0, 0.0]\n')
    d, s, _ = fly(built, tmp_path, "tilted", scenario=str(scn), duration=2.0)
    assert s["fw_armed"] and s["fw_error_codes"] == 0, s
    assert d["roll"][0] == pytest.approx(0.2, abs=1e-6)
    assert d["roll_est"][1] == pytest.approx(0.2, abs=0.003)  # converged in the jig
    assert abs(d["roll"][-1]) < 0.03 and abs(d["roll_est"][-1] - d["roll"][-1]) < 0.01
    # it waits in the jig for the estimate: released well after a level start's ~3.55 s
    assert s["fcu_epoch_us"] / 1e6 > 3.55 + 1.0


def test_the_sil_dies_with_a_killed_sim_link(built):
    """sim_link killed hard (SIGKILL: no stop(), no cleanup) takes its
    rosflight_sil with it: the kernel's parent-death signal, set before the
    SIL's exec. Before, the SIL stayed orphaned, waiting on its sim port
    forever (CI runs left them behind)."""
    import signal
    import time

    import psutil

    from tests.helpers.simproc import SimProc

    sim = SimProc("hover", autopilot="rosflight", ready_timeout=60.0)
    try:
        kids = [p for p in psutil.Process(sim.proc.pid).children() if "rosflight_sil" in " ".join(p.cmdline())]
        assert len(kids) == 1, [p.cmdline() for p in psutil.Process(sim.proc.pid).children()]
        sil = kids[0]
        assert sil.is_running()
        sim.proc.send_signal(signal.SIGKILL)
        sim.proc.wait(10)
        end = time.monotonic() + 5.0
        while time.monotonic() < end and sil.is_running() and sil.status() != psutil.STATUS_ZOMBIE:
            time.sleep(0.05)
        assert not sil.is_running() or sil.status() == psutil.STATUS_ZOMBIE, "rosflight_sil outlived sim_link"
    finally:
        if sim.proc.poll() is None:
            sim.proc.kill()
