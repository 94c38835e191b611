"""The dnacd daemon: link -> state -> controller -> watchdog -> offsets.

One asyncio event loop, no threads on the hot path. Every ATTITUDE from the
autopilot is answered inside the transport's receive callback (no queue
hop): state update, watchdog decision, controller step, one
SET_ACTUATOR_CONTROL_TARGET per the offset contract (DESIGN.md). The control
task (``_control_task``) wakes exactly when something is due, not at a fixed
rate: at the watchdog's next staleness deadline (so a zero offset goes out at
the moment ATTITUDE or HEARTBEAT is overdue, even when no data arrives), for
the repeated zeros after a cut, the HEARTBEAT (1 Hz), the stream-rate
requests, the systemd watchdog ping and the housekeeping, and at least every
``_IDLE_WAKE_S``; when the loop stops, heartbeats stop.

Public API (team interface): :class:`Daemon` with run(), status(),
operator_cut(), operator_resume(), request_stop().
"""

from __future__ import annotations

import asyncio
import logging
import time

import numpy as np
from pymavlink.dialects.v20 import common as mav

from dnacd.config import Config, ConfigError
from dnacd.control.base import Health
from dnacd.link.codec import Codec
from dnacd.link.endpoint import parse_endpoint
from dnacd.link.stats import LinkStats
from dnacd.core.state import INVALID, OUT_OF_ORDER, REBOOT, VehicleState, euler_to_quat
from dnacd.core.watchdog import CUT, ENGAGED, Watchdog, WatchdogParams

log = logging.getLogger("dnacd.service.daemon")

MSG_ATTITUDE = mav.MAVLINK_MSG_ID_ATTITUDE
MSG_ATTITUDE_TARGET = mav.MAVLINK_MSG_ID_ATTITUDE_TARGET
MSG_ACTUATOR_CONTROL_TARGET = mav.MAVLINK_MSG_ID_ACTUATOR_CONTROL_TARGET
MSG_HEARTBEAT = mav.MAVLINK_MSG_ID_HEARTBEAT
MSG_COMMAND_ACK = mav.MAVLINK_MSG_ID_COMMAND_ACK
MSG_LOCAL_POSITION_NED = mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED

_LAT_RING = 4096  # steps kept for the latency percentiles (power of two)
_ZEROS8 = [0.0] * 8
_TRAIN_WINDOWS = 64  # training-cycle windows kept for status
# The control task's longest sleep [s]: bounds how late a stream request, a
# health poll or a stop is seen. Polling at a fixed rate instead cost ~4 % of a
# core idle at 500 Hz (docs/bench.md).
_IDLE_WAKE_S = 0.05
# Wake this long [s] after a staleness deadline, so the strict "older than the
# timeout" test is already true when the timer fires.
_DEADLINE_SLACK_S = 0.0002


def _wake_up(fut: asyncio.Future) -> None:
    if not fut.done():
        fut.set_result(None)


class _StreamRequests:
    """MAV_CMD_SET_MESSAGE_INTERVAL for each configured stream, one in flight at
    a time (a COMMAND_ACK does not say which message it answers), resent every
    retry_s until an ACCEPTED ack arrives."""

    def __init__(self, rates_hz: dict[int, float], retry_s: float) -> None:
        self.rates_hz = {m: hz for m, hz in rates_hz.items() if hz > 0}
        self.retry_s = retry_s
        self.accepted: set[int] = set()
        self.inflight: int | None = None
        self.sent_at = -1e9
        self.attempts = 0
        self.refused = 0

    def reset(self) -> None:
        """Ask again for everything (autopilot rebooted or link reopened)."""
        self.accepted.clear()
        self.inflight = None
        self.sent_at = -1e9

    def due(self, now_s: float) -> int | None:
        """The message id to request now, or None."""
        if self.inflight is not None and now_s - self.sent_at < self.retry_s:
            return None
        for m in self.rates_hz:
            if m not in self.accepted:
                self.inflight = m
                self.sent_at = now_s
                self.attempts += 1
                return m
        self.inflight = None
        return None

    def ack(self, result: int) -> bool:
        """A COMMAND_ACK for SET_MESSAGE_INTERVAL; True if it completed a request."""
        m = self.inflight
        if m is None:
            return False
        if result == mav.MAV_RESULT_ACCEPTED:
            self.accepted.add(m)
            self.inflight = None
            self.sent_at = -1e9  # the next one goes out at once
            return True
        self.refused += 1
        return False

    def done(self) -> bool:
        return len(self.accepted) == len(self.rates_hz)


