"""The daemon's core: samples in, commands out, no I/O.

:class:`DaemonCore` holds the vehicle state, the watchdog, the controller,
the stream requests, the counters and the status document. The shell
(dnacd/service/daemon.py) feeds it what the link decoded and the time, and
sends what it returns:

    core.on_sample(sample, now_s) -> [command, ...]   per decoded sample
    core.end_step(latency_ns)                         after the step's commands left
    core.tick(now_s) -> [command, ...]                when core.next_wake(now_s) is due
    core.link_state(up, now_s), core.operator_cut(reason, now_s) -> [command, ...]
    core.stop() -> [command, ...]                     the final zeros; nothing but zeros after

Samples and commands are dnacd/core/samples.py's. One ATTITUDE gives one
step: state update, watchdog decision, controller step, one Offset. Times:
``now_s`` is the companion's monotonic clock [s] (staleness, heartbeats);
the control law is timed by the FCU's clock carried in the samples. The core
can be stepped by hand (tests, fuzz, the hot-path bench) with no event loop.

``observer`` (optional) receives what telemetry logs: step, event, pose,
training (dnacd.telemetry.Telemetry has these methods); its failures never
reach the control step.
"""

from __future__ import annotations

import logging
import time

from dnacd.core.samples import (ATTITUDE, ATTITUDE_TARGET, LOCAL_POSITION, TORQUE, Attitude, AttitudeTarget, Beat,
                                FcuMode, Heartbeat, LocalPosition, Offset, StatusText, StreamAck, StreamRequest,
                                Torque)
from dnacd.control.health import Health
from dnacd.core.attitude import euler_to_quat
from dnacd.core.state import INVALID, OUT_OF_ORDER, REBOOT, VehicleState
from dnacd.core.streams import StreamRequests
from dnacd.core.watchdog import CUT, ENGAGED, Watchdog, WatchdogParams

log = logging.getLogger("dnacd.core")

_LAT_RING = 4096  # steps kept for the latency percentiles (power of two)
_TRAIN_WINDOWS = 64  # training-cycle windows kept for status
_CUT_LOG = 32  # cuts kept for status
# The longest sleep [s] the core asks for: bounds how late a stream request, a
# health poll or a stop is seen. Polling at a fixed rate instead cost ~4 % of a
# core idle at 500 Hz (docs/bench.md).
IDLE_WAKE_S = 0.05
# Wake this long [s] after a staleness deadline, so the strict "older than the
# timeout" test is already true when the timer fires.
_DEADLINE_SLACK_S = 0.0002
_HEARTBEAT_S = 1.0
_HEARTBEAT_US = int(_HEARTBEAT_S * 1e6)
_HEALTH_S = 0.1
_NONE: tuple = ()


