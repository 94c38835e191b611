"""sim_link with the ROSflight firmware as its autopilot (issue 12 item 3).

Physics, disturbances, trajectory, faults and ground truth are sim_link's
(:class:`sim_link.core.Sim`); the Python attitude PID + mixer is replaced by
``rosflight_sil`` (started and stopped here). Per IMU tick k (t_k = k * 2500 us):

1. sensors of t_k (sim_link.sensors: specific force + gyro in body FRD, baro,
   mag, battery, RC) -> STEP(t_k); the firmware estimates, runs its PID (+ the
   held offset) and mixer; the REPLY's motor outputs [0..1] become sim_link's
   per-motor commands (fraction of thrust_max_n: thrust linear in the PWM
   output, then sim_link's first-order motor lag) for [t_k, t_k+1);
2. the firmware's MAVLink output of that step (CONTROL_REPORT time_usec = t_k,
   ...) is RELAYED whole-frame to the companion link (tx faults apply);
3. lockstep: wait for the companion's TORQUE_OFFSET(time_usec = t_k) (matched
   on arrival, like sim_link.server) or the lockstep timeout. Link model
   ``ideal``: relay what the rx faults let through to the SIL and POLL until
   REPLY.last_offset_time_usec == t_k (applied at the next control step).
   Any other link model (sim_link.linkmodel): every companion frame gets its
   arrival time at the FCU r; the board reads it in its main loop, after the
   control step it arrived during, so it acts from the first control step
   strictly after r. The relay sends it to the SIL just before that step's
   STEP, which the SIL reads MAVLink input before (sil_main.cpp);
4. physics integrates to t_k+1; sim_link's outer loop (sim_link.autopilot's
   position/velocity cascade, the same code the Python backend flies) computes
   the attitude target of t_k+1 and sends it as OFFBOARD_CONTROL (mode
   ROLL_PITCH_YAWRATE_THROTTLE) from its own UDP socket ("REEF Control"),
   which the SIL reads before the next STEP.

Before t = 0 the vehicle sits in a jig at its initial pose (physics frozen,
IMU at rest): the firmware boots, calibrates the accelerometer
(ROSFLIGHT_CMD ACCEL_CALIBRATION; a tilted initial pose is shown to it level
for that, then as it is until the estimate has converged to it), its
estimator initialises, it is armed
with the RC arm switch, offboard commands start and the RC throttle is raised
(TAKE_MIN_THR: throttle = min(RC, offboard)); then the jig releases the
vehicle in hover. The FCU clock at release is ``fcu_epoch_us``.
"""

from __future__ import annotations

import asyncio
import csv
import ctypes
import dataclasses
import heapq
import math
import os
import signal
import socket
import struct
import subprocess
import sys
import threading
import time

from sim_link import sensors
from sim_link.attitude import euler_to_quat
from sim_link.linkmodel import LinkModel, due, for_run
from sim_link.rosflight import dialect, locate
from sim_link.rosflight.sim_protocol import (BARO_VALID, BATTERY_VALID, MAG_VALID, RC_VALID, SimClient, Step)

IMU_US = 2500  # 400 Hz: ROSflight's IMU/control rate; one STEP per control step
PHYSICS_HZ = 2000.0  # integer multiple of 400 Hz (sim_link's 1000 Hz is not)
# Firmware params the vehicle needs (README "Arming, RC and offboard"): quad-X
# mixer, a valid failsafe throttle, 8 RC channels, arm switch on channel 5
# (index 4), the attitude override switch on channel 6 (index 5) and the
# throttle override switch on channel 7 (index 6), so neither collides with the
# arm switch and a pilot's attitude takeover (fault rc_channel, channel 5)
# leaves the throttle to the outer loop.
PRESETS = {
    "PRIMARY_MIXER": 2, "FAILSAFE_THR": 0.3, "RC_NUM_CHN": 8, "RC_ARM_CHN": 4,
    "RC_THR_OVRD_CHN": 6, "RC_ATT_OVRD_CHN": 5,
}
RC_MAX_THR_DEFAULT = 0.7  # ROSflight's RC_MAX_THR: throttle 1.0 -> 0.7 per motor
YAW_P_PER_S = 2.0  # REEF-side yaw loop: yaw-rate command per rad of yaw error [1/s]
# ROSflight quad-X output i -> sim_link motor (sim_link numbers PX4-style:
# 0 FR CCW, 1 RL CCW, 2 FL CW, 3 RR CW; ROSflight's mixer: 0 FR, 1 RR, 2 RL, 3 FL).
FW_TO_SIM = (0, 2, 3, 1)  # sim motor j takes firmware output FW_TO_SIM[j]
# The frame the companion steps on (dnacd.link.rosflight emits its sample on it): the
# link model's sample, whose arrival starts the companion's step (sim_link.linkmodel).
SAMPLE_MESSAGE = "CONTROL_REPORT"
TORQUE_SCALE = 1e-4  # CONTROL_REPORT torque_* [normalized torque per count] (rosflight_dnac.xml)
# CONTROL_REPORT.gated / REPLY.gated (DNAC_OFFSET_GATE)
GATE_NAMES = ("applied", "disabled", "bad_param", "disarmed", "failsafe", "kill_switch", "osc_guard",
              "rc_override", "not_offboard", "not_angle", "no_offset")