class Daemon:
    """The companion-computer daemon for one autopilot.

    config: a validated :class:`dnacd.config.Config`; notifier: a
    dnacd.service.sdnotify.Notifier (or None). The controller is built in run() so a
    bad ``[controller.<name>]`` table is reported there (exit 1), before
    anything is sent.
    """

    def __init__(self, config: Config, *, notifier=None) -> None:
        self.cfg = config
        self.notifier = notifier
        c = config
        self.endpoint = parse_endpoint(c.link.endpoint)
        self.stats = LinkStats()
        self.vstate = VehicleState(reboot_threshold_ms=c.watchdog.reboot_threshold_ms)
        self.wd = Watchdog(WatchdogParams.from_config(c.watchdog, c.trainer))
        self.controller = None
        self.codec: Codec | None = None
        self.transport = None
        self.telemetry = None
        self.server = None
        self.phase = "starting"
        self.bound = ""
        self.authority_limit = float(c.controller.authority)
        self.target_system = c.link.target_system
        self.target_component = c.link.target_component
        self.group_mlx = c.link.group_mlx
        self._zero_n = c.watchdog.zero_offsets
        s = c.streams
        self._period = {MSG_ATTITUDE: _period_ms(s.attitude_hz),
                        MSG_ATTITUDE_TARGET: _period_ms(s.attitude_target_hz),
                        MSG_ACTUATOR_CONTROL_TARGET: _period_ms(s.actuator_control_target_hz)}
        self._control_period_s = 1.0 / s.attitude_hz if s.attitude_hz > 0 else 0.004
        self.requests = _StreamRequests({
            MSG_ATTITUDE: s.attitude_hz,
            MSG_ATTITUDE_TARGET: s.attitude_target_hz,
            MSG_ACTUATOR_CONTROL_TARGET: s.actuator_control_target_hz,
            MSG_LOCAL_POSITION_NED: s.local_position_ned_hz,
        }, s.request_retry_s)
        # counters
        self.steps = 0
        self.offsets_sent = 0
        self.zero_offsets_sent = 0
        self.overruns = 0
        self.heartbeats_sent = 0
        self.statustexts_sent = 0
        self.reconnects = 0
        self._zero_left = 0
        self._zero_last_s = 0.0
        self._lat = np.zeros(_LAT_RING, dtype=np.int64)
        self._lat_i = 0
        self._lat_max_ns = 0
        self._started_mono = time.monotonic()
        self._stop = False
        self._sleeper: asyncio.Future | None = None  # the control task's pending sleep
        self._hb_mono: float | None = None
        self._ap_armed = False
        self._tel_on = False
        self._tel_cycles = 0
        self._stopping = False
        self._operator_note: str | None = None  # the text given with `dnacd cut --reason`
        self._last_u = np.zeros(2)
        self._exit_code = 0
        # FCU-time windows [t_start_us, t_end_us|None] of the last training cycles
        # (buffer handed to the trainer -> new weights applied), for status and
        # for benchmarks that split step latency into during/outside training.
        self._train_windows: list[list] = []
        self._train_busy = False
        # Last cuts (bounded): reason, FCU time, detection and first-zero wall times.
        self.cut_log: list[dict] = []

    # -- public API ----------------------------------------------------------------
    async def run(self) -> int:
        """Run until request_stop(); returns the exit code (0 after a graceful stop)."""
        try:
            self.prepare()
        except ConfigError as e:
            log.error("invalid configuration: %s", e)
            return 1
        try:
            await self._open_link()
        except OSError as e:
            log.error("cannot open link %s: %s", self.cfg.link.endpoint, e)
            self._close_controller()
            return 1
        try:
            await self._start_server()
        except Exception as e:  # AlreadyRunning, ControlSocketError, OSError
            log.error("control socket: %s", e)
            self.transport.close()
            self._close_controller()
            return 1
        self._start_telemetry()
        self.phase = "running"
        log.info("dnacd running: controller %s, link %s (bound %s), signing %s",
                 self.controller.name, self.cfg.link.endpoint, self.bound,
                 "required" if self.cfg.link.signing_required else ("on" if self.codec.signing else "off"))
        if self.notifier is not None:
            self.notifier.ready(f"controller {self.controller.name} on {self.bound}")
        try:
            await self._control_task()
        finally:
            await self._shutdown()
        return self._exit_code

    def status(self) -> dict:
        """The status document (JSON-serializable; see the team interfaces)."""
        now = time.monotonic()
        n = min(self._lat_i, _LAT_RING)
        if n:
            lat = self._lat[:n] / 1000.0
            p50, p99 = (float(v) for v in np.percentile(lat, [50, 99]))
        else:
            p50 = p99 = 0.0
        ctrl = self.controller
        health = Health(busy_s=None)  # no controller yet
        if ctrl is not None:
            try:
                health = ctrl.health()
            except Exception as e:  # status must answer even if the controller is broken
                health = Health(trainer_alive=False, busy_s=None, error=str(e))
        link = {"endpoint": self.cfg.link.endpoint, "bound": self.bound,
                "connected": self._connected(now), "signing": bool(self.codec and self.codec.signing),
                "signing_required": bool(self.cfg.link.signing_required),
                "streams_accepted": sorted(mav.mavlink_map[m].msgname for m in self.requests.accepted)}
        link.update(self.stats.as_dict())
        link["reconnects"] = self.reconnects
        vs = self.vstate
        doc = {
            "state": self.phase,
            "uptime_s": round(now - self._started_mono, 3),
            "controller": ctrl.name if ctrl is not None else self.cfg.controller.name,
            "watchdog": dict(self.wd.status(), history=list(self.cut_log), operator_note=self._operator_note),
            "link": link,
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
                        "windows_fcu_us": [list(w) for w in self._train_windows]},
            "vehicle": {"armed": self._ap_armed, "t_fcu_us": vs.t_us, "reboots": vs.reboots,
                        "out_of_order": vs.out_of_order, "invalid_attitude": vs.invalid_attitude,
                        "invalid_target": vs.invalid_target, "invalid_torque": vs.invalid_torque,
                        "target_rate_source": vs.target_rate_source},
            "offsets_sent": self.offsets_sent,
            "zero_offsets_sent": self.zero_offsets_sent,
            "heartbeats_sent": self.heartbeats_sent,
            "statustexts_sent": self.statustexts_sent,
            "last_offset": [round(float(self._last_u[0]), 6), round(float(self._last_u[1]), 6)],
        }
        if self.telemetry is not None:
            try:
                doc["telemetry"] = self.telemetry.stats()
            except Exception as e:
                doc["telemetry"] = {"error": str(e)}
        return doc

    def operator_cut(self, reason: str = "operator") -> None:
        """Cut the augmentation until operator_resume() (reason is logged)."""
        log.warning("operator cut requested (%s)", reason)
        self._operator_note = str(reason)[:200]
        self.wd.operator_cut()
        self._decide(time.monotonic())

    def operator_resume(self) -> None:
        """Allow re-engagement (after the hold time and the ramp)."""
        log.info("operator resume requested")
        self._operator_note = None
        self.wd.operator_resume()

    def request_stop(self) -> None:
        """Graceful stop: zero offsets go out, the link closes, run() returns 0."""
        if not self._stop:
            log.info("stop requested")
        self._stop = True
        self._kick()

    def _kick(self) -> None:
        """Wake the control task now (something it schedules changed)."""
        if self._sleeper is not None:
            _wake_up(self._sleeper)

    def prepare(self) -> None:
        """Build the controller now (blocking: a trainer worker may take seconds
        to import torch); run() calls it if nobody did. Raises ConfigError for
        a bad [controller.<name>] table. Nothing is sent before run()."""
        if self.controller is None:
            self._build_controller()

    # -- start/stop ------------------------------------------------------------------
    def _build_controller(self) -> None:
        from dnacd.training.build import build_controller
        c = self.cfg.controller
        try:
            self.controller = build_controller(c.name, self.cfg.params_for(c.name), authority=c.authority,
                                               max_dt_s=c.max_dt_s, seed=c.seed, lockstep=c.lockstep)
        except ValueError as e:
            raise ConfigError(f"[controller.{c.name}]: {e}") from None

    def _close_controller(self) -> None:
        if self.controller is not None:
            try:
                self.controller.close()
            except Exception:
                log.exception("controller close failed")

    async def _open_link(self) -> None:
        c = self.cfg.link
        self.codec = Codec(source_system=c.source_system, source_component=c.source_component,
                           target_system=c.target_system, target_component=c.target_component,
                           stats=self.stats, signing_key=self.cfg.signing_key,
                           signing_link_id=c.signing_link_id, signing_required=c.signing_required,
                           datagram=self.endpoint.kind != "serial")
        if self.endpoint.kind == "serial":
            from dnacd.link.transport_serial import SerialTransport
            self.transport = SerialTransport(self.endpoint, self._on_data, reconnect_min_s=c.reconnect_min_s,
                                             reconnect_max_s=c.reconnect_max_s, on_state=self._on_link_state)
            self.wd.link(False)
        else:
            from dnacd.link.transport_udp import UdpTransport
            self.transport = UdpTransport(self.endpoint, self._on_data, peer_timeout_s=c.peer_timeout_s)
        self.bound = await self.transport.open()
        if self.endpoint.kind == "udpin":
            print(f"DNACD LINK {self.bound}", flush=True)

    async def _start_server(self) -> None:
        try:
            from dnacd.service.ctlsock import ControlServer
            from dnacd.service.paths import socket_path
        except ImportError:  # pragma: no cover - CLI package absent
            log.warning("no control socket (dnacd.service.ctlsock not installed)")
            return
        path = socket_path(self.cfg.control.socket_path)
        self.server = ControlServer(path, self.cfg.control.socket_mode, self)
        await self.server.start()

    def _start_telemetry(self) -> None:
        sec = dict(self.cfg.telemetry)
        if sec.get("mode", "off") == "off":
            return
        try:
            from dnacd.telemetry import Telemetry
            self.telemetry = Telemetry.from_config(sec)
            self._tel_on = True
        except Exception as e:  # telemetry is never worth stopping the control loop for
            log.warning("telemetry disabled: %s", e)
            self.telemetry = None

    async def _shutdown(self) -> None:
        self.phase = "stopping"
        # From here on nothing but zeros leaves: the receive callback may still run
        # while the control socket closes, and must not send a fresh offset after
        # the final zeros (the vehicle would hold it until its offset timeout).
        self._stopping = True
        if self.notifier is not None:
            try:
                self.notifier.stopping()
            except Exception:
                pass
        # Graceful: the autopilot sees explicit zeros, not just a timeout.
        if self.transport is not None:
            for _ in range(self._zero_n):
                self._send_offset(self.vstate.t_us or 0, 0.0, 0.0, zero=True)
            self._statustext("dnacd: stopping, augmentation off")
        if self.server is not None:
            try:
                await self.server.close()
            except Exception:
                log.exception("control socket close failed")
        if self.transport is not None:
            self.transport.close()
        self._close_controller()
        if self.telemetry is not None:
            try:
                self.telemetry.close()
            except Exception:
                log.exception("telemetry close failed")
        log.info("dnacd stopped: %d steps, %d offsets, %d zero offsets, cuts %s",
                 self.steps, self.offsets_sent, self.zero_offsets_sent, self.wd.cuts)

    # -- the control task --------------------------------------------------------------
    async def _control_task(self) -> None:
        loop = asyncio.get_running_loop()
        next_hb = 0.0
        next_slow = 0.0
        next_health = 0.0
        while not self._stop:
            now = time.monotonic()
            self._decide(now)
            if self._zero_left > 0 and now - self._zero_last_s >= self._control_period_s:
                self._send_offset(self.vstate.t_us or 0, 0.0, 0.0, zero=True)
            if now >= next_hb:
                next_hb = now + 1.0
                self._send_heartbeat()
            m = self.requests.due(now)
            if m is not None:
                self._request_interval(m)
            if now >= next_health:
                next_health = now + 0.1
                self._poll_health()
            if now >= next_slow:
                next_slow = now + 1.0
                self.stats.refresh_rates(now)
                self.transport.check()
                if self._tel_on:
                    try:
                        self.telemetry.link_rates(self.vstate.t_us or 0,
                                                  {n: s.rate_hz for n, s in self.stats.messages.items()})
                    except Exception:
                        pass
            if self.notifier is not None:
                self.notifier.watchdog()
            if self._stop:
                break
            await self._sleep_until(loop, self._next_wake(now, min(next_hb, next_health, next_slow)))

    def _next_wake(self, now: float, housekeeping: float) -> float:
        """The monotonic time [s] the control task must next run at."""
        wake = min(now + _IDLE_WAKE_S, housekeeping)
        d = self.wd.next_deadline_s()
        if d is not None and d + _DEADLINE_SLACK_S < wake:
            wake = d + _DEADLINE_SLACK_S
        if self._zero_left > 0:
            wake = min(wake, self._zero_last_s + self._control_period_s)
        return wake

    async def _sleep_until(self, loop, when: float) -> None:
        """Sleep until ``when`` [monotonic s, the loop's clock] or a _kick()."""
        fut = loop.create_future()
        self._sleeper = fut
        h = loop.call_at(when, _wake_up, fut)
        try:
            await fut
        finally:
            h.cancel()
            self._sleeper = None

    def _poll_health(self) -> None:
        try:
            h = self.controller.health()
        except Exception as e:
            h = Health(trainer_alive=False, error=str(e))
            log.debug("controller.health() failed: %s", e)
        self.wd.trainer(h)
        if self._tel_on:
            cycles = h.cycles
            if cycles > self._tel_cycles:
                self._tel_cycles = cycles
                try:
                    loss = self.controller.snapshot().get("last_loss", float("nan"))
                    self.telemetry.training(self.vstate.t_us or 0, cycles, loss)
                except Exception as e:
                    log.debug("telemetry training failed: %s", e)

    # -- watchdog decisions -------------------------------------------------------------
    def _decide(self, now: float, t_us: int | None = None) -> None:
        """Evaluate the watchdog; on a new cut send the first zero offset at once
        (stamped t_us [us], default the newest valid ATTITUDE's FCU time)."""
        was = self.wd.state
        edges = self.wd.evaluate(now)
        if edges:
            self._on_edges(edges, was, t_us)
        elif was != self.wd.state and self.wd.state != CUT:
            self._on_engage(was)

    def _on_edges(self, edges: list[str], was: str, t_us: int | None = None) -> None:
        wd = self.wd
        t = self.vstate.t_us if t_us is None else t_us
        if wd.state == CUT and was != CUT:
            reason = edges[0]
            detected = time.time()
            self._zero_left = self._zero_n
            self._send_offset(t or 0, 0.0, 0.0, zero=True)  # first: before any logging
            sent = time.time()
            log.warning("augmentation CUT: %s at FCU %s us (active: %s)", reason, t,
                        ", ".join(sorted(wd.active)))
            self._statustext(f"dnacd cut: {reason}")
            self._kick()  # the repeated zeros are due one control period from now
            self.cut_log.append({"reason": reason, "t_fcu_us": t, "detected_unix_s": detected,
                                 "zero_sent_unix_s": sent})
            del self.cut_log[:-32]
            if self._tel_on:
                self.telemetry.event(t or 0, "warning", f"cut: {reason}")
            edges = edges[1:]
        for r in edges:
            # Further causes while already cut: logged, not sent as STATUSTEXT each.
            log.info("watchdog: %s active (already cut)", r)
            if r in ("fcu_reboot", "link_lost"):
                self._statustext(f"dnacd: {r}")

    def _on_engage(self, was: str) -> None:
        t = self.vstate.t_us
        if self.wd.state == ENGAGED:
            log.info("augmentation fully engaged")
        else:
            log.info("augmentation re-engaging: ramping authority over %.2f s", self.wd.p.ramp_s)
            self._statustext("dnacd: augmentation on (ramping)")
        if self._tel_on:
            self.telemetry.event(t or 0, "info", f"watchdog {self.wd.state}")

    # -- receive path ---------------------------------------------------------------------
    def _on_link_state(self, up: bool) -> None:
        self.wd.link(up)
        if up:
            if self.stats.reconnects or self._hb_mono is not None:
                self.reconnects += 1
                self.stats.reconnects = self.reconnects
            self.requests.reset()
        self._decide(time.monotonic())

    def _on_data(self, data: bytes, t_ns: int) -> None:
        """Transport callback: decode and handle every accepted message now."""
        try:
            msgs = self.codec.decode(data)
        except Exception:  # never let one bad buffer stop the loop
            log.exception("decode failed")
            return
        for m in msgs:
            mid = m.get_msgId()
            try:
                if mid == MSG_ATTITUDE:
                    self._on_attitude(m, t_ns)
                elif mid == MSG_ATTITUDE_TARGET:
                    self._count(m, MSG_ATTITUDE_TARGET, m.time_boot_ms)
                    if self.vstate.on_target(m.time_boot_ms, m.q, m.body_roll_rate, m.body_pitch_rate,
                                             m.body_yaw_rate, m.type_mask):
                        self.wd.target(self.vstate.t_target_us)
                elif mid == MSG_ACTUATOR_CONTROL_TARGET:
                    self._count(m, MSG_ACTUATOR_CONTROL_TARGET, m.time_usec // 1000)
                    if self.vstate.on_torque(m.time_usec, m.group_mlx, m.controls):
                        self.wd.torque(self.vstate.t_torque_us)
                elif mid == MSG_HEARTBEAT:
                    self._count(m)
                    self._hb_mono = time.monotonic()
                    self._ap_armed = bool(m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
                    self.wd.heartbeat(self._hb_mono, self._ap_armed)
                elif mid == MSG_COMMAND_ACK:
                    self._count(m)
                    if m.command == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
                        if not self.requests.ack(m.result):
                            log.debug("SET_MESSAGE_INTERVAL refused (result %d)", m.result)
                        elif self.requests.done():
                            log.info("all stream rates accepted by the autopilot")
                        else:
                            self._kick()  # the next stream request can go now
                elif mid == MSG_LOCAL_POSITION_NED:
                    self._count(m)
                    if self._tel_on:
                        vs = self.vstate
                        self.telemetry.pose(m.time_boot_ms * 1000, (m.x, m.y, m.z), (m.vx, m.vy, m.vz),
                                            euler_to_quat(vs.x[0], vs.x[1], vs.yaw))
                else:
                    self._count(m)
            except Exception:
                log.exception("handling %s failed", m.get_type())

    def _count(self, m, mid: int | None = None, t_ms: int | None = None) -> None:
        s = self.stats.msg(m.get_type())
        s.count += 1
        if mid is not None:
            s.timed(t_ms, self._period[mid])

    def _on_attitude(self, m, t_ns: int) -> None:
        """One control step (runs in the receive callback)."""
        self._count(m, MSG_ATTITUDE, m.time_boot_ms)
        if self._stopping:
            return
        vs = self.vstate
        wd = self.wd
        r = vs.on_attitude(m.time_boot_ms, m.roll, m.pitch, m.yaw, m.rollspeed, m.pitchspeed, m.yawspeed)
        now = time.monotonic()
        if r is OUT_OF_ORDER:
            return
        if r is INVALID:
            wd.bad_input()
            # The zero that cuts answers this sample: stamped with its own time, as
            # every reply is (a lockstep vehicle matches replies by time_usec).
            self._decide(now, t_us=int(m.time_boot_ms) * 1000)
            self._step_end(t_ns, sent=False)
            return
        t_us = vs.t_us
        wd.attitude(now, t_us)  # before reboot(): it clears the one-shot causes
        if r is REBOOT:
            log.warning("autopilot reboot detected (FCU time went backwards to %d ms)", m.time_boot_ms)
            wd.reboot(vs.t_target_us, vs.t_torque_us)
            self.requests.reset()  # a rebooted FCU forgot our stream rates
        if vs.t_target_us is not None:
            wd.tracking(t_us, vs.tracking_error())
        self._decide(now)
        ctrl = self.controller
        u = None
        if wd.authority > 0.0:
            u = ctrl.update(t_us, vs.x, vs.x_dot, vs.x_d, vs.x_d_dot, vs.u_total)
            wd.output(t_us, u[0], u[1], self.authority_limit, ctrl.fault)
            busy = ctrl.training_in_flight  # (health() supervises: too costly per step)
            if busy is not self._train_busy:  # a training cycle started or ended at this step
                self._train_busy = busy
                if busy:
                    self._train_windows.append([t_us, None])
                    del self._train_windows[:-_TRAIN_WINDOWS]
                elif self._train_windows:
                    self._train_windows[-1][1] = t_us
            self._decide(now)
        else:
            wd.not_running()
        a = wd.authority
        if a > 0.0 and u is not None:
            self._send_offset(t_us, float(u[0]) * a, float(u[1]) * a, zero=False)
            sent = True
        elif self._zero_left > 0:
            self._send_offset(t_us, 0.0, 0.0, zero=True)
            sent = True
        else:
            sent = False
        self._step_end(t_ns, sent)
        if self._tel_on:
            self._telemetry_step(t_us, a)

    def _step_end(self, t_ns: int, sent: bool) -> None:
        dt = time.perf_counter_ns() - t_ns
        self._lat[self._lat_i & (_LAT_RING - 1)] = dt
        self._lat_i += 1
        if dt > self._lat_max_ns:
            self._lat_max_ns = dt
        self.steps += 1
        us = dt / 1000.0
        if us > self.wd.p.step_budget_us:
            self.overruns += 1
        self.wd.latency(us)

    def _telemetry_step(self, t_us: int, a: float) -> None:
        try:
            snap = self.controller.snapshot()
            # Controllers without a model (none) have no f_hat: log nothing, not fake zeros.
            f_hat = (snap["f_hat_roll"], snap["f_hat_pitch"]) if "f_hat_roll" in snap else None
            vs = self.vstate
            self.telemetry.step(t_us, vs.x, vs.x_d, self._last_u, vs.u_total, f_hat, snap.get("w_norm"), a)
        except Exception as e:
            log.warning("telemetry step failed, telemetry off: %s", e)
            self._tel_on = False

    # -- send path ------------------------------------------------------------------------
    def _send_offset(self, t_us: int, u0: float, u1: float, *, zero: bool) -> None:
        """SET_ACTUATOR_CONTROL_TARGET per the offset contract (controls[2..7] = 0)."""
        if self._stopping and not zero:
            return
        # Final guard: never send more than the configured authority, never NaN.
        lim = self.authority_limit
        if not (-lim <= u0 <= lim):
            u0 = 0.0 if u0 != u0 else (lim if u0 > 0 else -lim)
        if not (-lim <= u1 <= lim):
            u1 = 0.0 if u1 != u1 else (lim if u1 > 0 else -lim)
        controls = _ZEROS8.copy()
        controls[0] = u0
        controls[1] = u1
        msg = mav.MAVLink_set_actuator_control_target_message(t_us, self.group_mlx, self.target_system,
                                                              self.target_component, controls)
        self.transport.send(self.codec.encode(msg))
        self._last_u[0] = u0
        self._last_u[1] = u1
        if zero:
            self.zero_offsets_sent += 1
            self._zero_left = max(0, self._zero_left - 1)
            self._zero_last_s = time.monotonic()
        else:
            self.offsets_sent += 1

    def _send_heartbeat(self) -> None:
        state = mav.MAV_STATE_ACTIVE if self.wd.state != CUT else mav.MAV_STATE_STANDBY
        msg = mav.MAVLink_heartbeat_message(mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_INVALID,
                                            0, 0, state, 3)
        self.transport.send(self.codec.encode(msg))
        self.heartbeats_sent += 1

    def _request_interval(self, msg_id: int) -> None:
        hz = self.requests.rates_hz[msg_id]
        msg = mav.MAVLink_command_long_message(self.target_system, self.target_component,
                                               mav.MAV_CMD_SET_MESSAGE_INTERVAL,
                                               min(self.requests.attempts, 255),
                                               float(msg_id), 1e6 / hz, 0, 0, 0, 0, 0)
        self.transport.send(self.codec.encode(msg))

    def _statustext(self, text: str) -> None:
        msg = mav.MAVLink_statustext_message(mav.MAV_SEVERITY_WARNING, text.encode("ascii", "replace")[:50])
        self.transport.send(self.codec.encode(msg))
        self.statustexts_sent += 1

    def _connected(self, now: float) -> bool:
        return bool(self.transport is not None and self.transport.up and self._hb_mono is not None
                    and now - self._hb_mono <= self.wd.p.heartbeat_timeout_s)


def _period_ms(hz: float) -> float:
    return 1000.0 / hz if hz > 0 else 0.0


def _num_or_none(v):
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if f == f else None