class DaemonCore:
    """The control step and its bookkeeping for one autopilot.

    cfg: a validated dnacd.config.Config (streams, controller, watchdog,
    trainer); controller: built by name (dnacd.control contract); observer:
    see the module docstring; wall: the wall clock [unix s], only for the cut
    log's timestamps; request_streams: False when the autopilot's streams
    cannot be requested (their rates are its own).
    """

    def __init__(self, cfg, controller, *, observer=None, wall=time.time, request_streams: bool = True) -> None:
        self.controller = controller
        self.observer = observer
        self._wall = wall
        self.vstate = VehicleState(reboot_threshold_ms=cfg.watchdog.reboot_threshold_ms)
        self.wd = Watchdog(WatchdogParams.from_config(cfg.watchdog, cfg.trainer))
        self.authority_limit = float(cfg.controller.authority)
        # In lockstep the vehicle waits for the answer to each ATTITUDE: a cut daemon
        # answers with a zero instead of going silent (silence would stall the clock).
        self._answer_every_step = bool(cfg.controller.lockstep)
        self._zero_n = cfg.watchdog.zero_offsets
        s = cfg.streams
        self.period_ms = self.stream_periods_ms(cfg)
        self._control_period_s = 1.0 / s.attitude_hz if s.attitude_hz > 0 else 0.004
        # request_streams False: the autopilot's streams are fixed (ROSflight), nothing to ask for.
        rates = {ATTITUDE: s.attitude_hz, ATTITUDE_TARGET: s.attitude_target_hz,
                 TORQUE: s.actuator_control_target_hz, LOCAL_POSITION: s.local_position_ned_hz}
        self._rates = rates
        self.requests = StreamRequests(rates if request_streams else {}, s.request_retry_s)
        self._dispatch = {Attitude: self._on_attitude, AttitudeTarget: self._on_target, Torque: self._on_torque,
                          Heartbeat: self._on_heartbeat, StreamAck: self._on_stream_ack,
                          LocalPosition: self._on_position, FcuMode: self._on_fcu_mode}
        # counters
        self.steps = 0
        self.offsets_sent = 0
        self.zero_offsets_sent = 0
        self.overruns = 0
        self.heartbeats_sent = 0
        self.statustexts_sent = 0
        self._zero_left = 0
        self._zero_last_s = 0.0
        # A Python list: storing an int into it costs half an np.int64 item assignment.
        self._lat = [0] * _LAT_RING
        self._lat_i = 0
        self._lat_max_ns = 0
        self._step_open = False
        # Set when the schedule next_wake() gives moved earlier (a new cut): the
        # shell wakes its timer and clears it.
        self.wake_early = False
        self._next_hb = 0.0
        self._next_hb_fcu_us: int | None = None  # lockstep: the FCU time [us] of the next heartbeat
        self._next_health = 0.0
        self.hb_mono: float | None = None  # monotonic time [s] of the last HEARTBEAT
        self.armed = False
        self.fcu_mode: dict | None = None  # the autopilot's last report of who flies (None: none yet)
        self._obs_on = observer is not None
        self._obs_cycles = 0
        self.stopping = False
        self.operator_note: str | None = None  # the text given with `dnacd cut --reason`
        self.last_u = [0.0, 0.0]  # the last offset sent [normalized torque]
        # FCU-time windows [t_start_us, t_end_us|None] of the last training cycles
        # (buffer handed to the trainer -> new weights applied), for status and
        # for benchmarks that split step latency into during/outside training.
        self.train_windows: list[list] = []
        self._train_busy = False
        # Last cuts: reason, FCU time, detection and first-zero wall times [unix s].
        self.cut_log: list[dict] = []

    @staticmethod
    def stream_periods_ms(cfg) -> dict[str, float]:
        """Expected period [ms] of each timed stream (0 = not requested), from [streams]."""
        s = cfg.streams
        return {ATTITUDE: _period_ms(s.attitude_hz), ATTITUDE_TARGET: _period_ms(s.attitude_target_hz),
                TORQUE: _period_ms(s.actuator_control_target_hz)}

    def attach_observer(self, observer) -> None:
        """Start (or, with None, stop) handing telemetry to ``observer``."""
        self.observer = observer
        self._obs_on = observer is not None

    @property
    def observing(self) -> bool:
        """An observer is attached and has not failed."""
        return self._obs_on

    # -- inputs -------------------------------------------------------------------------------
    def on_sample(self, sample, now_s: float):
        """Handle one decoded sample at now_s [monotonic s]; the commands to send."""
        h = self._dispatch.get(type(sample))
        return _NONE if h is None else h(sample, now_s)

    def end_step(self, latency_ns: int) -> None:
        """The step's commands have left: its receive-to-send latency [ns] feeds
        the percentiles and the watchdog's overrun rule. No-op after a sample
        that was not a control step."""
        if not self._step_open:
            return
        self._step_open = False
        self._lat[self._lat_i & (_LAT_RING - 1)] = latency_ns
        self._lat_i += 1
        if latency_ns > self._lat_max_ns:
            self._lat_max_ns = latency_ns
        self.steps += 1
        us = latency_ns / 1000.0
        if us > self.wd.p.step_budget_us:
            self.overruns += 1
        self.wd.latency(us)

    def tick(self, now_s: float) -> list:
        """Time-driven work at now_s [monotonic s]: the watchdog's staleness rules,
        the repeated zeros after a cut, the heartbeat, stream requests and the
        controller's health. Call it when next_wake() is due (or earlier)."""
        out: list = []
        self._decide(now_s, out)
        # Lockstep answers every ATTITUDE (a zero while cut), so the repeats ride on
        # the samples there: zeros paced by the wall clock would put a machine-speed-
        # dependent number of extra frames per FCU tick on the wire (a cut run would
        # not be reproducible).
        if (self._zero_left > 0 and not self._answer_every_step
                and now_s - self._zero_last_s >= self._control_period_s):
            out.append(self._zero(self.vstate.t_us or 0, now_s))
        # Lockstep, once samples flow: the heartbeat rides on the answers, one per second of
        # FCU time (_lockstep_beat). Paced by the wall clock, its frame went on the link
        # model's wire at a machine-speed-dependent sim time, between two ticks, and now and
        # then pushed the next answer a period later (two runs of one flight parted).
        if now_s >= self._next_hb:
            self._next_hb = now_s + _HEARTBEAT_S
            if not (self._answer_every_step and self._next_hb_fcu_us is not None):
                self.heartbeats_sent += 1
                out.append(Beat(self.wd.state != CUT))
        r = self._stream_request(now_s)
        if r is not None:
            out.append(r)
        if now_s >= self._next_health:
            self._next_health = now_s + _HEALTH_S
            self._poll_health()
        return out

    def next_wake(self, now_s: float) -> float:
        """The monotonic time [s] tick() must next run at (earliest due work)."""
        wake = min(now_s + IDLE_WAKE_S, self._next_hb, self._next_health)
        d = self.wd.next_deadline_s()
        if d is not None and d + _DEADLINE_SLACK_S < wake:
            wake = d + _DEADLINE_SLACK_S
        if self._zero_left > 0 and not self._answer_every_step:
            wake = min(wake, self._zero_last_s + self._control_period_s)
        return wake

    def link_state(self, up: bool, now_s: float) -> list:
        """The transport went up or down (serial unplug/replug, reopen)."""
        self.wd.link(up)
        if up:
            self.requests.reset()
        out: list = []
        self._decide(now_s, out)
        return out

    def operator_cut(self, reason: str, now_s: float) -> list:
        """Cut the augmentation until operator_resume() (reason is logged)."""
        log.warning("operator cut requested (%s)", reason)
        self.operator_note = str(reason)[:200]
        self.wd.operator_cut()
        out: list = []
        self._decide(now_s, out)
        return out

    def operator_resume(self) -> None:
        """Allow re-engagement (after the hold time and the ramp)."""
        log.info("operator resume requested")
        self.operator_note = None
        self.wd.operator_resume()

    def stop(self, now_s: float) -> list:
        """Graceful stop: from here on nothing but zeros; the final zeros and a notice."""
        self.stopping = True
        out = [self._zero(self.vstate.t_us or 0, now_s) for _ in range(self._zero_n)]
        out.append(self._text("dnacd: stopping, augmentation off"))
        return out

    def cut_zero_sent(self, unix_s: float) -> None:
        """The shell's stamp of when a cut's first zero left [unix s]."""
        if self.cut_log and self.cut_log[-1]["zero_sent_unix_s"] is None:
            self.cut_log[-1]["zero_sent_unix_s"] = unix_s

    def new_link(self, fixed_streams: bool) -> None:
        """The autopilot's dialect was decided (again, after a link loss): what the
        previous one reported of who flies is forgotten, and its streams are
        requested unless fixed_streams (ROSflight)."""
        self.wd.fcu_mode_reset()
        self.fcu_mode = None
        rates = {} if fixed_streams else self._rates
        self.requests = StreamRequests(rates, self.requests.retry_s)

    @property
    def zeros_pending(self) -> bool:
        """A cut's repeated zero offsets are still to be sent."""
        return self._zero_left > 0

    def heartbeat_fresh(self, now_s: float) -> bool:
        """A HEARTBEAT arrived within the watchdog's heartbeat timeout."""
        return self.hb_mono is not None and now_s - self.hb_mono <= self.wd.p.heartbeat_timeout_s

    # -- samples ------------------------------------------------------------------------------
    def _on_attitude(self, m: Attitude, now_s: float):
        """One control step."""
        if self.stopping:
            return _NONE
        vs = self.vstate
        wd = self.wd
        r = vs.on_attitude(m.t_boot_ms, m.roll, m.pitch, m.yaw, m.p, m.q, m.r, t_us=m.t_us)
        if r is OUT_OF_ORDER:
            return _NONE
        out: list = []
        self._step_open = True
        if r is INVALID:
            wd.bad_input()
            # The zero that cuts answers this sample: stamped with its own time, as
            # every reply is (a lockstep vehicle matches replies by time_usec).
            t_own = m.t_us if m.t_us is not None else int(m.t_boot_ms) * 1000
            self._decide(now_s, out, t_us=t_own)
            if self._answer_every_step and not _has_offset(out):
                # Lockstep: a sample that cannot be used is still answered (with a
                # zero), else the vehicle's clock waits for it (a tumbling vehicle
                # in a tuning trial stalled the run).
                out.append(self._zero(t_own, now_s))
                self._lockstep_beat(t_own, out)
            return out
        t_us = vs.t_us
        wd.attitude(now_s, t_us)  # before reboot(): it clears the one-shot causes
        if r is REBOOT:
            log.warning("autopilot reboot detected (FCU time went backwards to %d ms)", m.t_boot_ms)
            wd.reboot(vs.t_target_us, vs.t_torque_us)
            self.requests.reset()  # a rebooted FCU forgot our stream rates
        if vs.t_target_us is not None:
            xd, xdd = vs.x_dot, vs.x_d_dot  # Euler rates and the target's [rad/s]
            wd.tracking(t_us, vs.tracking_error(), max(abs(xd[0] - xdd[0]), abs(xd[1] - xdd[1])))
        self._decide(now_s, out)
        ctrl = self.controller
        u = None
        if wd.authority > 0.0:
            # The share of this output that will be sent (the ramp): anti-windup controllers read it.
            ctrl.authority_scale = wd.authority
            u = u0, u1 = ctrl.update_pair(t_us, vs.x, vs.x_dot, vs.x_d, vs.x_d_dot, vs.u_total)
            xd = vs.x_dot
            changed = wd.output(t_us, u0, u1, self.authority_limit, ctrl.fault, wd.authority, xd[0], xd[1])
            self._training_window(t_us)
            if changed:  # evaluate() again only when it can decide differently (same inputs otherwise)
                self._decide(now_s, out)
        else:
            wd.not_running()
        a = wd.authority
        if a > 0.0 and u is not None:
            out.append(self._offset(t_us, u0 * a, u1 * a))
        elif (self._zero_left > 0 or self._answer_every_step) and not (out and _has_offset(out)):
            # (A cut decided in this step has already put its zero first: one per sample.)
            out.append(self._zero(t_us, now_s))
        if self._obs_on:
            self._observe_step(t_us, a)
        if self._answer_every_step:
            self._lockstep_beat(t_us, out)
        return out

    def _lockstep_beat(self, t_us: int, out: list) -> None:
        """Lockstep: a heartbeat after the answer to the first sample and then to
        the first one each second of FCU time later (the wire order puts it behind
        the offset it follows, never ahead of one)."""
        nxt = self._next_hb_fcu_us
        if nxt is None or t_us >= nxt or t_us < nxt - 2 * _HEARTBEAT_US:  # (or the FCU clock went back)
            self._next_hb_fcu_us = t_us + _HEARTBEAT_US
            self.heartbeats_sent += 1
            out.append(Beat(self.wd.state != CUT))

    def _on_target(self, m: AttitudeTarget, now_s: float):
        if self.vstate.on_target(m.t_boot_ms, m.q, m.roll_rate, m.pitch_rate, m.yaw_rate, m.type_mask):
            self.wd.target(self.vstate.t_target_us)
        return _NONE

    def _on_torque(self, m: Torque, now_s: float):
        if self.vstate.on_torque(m.t_usec, m.group, m.controls):
            self.wd.torque(self.vstate.t_torque_us)
        return _NONE

    def _on_heartbeat(self, m: Heartbeat, now_s: float):
        self.hb_mono = now_s
        self.armed = bool(m.armed)
        self.wd.heartbeat(now_s, self.armed)
        return _NONE

    def _on_fcu_mode(self, m: FcuMode, now_s: float):
        """Who flies changed or was re-reported: the watchdog decides now, not at the next ATTITUDE."""
        self.wd.fcu_mode(pilot_override=m.pilot_override, failsafe=m.failsafe, offboard=m.offboard,
                         angle_mode=m.angle_mode, known=m.known)
        mode = {"known": bool(m.known), "pilot_override": bool(m.pilot_override),
                "failsafe": bool(m.failsafe), "offboard": bool(m.offboard), "angle_mode": bool(m.angle_mode)}
        if mode != self.fcu_mode:  # a change (not each 10 Hz report) goes to the log and the dashboard's event log
            text = _fcu_mode_text(mode)
            log.info("autopilot reports: %s", text)
            self._event(self.vstate.t_us or 0, "info" if text == "companion flies" else "warning", f"fcu: {text}")
        self.fcu_mode = mode
        out: list = []
        self._decide(now_s, out)
        return out

    def _on_stream_ack(self, m: StreamAck, now_s: float):
        if not self.requests.ack(m.accepted):
            log.debug("stream request refused (result %d)", m.result)
            return _NONE
        if self.requests.done():
            log.info("all stream rates accepted by the autopilot")
            return _NONE
        r = self._stream_request(now_s)  # the next one can go now
        return _NONE if r is None else [r]

    def _on_position(self, m: LocalPosition, now_s: float):
        if self._obs_on:
            vs = self.vstate
            try:
                self.observer.pose(m.t_boot_ms * 1000, m.pos, m.vel, euler_to_quat(vs.x[0], vs.x[1], vs.yaw))
            except Exception as e:
                log.debug("telemetry pose failed: %s", e)
        return _NONE

    # -- watchdog decisions ------------------------------------------------------------------
    def _decide(self, now_s: float, out: list, t_us: int | None = None) -> None:
        """Evaluate the watchdog; on a new cut the first zero offset goes first
        into ``out`` (stamped t_us [us], default the newest valid ATTITUDE's FCU time)."""
        was = self.wd.state
        edges = self.wd.evaluate(now_s)
        if edges:
            self._on_edges(edges, was, now_s, out, t_us)
        elif was != self.wd.state and self.wd.state != CUT:
            self._on_engage(out)

    def _on_edges(self, edges: list[str], was: str, now_s: float, out: list, t_us: int | None) -> None:
        wd = self.wd
        t = self.vstate.t_us if t_us is None else t_us
        if wd.state == CUT and was != CUT:
            reason = edges[0]
            detected = self._wall()
            self._zero_left = self._zero_n
            self.wake_early = True  # the repeated zeros are due one control period from now
            out.append(self._zero(t or 0, now_s, cut=True))  # first: before any logging
            log.warning("augmentation CUT: %s at FCU %s us (active: %s)", reason, t, ", ".join(sorted(wd.active)))
            out.append(self._text(f"dnacd cut: {reason}"))
            self.cut_log.append({"reason": reason, "t_fcu_us": t, "detected_unix_s": detected,
                                 "zero_sent_unix_s": None})
            del self.cut_log[:-_CUT_LOG]
            self._event(t or 0, "warning", f"cut: {reason}")
            edges = edges[1:]
        for r in edges:
            # Further causes while already cut: logged, not sent as STATUSTEXT each.
            log.info("watchdog: %s active (already cut)", r)
            if r in ("fcu_reboot", "link_lost"):
                out.append(self._text(f"dnacd: {r}"))

    def _on_engage(self, out: list) -> None:
        if self.wd.state == ENGAGED:
            log.info("augmentation fully engaged")
        else:
            log.info("augmentation re-engaging: ramping authority over %.2f s", self.wd.ramp_us() * 1e-6)
            out.append(self._text("dnacd: augmentation on (ramping)"))
        self._event(self.vstate.t_us or 0, "info", f"watchdog {self.wd.state}")

    # -- commands -----------------------------------------------------------------------------
    def _offset(self, t_us: int, u0: float, u1: float) -> Offset:
        # Final guard: never more than the configured authority, never NaN.
        lim = self.authority_limit
        if not (-lim <= u0 <= lim):
            u0 = 0.0 if u0 != u0 else (lim if u0 > 0 else -lim)
        if not (-lim <= u1 <= lim):
            u1 = 0.0 if u1 != u1 else (lim if u1 > 0 else -lim)
        self.last_u[0] = u0
        self.last_u[1] = u1
        self.offsets_sent += 1
        return Offset(t_us, u0, u1)

    def _zero(self, t_us: int, now_s: float, cut: bool = False) -> Offset:
        self.last_u[0] = self.last_u[1] = 0.0
        self.zero_offsets_sent += 1
        self._zero_left = max(0, self._zero_left - 1)
        self._zero_last_s = now_s
        return Offset(t_us, 0.0, 0.0, zero=True, cut=cut)

    def _stream_request(self, now_s: float) -> StreamRequest | None:
        m = self.requests.due(now_s)
        if m is None:
            return None
        return StreamRequest(m, self.requests.rates_hz[m], min(self.requests.attempts, 255))

    def _text(self, text: str) -> StatusText:
        self.statustexts_sent += 1
        return StatusText(text)

    # -- controller health and telemetry ------------------------------------------------------
    def _training_window(self, t_us: int) -> None:
        busy = self.controller.training_in_flight  # (health() supervises: too costly per step)
        if busy is not self._train_busy:  # a training cycle started or ended at this step
            self._train_busy = busy
            if busy:
                self.train_windows.append([t_us, None])
                del self.train_windows[:-_TRAIN_WINDOWS]
            elif self.train_windows:
                self.train_windows[-1][1] = t_us

    def _poll_health(self) -> None:
        try:
            h = self.controller.health()
        except Exception as e:
            h = Health(trainer_alive=False, error=str(e))
            log.debug("controller.health() failed: %s", e)
        self.wd.trainer(h)
        if self._obs_on:
            cycles = h.cycles
            if cycles > self._obs_cycles:
                self._obs_cycles = cycles
                try:
                    loss = self.controller.snapshot().get("last_loss", float("nan"))
                    self.observer.training(self.vstate.t_us or 0, cycles, loss)
                except Exception as e:
                    log.debug("telemetry training failed: %s", e)

    def _observe_step(self, t_us: int, a: float) -> None:
        try:
            snap = self.controller.snapshot()
            # Controllers without a model (none) have no f_hat: log nothing, not fake zeros.
            f_hat = (snap["f_hat_roll"], snap["f_hat_pitch"]) if "f_hat_roll" in snap else None
            vs = self.vstate
            self.observer.step(t_us, vs.x, vs.x_d, self.last_u, vs.u_total, f_hat, snap.get("w_norm"), a)
        except Exception as e:
            log.warning("telemetry step failed, telemetry off: %s", e)
            self._obs_on = False

    def _event(self, t_us: int, level: str, text: str) -> None:
        if self._obs_on:
            try:
                self.observer.event(t_us, level, text)
            except Exception as e:
                log.debug("telemetry event failed: %s", e)

    # -- status -------------------------------------------------------------------------------
    def status(self, now_s: float) -> dict:
        """The core's part of the status document (JSON-serializable); the shell
        adds the link, the phase and telemetry."""
        n = min(self._lat_i, _LAT_RING)
        if n:
            p50, p99 = (v / 1000.0 for v in percentiles(self._lat[:n], (50.0, 99.0)))
        else:
            p50 = p99 = 0.0
        ctrl = self.controller
        try:
            health = ctrl.health()
        except Exception as e:  # status must answer even if the controller is broken
            health = Health(trainer_alive=False, busy_s=None, error=str(e))
        vs = self.vstate
        return {
            "controller": ctrl.name,
            "watchdog": dict(self.wd.status(), history=list(self.cut_log), operator_note=self.operator_note),
            "loop": {"steps": self.steps,
                     "latency_us": {"p50": round(p50, 1), "p99": round(p99, 1),
                                    "max": round(self._lat_max_ns / 1000.0, 1)},
                     "overruns": self.overruns},
            "trainer": {"cycles": health.cycles,
                        "pid": health.pid,
                        "last_loss": _num_or_none(health.last_loss),
                        "alive": health.trainer_alive,
                        "restarts": health.restarts,
                        "busy_s": _num_or_none(health.busy_s),
                        "windows_fcu_us": [list(w) for w in self.train_windows]},
            "vehicle": {"armed": self.armed, "t_fcu_us": vs.t_us, "reboots": vs.reboots,
                        "out_of_order": vs.out_of_order, "invalid_attitude": vs.invalid_attitude,
                        "invalid_target": vs.invalid_target, "invalid_torque": vs.invalid_torque,
                        "target_rate_source": vs.target_rate_source, "fcu_mode": self.fcu_mode},
            "offsets_sent": self.offsets_sent,
            "zero_offsets_sent": self.zero_offsets_sent,
            "heartbeats_sent": self.heartbeats_sent,
            "statustexts_sent": self.statustexts_sent,
            "last_offset": [round(float(self.last_u[0]), 6), round(float(self.last_u[1]), 6)],
        }


def _has_offset(out: list) -> bool:
    for c in out:
        if type(c) is Offset:
            return True
    return False


def _fcu_mode_text(mode: dict) -> str:
    """A who-flies report in words (the event log's)."""
    if not mode["known"]:
        return "status refused (who flies is unknown)"
    parts = [w for k, w in (("pilot_override", "pilot override"), ("failsafe", "failsafe")) if mode[k]]
    if not mode["offboard"]:
        parts.append("not offboard")
    if not mode["angle_mode"]:
        parts.append("not angle mode")
    return ", ".join(parts) or "companion flies"


def percentiles(values, qs) -> list[float]:
    """numpy.percentile(values, qs) with its default (linear) method, in plain
    Python: sorting 4096 ints costs a tenth of turning the list into an array
    first, and status() runs on the event loop (the flight record takes one a
    second)."""
    v = sorted(values)
    last = len(v) - 1
    out = []
    for q in qs:
        pos = last * q / 100.0
        i = int(pos)
        j = min(i + 1, last)
        out.append(float(v[i] + (v[j] - v[i]) * (pos - i)))
    return out


def _period_ms(hz: float) -> float:
    return 1000.0 / hz if hz > 0 else 0.0


def _num_or_none(v):
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if f == f else None