ERR_NAMES = {0x01: "invalid_mixer", 0x04: "rc_lost", 0x08: "unhealthy_estimator",
             0x20: "uncalibrated_imu", 0x80: "invalid_failsafe"}

RX_LOG_COLUMNS = (
    "wall_time_s", "sim_t_s", "fcu_time_usec", "time_usec", "control0", "control1",
    "group_mlx", "src_system", "src_component", "target_system", "target_component",
    "accepted", "reason",
)


JIG_CATCH_UP_S = 2.0  # longest wall wait for the companion after the jig [s]
# A tilted start: the jig shows the firmware a level vehicle for this many IMU
# samples (its ACCEL_CALIBRATION takes 1000 from the command, sent before the
# first; a margin for the start), then the initial pose until the estimate is
# within this of it on roll and pitch [rad].
JIG_CALIBRATION_STEPS = 1100
JIG_ESTIMATE_TOL_RAD = 0.002


class BackendError(RuntimeError):
    """The firmware is missing or did not come up."""


_PR_SET_PDEATHSIG = 1  # prctl(2)'s option number (linux/prctl.h)


def _die_with_parent():
    """A preexec_fn for the SIL: the kernel sends it SIGKILL when sim_link dies.

    Why: rosflight_sil waits on its sim port forever; a sim_link killed hard
    (SIGKILL, an OOM kill, a timed-out test) otherwise leaves it running,
    orphaned. Linux only (PR_SET_PDEATHSIG); elsewhere None (no such rule).
    The libc call is looked up here, before the fork: the child only calls it."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None
    parent = os.getpid()

    def arm() -> None:
        prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)
        if os.getppid() != parent:  # sim_link died before the rule was set
            os._exit(1)

    return arm


class SilProcess:
    """rosflight_sil with presets; ports from its start-up lines. The SIL dies
    with the process that started it (:func:`_die_with_parent`)."""

    def __init__(self, params: dict, binary=None, log=None) -> None:
        binary = binary or locate.sil_binary()
        if binary is None:
            raise BackendError(f"rosflight_sil not available: {locate.reason()}")
        args = [str(binary), "--mavlink-udp", "0", "--sim-port", "0"]
        for k, v in params.items():
            args += ["--param", f"{k}={v}"]
        self.proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                                     preexec_fn=_die_with_parent())
        self.ports: dict[str, int] = {}
        ready = False
        deadline = time.monotonic() + 10.0
        while not ready and time.monotonic() < deadline:
            line = self.proc.stdout.readline()
            if not line:
                raise BackendError(f"rosflight_sil exited during start-up (rc {self.proc.poll()})")
            w = line.split()
            if w[:2] == ["ROSFLIGHT_SIL", "MAVLINK"]:
                self.ports["mavlink"] = int(w[3].rsplit(":", 1)[1])
            elif w[:2] == ["ROSFLIGHT_SIL", "SIM"]:
                self.ports["sim"] = int(w[3].rsplit(":", 1)[1])
            elif w[:2] == ["ROSFLIGHT_SIL", "READY"]:
                ready = True
        if not ready:
            self.stop()
            raise BackendError("rosflight_sil did not print READY within 10 s")
        # Later lines (PEER ..., RESET_REQUESTED) are drained by a thread: closing
        # the pipe would kill the SIL with SIGPIPE at its next print.
        self.lines: list[str] = []
        threading.Thread(target=self._read_lines, daemon=True).start()
        self.sim = SimClient(self.ports["sim"], timeout=5.0)

    def _read_lines(self) -> None:
        for line in self.proc.stdout:
            if len(self.lines) < 100:
                self.lines.append(line.rstrip())

    def stop(self) -> None:
        try:
            if getattr(self, "sim", None) is not None:
                self.sim.quit()
            self.proc.wait(timeout=5)
        except Exception:  # noqa: BLE001 - make sure it is gone
            self.proc.kill()
            self.proc.wait()
        if getattr(self, "sim", None) is not None:
            self.sim.close()
            self.sim = None


def _udp(rcvbuf: int = 1 << 22) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
    s.bind(("127.0.0.1", 0))
    s.setblocking(False)
    return s


def _drain(sock: socket.socket) -> list[bytes]:
    out = []
    while True:
        try:
            out.append(sock.recv(65536))
        except BlockingIOError:
            return out


class RosflightLink:
    """Drop-in for sim_link.server.VehicleLink (same start/run/request_stop/close
    contract and summary keys, plus the firmware's ``fw_*`` counters)."""

    def __init__(self, sim, scenario, faults, opts, fw_params: dict | None = None) -> None:
        self.vehicle_lost: dict | None = None  # {"t_s", "reason"} once Sim.lost() says so
        self.would_have_crashed: dict | None = None  # {"t_s", "reason"}: the first Sim.crash()
        from sim_link.transports import make_transport

        self.sim, self.scn, self.faults, self.opts = sim, scenario, faults, opts
        self.log = opts.log or (lambda line: print(line, file=sys.stderr, flush=True))
        if int(round(sim.tick_s * 1e6)) != IMU_US:
            raise BackendError(f"Sim tick {sim.tick_s} s: the rosflight backend needs {IMU_US} us (make_sim())")
        if sim.ap.p.offset_wiring != "roll,pitch":  # the firmware adds the offsets itself
            raise BackendError(f"[autopilot] offset_wiring={sim.ap.p.offset_wiring!r}: the python backend's "
                               "fault only; the rosflight backend applies offsets as its firmware does")
        # presets < vehicle [rosflight] < scenario [autopilot] rosflight_params < CLI --fw-param
        self.params = {**PRESETS, **(sim.vp.rosflight or {}),
                       **dict(getattr(scenario, "rosflight_params", {}) or {}), **(fw_params or {})}
        self.rc_max_thr = float(self.params.get("RC_MAX_THR", RC_MAX_THR_DEFAULT))
        dur = opts.duration_s if opts.duration_s is not None else scenario.duration_s
        self.duration_s = math.inf if dur is None else float(dur)
        self.mav = dialect.load_dialect()
        self._enc = self.mav.MAVLink(None, srcSystem=1, srcComponent=1)  # heartbeats while holding
        self._reef = self.mav.MAVLink(None, srcSystem=255, srcComponent=1)  # REEF Control's encoder
        self._fw_parser = self.mav.MAVLink(None)
        self._fw_parser.robust_parsing = True
        self.transport = make_transport(opts.endpoint, self._on_data)
        self._peer_parsers: dict = {}
        self.sil: SilProcess | None = None
        self.relay_sock = self.reef_sock = None
        self.fcu_epoch_us = IMU_US  # the SIL takes the first STEP at t > 0
        self.t_us = 0  # sim time since release [us]
        self._tx_heap: list = []
        self._rx_heap: list = []
        self._seq = 0
        self.model = for_run(opts.link_model, opts.lockstep, opts.seed, IMU_US)
        self._sample_wall: dict[int, float] = {}  # SAMPLE_MESSAGE time_usec -> wall time sent [s] (live compute)
        self._applied_usec = -1  # the offset (its time_usec) the last control step used
        self._in_jig = False  # sim time frozen at 0 in the jig: its frames bypass the link model
        self._t0_wall: float | None = None  # real time: loop time of sim time 0 [s]
        self._awaited: int | None = None
        self._wake: asyncio.Future | None = None
        self._peer_heard = False
        self._stop = False
        self.stopped_by = "duration"
        self.reply = None
        self.tr = None  # CONTROL_REPORT of the current tick (torques packed at TORQUE_SCALE)
        self.fw_status = None  # the firmware's last OFFSET_STATUS
        self.att_est = (0.0, 0.0, 0.0)
        self.last_offset = (0.0, 0.0)
        self.last_offset_usec = -1
        self._err2 = 0.0
        self._offboard = (0.0, 0.0, 0.0, 0.0)  # roll [rad], pitch [rad], yaw rate [rad/s], throttle [0..1]
        self.rc = [1500, 1500, 1000, 1500, 1000, 1000, 1000, 1000]
        self.c = {k: 0 for k in (
            "ticks", "offsets_rx", "offsets_forwarded", "lockstep_waits", "lockstep_timeouts", "rx_messages",
            "rx_bad_frames", "tx_frames", "tx_lost_silent", "rx_lost_silent", "overruns", "polls",
            "offboard_sent", "peer_heartbeats", "jig_offsets_dropped")}
        self._truth = None
        self._rxlog = self._rxlog_f = None
        self._pending_log: list = []

    # ------------------------------------------------------------ time
    @property
    def t_s(self) -> float:
        return self.t_us / 1e6

    @property
    def fcu_us(self) -> int:
        return self.fcu_epoch_us + self.t_us

    # ------------------------------------------------------------ companion side
    def _on_data(self, data: bytes, peer) -> None:
        p = self._peer_parsers.get(peer)
        if p is None:
            p = self._peer_parsers[peer] = self.mav.MAVLink(None)
            p.robust_parsing = True
        try:
            msgs = p.parse_buffer(data) or []
        except Exception:  # noqa: BLE001 - bad input must never stop the vehicle
            msgs = []
        items = []
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                self.c["rx_bad_frames"] += 1
                continue
            self.c["rx_messages"] += 1
            name = m.get_type()
            if name == "HEARTBEAT":
                self.c["peer_heartbeats"] += 1
            elif name == "TORQUE_OFFSET":
                self.c["offsets_rx"] += 1
                if self._awaited is not None and m.time_usec == self._awaited:
                    self._awaited = None
                    self._wakeup("answer")
            items.append((self._arrival(m), bytes(m.get_msgbuf()), m))
        if not items:
            return
        if not self._peer_heard:
            self._peer_heard = True
            self._wakeup("peer")
        if self.faults.silent(self.t_s):
            self.c["rx_lost_silent"] += len(items)
            return
        for it in self.faults.packets(self.t_s, "rx", items):
            self._seq += 1
            heapq.heappush(self._rx_heap, (it[0], self._seq, it[1], it[2]))

    def _arrival(self, m) -> float:
        """A companion frame's arrival time at the FCU [s] (the link model; ideal: now)."""
        if self._in_jig:
            return self.t_s  # answers to the jig's samples, all at t = 0: not a link backlog
        ans = live = None
        if m.get_type() == "TORQUE_OFFSET":
            ans = int(m.time_usec)
            w = self._sample_wall.get(ans)
            if w is not None:
                live = time.monotonic() - w  # compute=live in lockstep (real time: the model uses t_s)
        return self.model.companion_send(self._sim_now_s(), bytes(m.get_msgbuf()), ans, live)

    def _sim_now_s(self) -> float:
        """Real time with a link model: the sim time of this instant, within the current step [s]."""
        if self.opts.lockstep or self.model.ideal or self._t0_wall is None:
            return self.t_s
        t = (asyncio.get_running_loop().time() - self._t0_wall) * max(1e-6, self.opts.speed)
        return min(max(self.t_s, t), self.t_s + IMU_US / 1e6)

    def _release_rx(self, before_step: bool = False) -> int:
        """Relay companion frames due now to the SIL; returns how many TORQUE_OFFSETs.

        Ideal link: frames due at or before t_k. Link model, just before the
        STEP of t_k: frames that arrived strictly before t_k (one that arrives
        with the control step is read after it, as on the board)."""
        after = before_step and not self.model.ideal  # the board reads after its control step
        t = self.t_s
        silent = self.faults.silent(self.t_s)
        n_off = 0
        while self._rx_heap and due(self._rx_heap[0][0], t, reads_after_control=after):
            _, _, frame, msg = heapq.heappop(self._rx_heap)
            if silent:
                self.c["rx_lost_silent"] += 1
                continue
            # Whole frames as received (a corrupted one too: the firmware's CRC check rejects it).
            self.relay_sock.sendto(frame, self.sil_mav_addr)
            if msg is not None and msg.get_type() == "TORQUE_OFFSET":
                n_off += 1
                self.c["offsets_forwarded"] += 1
                self._pending_log.append(msg)
        return n_off

    # ------------------------------------------------------------ firmware side
    def _pump_fw(self) -> None:
        """Read the firmware's output (queued before its REPLY), queue it for the companion."""
        t = self.t_s
        for data in _drain(self.relay_sock):
            for m in self._fw_parser.parse_buffer(data) or []:
                name = m.get_type()
                if name == "BAD_DATA":
                    continue
                if name == "CONTROL_REPORT":
                    self.tr = m
                elif name == "OFFSET_STATUS":
                    self.fw_status = m
                elif name == "ATTITUDE_QUATERNION":
                    self.att_est = sensors.euler_from_quat(m.q1, m.q2, m.q3, m.q4)
                frame = bytes(m.get_msgbuf())
                # The sample the companion steps on (dnacd.link.rosflight): the link model times it.
                su = int(m.time_usec) if name == SAMPLE_MESSAGE else None
                for it in self.faults.packets(t, "tx", [(t, frame, name)]):
                    self._seq += 1
                    heapq.heappush(self._tx_heap, (it[0], self._seq, it[1], su))
        _drain(self.reef_sock)  # REEF Control needs none of the streams

    def _release_tx(self) -> None:
        t = self.t_s + 1e-9
        silent = self.faults.silent(self.t_s)
        out, samples = [], []
        while self._tx_heap and self._tx_heap[0][0] <= t:
            _, _, frame, su = heapq.heappop(self._tx_heap)
            if silent:
                self.c["tx_lost_silent"] += 1
            else:
                out.append(frame)
                samples.append(su)
        if out and self.transport.has_peer() and not self._in_jig:
            # On the modelled wire in send order; a frame the FCU's full buffer drops is not sent.
            arr = self.model.fcu_send(self.t_s, out, samples)
            out = [f for f, a in zip(out, arr) if a is not None]
            now = time.monotonic()
            for su, a in zip(samples, arr):
                if su is not None and a is not None:
                    self._sample_wall[su] = now
                    if len(self._sample_wall) > LinkModel.KEEP_SAMPLES:
                        self._sample_wall.pop(next(iter(self._sample_wall)))
        if out and self.transport.has_peer():
            self.transport.send_batch(out)
            self.c["tx_frames"] += len(out)

    def _sensors(self, jig: bool, q_shown=None) -> Step:
        """The IMU sample of this step; ``q_shown``: the attitude the jig shows the
        IMU instead of the vehicle's (a tilted start's level calibration)."""
        sim = self.sim
        ph = sim.phys
        g = sim.vp.gravity_mps2
        acc = (0.0, 0.0, 0.0) if jig else ph.last_acc_ned
        gyro = sim.sensed_gyro if not jig else tuple(sim.gyro_noise)
        q = ph.quat if q_shown is None else q_shown
        v, i = sensors.battery(sum(ph.motor_thrust_n))
        return Step(
            time_us=self.fcu_us, accel=sensors.specific_force_body(q, acc, g), gyro=gyro,
            baro_pressure=sensors.baro_pressure_pa(ph.pos_ned[2]), mag=sensors.mag_body(q),
            battery_voltage=v, battery_current=i, rc=tuple(self.faults.rc(self.t_s, list(self.rc))),
            flags=RC_VALID | BARO_VALID | MAG_VALID | BATTERY_VALID)

    def _step(self, jig: bool = False, q_shown=None):
        self.reply = self.sil.sim.step(self._sensors(jig, q_shown))
        self._pump_fw()
        return self.reply

    def _poll(self):
        self.c["polls"] += 1
        self.reply = self.sil.sim.poll()
        self._pump_fw()
        return self.reply

    def _note_applied(self) -> None:
        """After a control step: a new offset it used is one applied (sample -> applied delay)."""
        u = int(self.reply.last_offset_time_usec)
        if u != self._applied_usec:
            if u >= self.fcu_epoch_us:  # one answering a jig sample (before the release) is no delay
                self.model.applied(self.fcu_us, u)
            self._applied_usec = u

    def _send_offboard(self) -> None:
        """REEF Control: the outer loop's target of this tick as OFFBOARD_CONTROL."""
        ap, sim = self.sim.ap, self.sim
        roll_d, pitch_d, yaw_d = ap.att_target
        yaw = sim.phys.euler()[2]  # REEF's yaw from motion capture (truth)
        e = (yaw_d - yaw + math.pi) % (2 * math.pi) - math.pi
        yaw_rate = ap.rate_target[2] + YAW_P_PER_S * e
        throttle = min(1.0, max(0.0, ap.thrust_norm / self.rc_max_thr))
        self._offboard = (roll_d, pitch_d, yaw_rate, throttle)
        u = [0.0, 0.0, throttle, roll_d, pitch_d, yaw_rate, 0.0, 0.0, 0.0, 0.0]
        ignore = 0x3C0  # IGNORE_VALUE6..9: aux channels not commanded
        msg = self._reef.offboard_control_encode(self.mav.MODE_ROLL_PITCH_YAWRATE_THROTTLE, ignore, u)
        self.reef_sock.sendto(msg.pack(self._reef), self.sil_mav_addr)
        self.c["offboard_sent"] += 1

    def _send_param_sets(self) -> None:
        """Fault param_set: PARAM_SET from the ground station's socket (read by the SIL before the next STEP)."""
        for name, value, kind in self.faults.param_sets(self.t_s):
            if kind == "int":  # ROSflight's PARAM_SET carries an int32's bits in the float field
                value, ptype = struct.unpack("<f", struct.pack("<i", int(value)))[0], self.mav.MAV_PARAM_TYPE_INT32
            else:
                ptype = self.mav.MAV_PARAM_TYPE_REAL32
            msg = self._reef.param_set_encode(1, 250, name.encode(), float(value), ptype)
            self.reef_sock.sendto(msg.pack(self._reef), self.sil_mav_addr)
            self.log(f"sim_link: t={self.t_s:.4f}s PARAM_SET {name} = {value if kind == 'float' else int(value)}")

    def _apply_motors(self) -> None:
        m = self.reply.motors
        self.sim.set_motor_commands(m[j] for j in FW_TO_SIM)

    # ------------------------------------------------------------ jig (before t = 0)
    def _errors(self, code: int) -> str:
        return "+".join(n for b, n in ERR_NAMES.items() if code & b) or hex(code)

    def _preflight(self) -> None:
        """Boot, calibrate, arm, offboard, throttle up: all in the jig, physics frozen."""
        self._in_jig = True
        try:
            self._preflight_jig()
        finally:
            self._in_jig = False

    def _preflight_jig(self) -> None:
        hb = self._reef.heartbeat_encode(6, 8, 0, 0, 0)
        for s in (self.relay_sock, self.reef_sock):  # both become SIL peers
            s.sendto(hb.pack(self._reef), self.sil_mav_addr)
        self._step(jig=True)
        self.reef_sock.sendto(self._reef.rosflight_cmd_encode(self.mav.ROSFLIGHT_CMD_ACCEL_CALIBRATION)
                              .pack(self._reef), self.sil_mav_addr)
        n = 0
        # A tilted start (the step test's upset): the accelerometer calibration
        # takes whatever it sees as level, so the jig holds the vehicle level for
        # it, then at its initial pose until the estimator has converged there.
        roll0, pitch0, yaw0 = self.sim.phys.euler()
        tilted = abs(roll0) > 1e-9 or abs(pitch0) > 1e-9
        level = euler_to_quat(0.0, 0.0, yaw0)  # the pose shown to the calibration
        # 1000 samples of calibration; FILT_INIT_T (3 s) of estimator start-up.
        while n < 1400 or (self.reply.error_codes & ~0x00):
            self.fcu_epoch_us += IMU_US
            self._step(jig=True, q_shown=level if tilted and n < JIG_CALIBRATION_STEPS else None)
            n += 1
            self._release_tx()
            if n > 4000:
                raise BackendError(f"firmware not ready in the jig: {self._errors(self.reply.error_codes)}")
        if tilted:
            n0 = n
            while max(abs(self.att_est[0] - roll0), abs(self.att_est[1] - pitch0)) > JIG_ESTIMATE_TOL_RAD:
                self.fcu_epoch_us += IMU_US
                self._step(jig=True)
                n += 1
                self._release_tx()
                if n - n0 > 4000:
                    raise BackendError(f"the estimator did not converge to the initial pose in the jig: estimate "
                                       f"roll {self.att_est[0]:.4f} pitch {self.att_est[1]:.4f} rad, pose roll "
                                       f"{roll0:.4f} pitch {pitch0:.4f} rad")
            self.log(f"sim_link: the estimate reached the tilted initial pose {(n - n0) * IMU_US / 1e6:.2f} s "
                     f"after the level calibration")
        self.rc[4] = 2000  # arm switch
        while not self.reply.armed:
            self.fcu_epoch_us += IMU_US
            self._step(jig=True)
            n += 1
            if n > 6000:
                raise BackendError(f"firmware did not arm: {self._errors(self.reply.error_codes)}")
        self._send_offboard()
        self.rc[2] = 2000  # throttle stick up: offboard throttle is the minimum (TAKE_MIN_THR)
        # until the offboard throttle reaches the motors (RC frames come at 50 Hz): 0.2,
        # or half the hover command on a vehicle that hovers below 0.4 (quad_racer: 0.15)
        applied = min(0.2, 0.5 * self.sim.ap.thrust_norm)
        for _ in range(100):
            self.fcu_epoch_us += IMU_US
            self._send_offboard()
            self._step(jig=True)
            m = self.reply.motors
            # (a tilted start's attitude error drives one motor pair to idle: there the mean is the throttle)
            if (sum(m) / len(m) if tilted else min(m)) > applied:
                break
        else:
            raise BackendError(f"offboard throttle not applied in the jig: motors {self.reply.motors}")
        self.fcu_epoch_us += IMU_US
        self.log(f"sim_link: rosflight armed in the jig after {n * IMU_US / 1e6:.2f} s FCU time; release at "
                 f"fcu {self.fcu_epoch_us} us, motors {[round(x, 3) for x in self.reply.motors]}")

    # ------------------------------------------------------------ loop
    def _wakeup(self, why: str) -> None:
        w = self._wake
        if w is not None and not w.done():
            w.set_result(why)

    async def _wait(self, delay_s: float) -> str:
        loop = asyncio.get_running_loop()
        self._wake = loop.create_future()
        h = loop.call_later(max(0.0, delay_s), self._wakeup, "time")
        try:
            return await self._wake
        finally:
            h.cancel()
            self._wake = None

    def request_stop(self) -> None:
        self._stop = True
        self.stopped_by = "signal"
        self._wakeup("stop")

    async def start(self) -> str:
        await self.transport.open()
        self.sil = SilProcess(self.params)
        self.sil_mav_addr = ("127.0.0.1", self.sil.ports["mavlink"])
        self.relay_sock, self.reef_sock = _udp(), _udp()
        if self.opts.truth_path:
            from sim_link.truth import TruthWriter

            self._truth = TruthWriter(self.opts.truth_path)
        if self.opts.rx_log_path:
            self._rxlog_f = open(self.opts.rx_log_path, "w", newline="", buffering=1)
            self._rxlog = csv.writer(self._rxlog_f)
            self._rxlog.writerow(RX_LOG_COLUMNS)
        return self.transport.endpoint

    def _log_offsets(self, before) -> None:
        if not self._pending_log:
            return
        gained = self.reply.accepted - before
        for k, m in enumerate(self._pending_log):
            ok = k < gained
            if ok:
                self.last_offset = (float(m.roll), float(m.pitch))
                self.last_offset_usec = int(m.time_usec)
            if self._rxlog is not None:
                self._rxlog.writerow((f"{time.time():.6f}", f"{self.t_s:.6f}", self.fcu_us, m.time_usec,
                                      repr(float(m.roll)), repr(float(m.pitch)), "", m.get_srcSystem(),
                                      m.get_srcComponent(), m.target_system, m.target_component, int(ok),
                                      "" if ok else "fcu_rejected"))
        self._pending_log.clear()

    def _truth_row(self) -> None:
        tr, r = self.tr, self.reply
        roll_t, pitch_t, _, thr = self._offboard
        err_r, err_p = roll_t - self.sim.phys.euler()[0], pitch_t - self.sim.phys.euler()[1]
        self._err2 += err_r * err_r + err_p * err_p
        if self._truth is None:
            return
        row = dict(self.sim.truth())
        tot = ((tr.torque_roll * TORQUE_SCALE, tr.torque_pitch * TORQUE_SCALE, tr.torque_yaw * TORQUE_SCALE)
               if tr is not None else (0.0, 0.0, 0.0))
        off = (r.offset_roll, r.offset_pitch)
        row.update(
            roll_est=self.att_est[0], pitch_est=self.att_est[1], yaw_est=self.att_est[2],
            roll_target=roll_t, pitch_target=pitch_t, yaw_target=self.sim.ap.att_target[2],
            thrust_target=thr * self.rc_max_thr,
            tau_pid_roll=tot[0] - off[0], tau_pid_pitch=tot[1] - off[1], tau_pid_yaw=tot[2],
            tau_total_roll=tot[0], tau_total_pitch=tot[1], tau_total_yaw=tot[2],
            offset_rx_roll=self.last_offset[0], offset_rx_pitch=self.last_offset[1],
            offset_rx_age_s=min(1e9, (self.fcu_us - self.last_offset_usec) / 1e6) if self.last_offset_usec >= 0 else 1e9,
            offset_applied_roll=off[0], offset_applied_pitch=off[1],
            offsets_received=r.accepted, armed=int(r.armed),
        )
        row.update(
            fcu_time_usec=self.fcu_us, offset_rx_count=r.accepted, offset_rx_time_usec=self.last_offset_usec,
            faults_active=self.faults.active_mask(self.t_s), lockstep_timeouts=self.c["lockstep_timeouts"],
            fw_timed_out=r.timed_out, fw_clamped=r.clamped, fw_failsafe=int(r.failsafe), fw_gated=r.gated,
        )
        self._truth.write(row)

    async def _wait_first_peer(self) -> None:
        while not self._peer_heard and not self._stop:
            if self.transport.has_peer():
                self.transport.send_batch([self._enc.heartbeat_encode(2, 12, 0, 0, 3).pack(self._enc)])
            await self._wait(1.0)

    async def run(self) -> dict:
        opts = self.opts
        loop = asyncio.get_running_loop()
        if opts.lockstep:
            await self._wait_first_peer()
        try:
            self._preflight()
            if opts.lockstep and self._peer_heard:
                # The jig ran without the event loop: let the companion catch up on the jig's
                # frames before the first control step, or the release tick's frames can land
                # in its full receive buffer and be lost (seen: a whole lockstep timeout).
                self._in_jig = True  # still the jig's frames and their answers: not on the modelled wire
                self._release_tx()
                self._awaited = self.fcu_epoch_us - IMU_US  # the last jig tick
                await self._wait(JIG_CATCH_UP_S)
                self._awaited = None
                self._in_jig = False
            # The companion's answers to the jig's samples are dropped, not relayed: which of
            # them survive its socket buffer (the jig does not wait for it) would decide when
            # the firmware's offset engages (its ramp starts at the first accepted offset),
            # and a lockstep flight must not depend on that. The first offset the firmware
            # sees answers the release tick's sample.
            kept = [it for it in self._rx_heap if it[3] is None or it[3].get_type() != "TORQUE_OFFSET"]
            self.c["jig_offsets_dropped"] = len(self._rx_heap) - len(kept)
            self._rx_heap = kept
            heapq.heapify(self._rx_heap)
            wall0 = time.monotonic()
            self._t0_wall = loop.time()
            timeout_s = opts.lockstep_timeout_ms / 1000.0
            speed = max(1e-6, opts.speed)
            end_us = math.inf if math.isinf(self.duration_s) else int(round(self.duration_s * 1e6))
            next_progress = opts.progress_every_s
            while not self._stop and self.t_us < end_us:
                tick_usec = self.fcu_us
                before = self.reply.accepted
                self._release_rx(before_step=True)  # frames due before this control step
                self._step()  # control step at t_k on the sensors of t_k
                self._note_applied()
                self._release_tx()
                if opts.lockstep and self._peer_heard:
                    if self.reply.last_offset_time_usec != tick_usec:
                        self.c["lockstep_waits"] += 1
                        self._awaited = tick_usec
                        # it may already be here (a fast companion): _on_data runs only in the loop
                        why = await self._wait(timeout_s) if self._awaited is not None else "answer"
                        if why == "time":
                            self.c["lockstep_timeouts"] += 1
                        self._awaited = None
                        # The link model relays it before the step it reaches (next loop).
                        if self.model.ideal and self._release_rx():
                            for _ in range(3):
                                if self._poll().last_offset_time_usec == tick_usec:
                                    break
                                await asyncio.sleep(0)
                            self._release_tx()
                elif not opts.lockstep:
                    deadline = self._t0_wall + (self.t_us + IMU_US) / 1e6 / speed
                    now = loop.time()
                    if deadline - now < -0.5:
                        self.c["overruns"] += 1
                        self._t0_wall = now - (self.t_us + IMU_US) / 1e6 / speed
                    elif deadline > now:
                        await self._wait(deadline - now)
                    else:
                        self.c["overruns"] += 1
                        await asyncio.sleep(0)  # let the transport deliver
                self._log_offsets(before)
                self._truth_row()
                self._apply_motors()
                self.sim.advance(self.sim.tick_s)
                self.t_us += IMU_US
                self.c["ticks"] += 1
                why = self.sim.lost()
                if why is not None:
                    self.vehicle_lost = {"t_s": round(self.t_s, 6), "reason": why}
                    self.log(f"sim_link: vehicle lost at t={self.t_s:.3f}s: {why}; the flight ends")
                    break
                if self.would_have_crashed is None:
                    crash = self.sim.crash()
                    if crash is not None:  # the flight goes on: reported, not ended
                        self.would_have_crashed = {"t_s": round(self.t_s, 6), "reason": crash}
                        self.log(f"sim_link: the vehicle would have crashed at t={self.t_s:.3f}s: {crash}")
                self._send_offboard()
                self._send_param_sets()
                if self.t_s + 1e-9 >= next_progress:
                    next_progress += opts.progress_every_s
                    r = self.reply
                    self.log(f"sim_link: t={self.t_s:.1f}s wall={time.monotonic() - wall0:.1f}s "
                             f"offsets_rx={self.c['offsets_rx']} fw_accepted={r.accepted} "
                             f"lockstep_timeouts={self.c['lockstep_timeouts']}")
            wall = time.monotonic() - wall0
        finally:
            self.close()
        return self.summary(wall)

    def summary(self, wall_s: float) -> dict:
        r = self.reply
        ticks = self.c["ticks"]
        return {
            "scenario": self.scn.name, "autopilot": "rosflight", "endpoint": self.transport.endpoint,
            "lockstep": self.opts.lockstep, "seed": self.opts.seed, "ticks": ticks,
            "sim_s": round(self.t_s, 6), "wall_s": round(wall_s, 3),
            "speed_x": round(self.t_s / wall_s, 3) if wall_s > 0 else None,
            "offsets_rx": self.c["offsets_rx"], "offsets_forwarded": self.c["offsets_forwarded"],
            "offsets_accepted": r.accepted if r else 0,
            "fw_accepted": r.accepted if r else 0, "fw_clamped": r.clamped if r else 0,
            "fw_timed_out": r.timed_out if r else 0, "fw_rejected": r.rejected if r else 0,
            "fw_armed": bool(r.armed) if r else False, "fw_failsafe": bool(r.failsafe) if r else False,
            "fw_error_codes": r.error_codes if r else None, "fcu_epoch_us": self.fcu_epoch_us,
            **self._fw_offset_summary(),
            "lockstep_waits": self.c["lockstep_waits"], "lockstep_timeouts": self.c["lockstep_timeouts"],
            "att_rms_deg": (round(math.degrees(math.sqrt(self._err2 / ticks)), 4)
                            if ticks and math.isfinite(self._err2) else None),
            "vehicle_lost": self.vehicle_lost, "would_have_crashed": self.would_have_crashed,
            "link_model": self.model.summary(),
            "tx_frames": self.c["tx_frames"], "tx_lost_silent": self.c["tx_lost_silent"],
            "rx_messages": self.c["rx_messages"], "rx_bad_frames": self.c["rx_bad_frames"],
            "rx_lost_silent": self.c["rx_lost_silent"], "peer_heartbeats": self.c["peer_heartbeats"],
            "offboard_sent": self.c["offboard_sent"], "polls": self.c["polls"], "overruns": self.c["overruns"],
            "jig_offsets_dropped": self.c["jig_offsets_dropped"],
            "transport": dict(self.transport.stats), "fw_params": dict(self.params),
            "faults": [f.describe() for f in self.faults.faults], "stopped_by": self.stopped_by,
        }

    def _fw_offset_summary(self) -> dict:
        """The firmware's own account of the flight (its last OFFSET_STATUS and REPLY):
        the share of armed control steps with the offset applied, so a flight
        where every offset was rejected or gated cannot pass as a good one."""
        r, st = self.reply, self.fw_status
        out = {"fw_gated": GATE_NAMES[r.gated] if r and r.gated < len(GATE_NAMES) else (r.gated if r else None),
               "fw_param_errors": r.param_errors if r else None}
        if st is None:
            return {**out, "fw_steps_armed": None, "fw_steps_applied": None, "fw_applied_share": None}
        return {**out, "fw_steps_armed": st.steps_armed, "fw_steps_applied": st.steps_applied,
                "fw_applied_share": round(st.steps_applied / st.steps_armed, 4) if st.steps_armed else None,
                "fw_rejected_foreign": st.rejected_foreign, "fw_rejected_invalid": st.rejected_invalid,
                "fw_rejected_stale": st.rejected_stale, "fw_rejected_replay": st.rejected_replay,
                "fw_osc_trips": st.osc_trips}

    def close(self) -> None:
        self.transport.close()
        if self.sil is not None:
            self.sil.stop()
            self.sil = None
        for s in (self.relay_sock, self.reef_sock):
            if s is not None:
                s.close()
        self.relay_sock = self.reef_sock = None
        if self._truth is not None:
            self._truth.close()
            self._truth = None
        if self._rxlog_f is not None:
            self._rxlog_f.close()
            self._rxlog_f = self._rxlog = None


def make_sim(scn, seed=None):
    """A Sim whose tick is the firmware's IMU period (400 Hz control, 2 kHz physics)."""
    from sim_link.core import Sim

    scn = dataclasses.replace(scn, control_rate_hz=1e6 / IMU_US, physics_rate_hz=PHYSICS_HZ)
    return Sim(scn, seed=seed)


SUPPORTED_FAULTS = ("link_drop", "packet_loss", "latency", "duplicate", "reorder", "corrupt", "rc_channel",
                    "param_set")


def check_faults(faults) -> None:
    """The relay applies packet-level faults only (message-level ones need sim_link's own encoder)."""
    bad = [f.TYPE for f in faults.faults if f.TYPE not in SUPPORTED_FAULTS]
    if bad:
        raise ValueError(f"faults {bad} are not supported by the rosflight backend (supported: {SUPPORTED_FAULTS})")
