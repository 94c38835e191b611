"""sim_link's MAVLink side: the autopilot's link, clocked by the simulation.

:class:`VehicleLink` drives a :class:`sim_link.core.Sim` tick by tick (one tick
per control period of the scenario, 250 Hz by default) and speaks MAVLink 2 as
system 1 component 1 over one transport:

- streams, each scheduled on the sim clock (so also in lockstep): HEARTBEAT
  1 Hz, SYS_STATUS 2 Hz, LOCAL_POSITION_NED 50 Hz, ATTITUDE_TARGET, then
  ACTUATOR_CONTROL_TARGET group 0 (total torque applied = PID + offset), then
  ATTITUDE last, each at the control rate by default;
- MAV_CMD_SET_MESSAGE_INTERVAL (per message id; -1 disables, 0 restores the
  default) and MAV_CMD_REQUEST_MESSAGE / REQUEST_AUTOPILOT_CAPABILITIES
  answered with COMMAND_ACK (other commands: UNSUPPORTED); TIMESYNC answered;
  PARAM_REQUEST_LIST / PARAM_REQUEST_READ answered with a short list;
- SET_ACTUATOR_CONTROL_TARGET with target_system 1, target_component 1 or 0 and
  group_mlx 0 is the offset input (``sim.set_offset``); anything else is
  ignored and counted by reason.

Clock: sim time t = tick * control period. FCU time (time_boot_ms,
time_usec) = t minus the last reboot's epoch.

Real time: tick k starts at wall ``t0 + t_k / speed``. Lockstep: the vehicle
holds at t = 0 until a peer is heard, then after each tick whose ATTITUDE went
out it waits for the SET_ACTUATOR_CONTROL_TARGET whose time_usec equals that
ATTITUDE's time_boot_ms * 1000 (matched on arrival, before receive-side
faults), or for the lockstep timeout [ms, wall], before advancing.
"""

from __future__ import annotations

import asyncio
import csv
import heapq
import math
import sys
import time
from dataclasses import dataclass, field

from . import mavlink_io
from .attitude import quat_to_euler
from .faults import FaultSet
from .mavlink_io import mavlink
from .transports import make_transport

# Default stream intervals [Hz]; "control" means one per tick.
DEFAULT_RATES_HZ = {
    "HEARTBEAT": 1.0,
    "SYS_STATUS": 2.0,
    "LOCAL_POSITION_NED": 50.0,
    "ATTITUDE_TARGET": "control",
    "ACTUATOR_CONTROL_TARGET": "control",
    "ATTITUDE": "control",
}
STREAM_ORDER = tuple(DEFAULT_RATES_HZ)  # ATTITUDE last: answers see the fresh target/torque
STREAM_IDS = {mavlink_io.msg_id(n): n for n in STREAM_ORDER}
ONE_SHOT_IDS = {**STREAM_IDS, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION: "AUTOPILOT_VERSION"}

_ARMED_MODE = (
    mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
    | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
)

RX_LOG_COLUMNS = (
    "wall_time_s", "sim_t_s", "fcu_time_usec", "time_usec", "control0", "control1",
    "group_mlx", "src_system", "src_component", "target_system", "target_component",
    "accepted", "reason",
)


@dataclass
class LinkOptions:
    """How the link runs (the process CLI fills it)."""

    endpoint: str = "udpin:127.0.0.1:14560"
    lockstep: bool = False
    lockstep_timeout_ms: float = 50.0  # [ms, wall] before a tick advances without its answer
    duration_s: float | None = None  # [s, sim]; None: the scenario's duration
    speed: float = 1.0  # real-time factor (ignored in lockstep)
    truth_path: str | None = None
    rx_log_path: str | None = None
    progress_every_s: float = 5.0  # [s, sim] between progress lines on stderr
    seed: int = 0
    signing_key: bytes | None = None  # 32 bytes: sign what we send, verify what we get
    signing_required: bool = False  # with a key: drop unsigned / badly signed frames
    log: object = field(default=None)  # callable(str) for progress; default: stderr


def _get(s, name):
    return s[name] if isinstance(s, dict) else getattr(s, name)


class VehicleLink:
    """Runs one sim over one transport until the duration or a stop request."""

    def __init__(self, sim, scenario, faults: FaultSet, opts: LinkOptions) -> None:
        self.sim = sim
        self.scn = scenario
        self.faults = faults
        self.opts = opts
        self.log = opts.log or (lambda line: print(line, file=sys.stderr, flush=True))
        rate = float(getattr(scenario, "control_rate_hz", 250.0) or 250.0)
        self.tick_us = int(round(1e6 / rate))
        self.dt_s = self.tick_us / 1e6
        dur = opts.duration_s if opts.duration_s is not None else getattr(scenario, "duration_s", None)
        self.duration_s = math.inf if dur is None else float(dur)
        self.enc = mavlink_io.Encoder()
        if opts.signing_key is not None:
            self.enc.sign_with(opts.signing_key)
        self.mav = self.enc.mav
        self.transport = make_transport(opts.endpoint, self._on_data)
        self._decoders: dict[object, mavlink_io.Decoder] = {}
        self._scratch = mavlink_io.Decoder(opts.signing_key, opts.signing_required)  # frames corrupted on the way in
        self._tx_heap: list = []
        self._rx_heap: list = []
        self._heap_seq = 0
        # clock
        self.tick = 0
        self.t_us = 0
        self._reboots = faults.reboots()
        self.boot_epoch_us = 0
        self._reboot_done = 0
        # streams
        self.intervals_us: dict[str, int] = {}
        self._next_due: dict[str, int] = {}
        self._reset_intervals()
        self._was_disarmed = False
        self._armed_initially = bool(sim.armed)
        # lockstep
        self._peer_heard = False
        self._awaited_usec: int | None = None
        self._wake: asyncio.Future | None = None
        self._stop = False
        self.stopped_by = "duration"
        # counters
        self.c = {
            "ticks": 0, "offsets_rx": 0, "offsets_accepted": 0, "lockstep_waits": 0,
            "lockstep_timeouts": 0, "rx_messages": 0, "commands": 0, "timesync": 0,
            "tx_frames": 0, "tx_lost_silent": 0, "rx_errors": 0, "rx_lost_silent": 0, "overruns": 0,
            "peer_heartbeats": 0,
        }
        self.ignored: dict[str, int] = {}
        self.last_offset = (0.0, 0.0)
        self.last_offset_usec = -1
        self._err2_sum = 0.0
        self.params = {
            "SL_OFS_AUTH": float(sim.ap.p.offset_authority),
            "SL_OFS_TMO_MS": float(sim.ap.p.offset_timeout_s) * 1000.0,
            "SL_LOCKSTEP": 1.0 if opts.lockstep else 0.0,
            "SL_RATE_HZ": rate,
        }
        self._sample_tick = -1
        self._sample_cache = None
        self._truth = None
        self._rxlog = None
        self._rxlog_f = None

    # ---------------------------------------------------------------- clock
    @property
    def t_s(self) -> float:
        """Sim time of the current tick [s]."""
        return self.t_us / 1e6

    @property
    def boot_us(self) -> int:
        """FCU time of the current tick [us] (restarts at a reboot)."""
        return self.t_us - self.boot_epoch_us

    def _reset_intervals(self) -> None:
        for name in STREAM_ORDER:
            self.intervals_us[name] = self._default_interval(name)
            self._next_due[name] = self.t_us

    def _default_interval(self, name: str) -> int:
        hz = DEFAULT_RATES_HZ[name]
        return self.tick_us if hz == "control" else max(self.tick_us, int(round(1e6 / hz)))

    # ---------------------------------------------------------------- tx
    def _emit(self, msgs: list, tags: list | None = None) -> None:
        """Encode msgs, pass them through the tx faults, queue/send them now."""
        t = self.t_s
        msgs = self.faults.messages(t, msgs)
        items = []
        for m in msgs:
            frame = self.enc.frame(m)
            tag = (m.get_type(), getattr(m, "time_boot_ms", None))
            items.append((t, frame, tag))
        items = self.faults.packets(t, "tx", items)
        for it in items:
            self._heap_seq += 1
            heapq.heappush(self._tx_heap, (it[0], self._heap_seq, it[1], it[2]))

    def _release_tx(self) -> int | None:
        """Send frames due now; the FCU time [us] of the last ATTITUDE sent, if any."""
        t = self.t_s + 1e-9
        silent = self.faults.silent(self.t_s)
        att_usec = None
        out = []
        while self._tx_heap and self._tx_heap[0][0] <= t:
            _, _, frame, tag = heapq.heappop(self._tx_heap)
            if silent:
                self.c["tx_lost_silent"] += 1
                continue
            out.append(frame)
            if tag is not None and tag[0] == "ATTITUDE":
                att_usec = tag[1] * 1000
        if out:
            # One datagram per tick: fewer syscalls and wake-ups on both sides.
            self.transport.send_batch(out)
            self.c["tx_frames"] += len(out)
        return att_usec

    def _stream_msg(self, name: str, s):
        ms = self.boot_us // 1000
        m = self.mav
        if name == "ATTITUDE":
            return m.attitude_encode(
                ms, _get(s, "roll"), _get(s, "pitch"), _get(s, "yaw"), _get(s, "p"), _get(s, "q"), _get(s, "r")
            )
        if name == "ATTITUDE_TARGET":
            q = [float(v) for v in _get(s, "q_target")]
            rt = _get(s, "rate_target")
            return m.attitude_target_encode(ms, 0, q, float(rt[0]), float(rt[1]), float(rt[2]), float(_get(s, "thrust_target")))
        if name == "ACTUATOR_CONTROL_TARGET":
            tq = _get(s, "torque_total")
            controls = [float(tq[0]), float(tq[1]), float(tq[2]), float(_get(s, "thrust_target")), 0.0, 0.0, 0.0, 0.0]
            return m.actuator_control_target_encode(ms * 1000, 0, controls)
        if name == "LOCAL_POSITION_NED":
            p, v = _get(s, "pos_ned"), _get(s, "vel_ned")
            return m.local_position_ned_encode(ms, float(p[0]), float(p[1]), float(p[2]), float(v[0]), float(v[1]), float(v[2]))
        if name == "HEARTBEAT":
            return self._heartbeat()
        if name == "SYS_STATUS":
            return m.sys_status_encode(0, 0, 0, 0, 16000, -1, 100, 0, 0, 0, 0, 0, 0)
        raise KeyError(name)

    def _armed(self) -> bool:
        return bool(self.sim.armed)

    def _heartbeat(self):
        armed = self._armed()
        mode = _ARMED_MODE | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
        state = mavlink.MAV_STATE_ACTIVE if armed else mavlink.MAV_STATE_STANDBY
        return self.mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_GENERIC, mode, 0, state)

    def _autopilot_version(self):
        caps = (
            mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
            | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
            | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
        )
        return self.mav.autopilot_version_encode(
            caps, (0 << 24) | (1 << 16) | (0 << 8) | 255, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0x51A71A
        )

    def _send_streams(self) -> None:
        due = []
        s = None
        for name in STREAM_ORDER:
            iv = self.intervals_us[name]
            if iv < 0 or self.t_us < self._next_due[name]:
                continue
            nd = self._next_due[name] + iv
            self._next_due[name] = nd if nd > self.t_us else self.t_us + iv
            if s is None and name not in ("HEARTBEAT", "SYS_STATUS"):
                s = self._sample()
            due.append(self._stream_msg(name, s))
        if due:
            self._emit(due)

    # ---------------------------------------------------------------- rx
    def _on_data(self, data: bytes, peer) -> None:
        try:
            self._on_data_inner(data, peer)
        except Exception as e:  # noqa: BLE001 - bad input must never stop the vehicle
            self.c["rx_errors"] += 1
            if self.c["rx_errors"] <= 5:
                self.log(f"sim_link: error handling {len(data)} bytes from {peer}: {e!r}")

    def _on_data_inner(self, data: bytes, peer) -> None:
        dec = self._decoders.get(peer)
        if dec is None:
            dec = self._decoders[peer] = mavlink_io.Decoder(self.opts.signing_key, self.opts.signing_required)
        msgs = dec.feed(data, datagram=self.transport.datagram)
        if not msgs:
            return
        if not self._peer_heard:
            self._peer_heard = True
            self._wakeup("peer")
        items = []
        for m in msgs:
            if (
                self._awaited_usec is not None
                and m.get_msgId() == mavlink.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET
                and m.time_usec == self._awaited_usec
                and m.target_system == mavlink_io.SYSTEM_ID
            ):
                self._awaited_usec = None
                self._wakeup("answer")
            items.append((self.t_s, bytes(m.get_msgbuf()), m))
        if self.faults.silent(self.t_s):
            self.c["rx_lost_silent"] += len(items)
            return
        for it in self.faults.packets(self.t_s, "rx", items):
            if it[0] <= self.t_s + 1e-9:
                self._handle_item(it[1], it[2])
            else:
                self._heap_seq += 1
                heapq.heappush(self._rx_heap, (it[0], self._heap_seq, it[1], it[2]))

    def _release_rx(self) -> None:
        t = self.t_s + 1e-9
        silent = self.faults.silent(self.t_s)
        while self._rx_heap and self._rx_heap[0][0] <= t:
            _, _, frame, msg = heapq.heappop(self._rx_heap)
            if silent:
                self.c["rx_lost_silent"] += 1
            else:
                self._handle_item(frame, msg)

    def _handle_item(self, frame: bytes, msg) -> None:
        if msg is None:  # corrupted on the way in: parse what is left
            for m in self._scratch.feed(frame, datagram=True):
                self._handle(m)
        else:
            self._handle(msg)

    def _ignore(self, reason: str) -> None:
        self.ignored[reason] = self.ignored.get(reason, 0) + 1

    def _handle(self, m) -> None:
        self.c["rx_messages"] += 1
        mid = m.get_msgId()
        if mid == mavlink.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET:
            self._handle_offset(m)
        elif mid == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            self.c["peer_heartbeats"] += 1
        elif mid in (mavlink.MAVLINK_MSG_ID_COMMAND_LONG, mavlink.MAVLINK_MSG_ID_COMMAND_INT):
            if m.target_system in (0, mavlink_io.SYSTEM_ID) and m.target_component in (0, mavlink_io.COMPONENT_ID):
                self._handle_command(m)
        elif mid == mavlink.MAVLINK_MSG_ID_TIMESYNC:
            if m.tc1 == 0:
                self.c["timesync"] += 1
                self._emit([self.mav.timesync_encode(self.boot_us * 1000, m.ts1)])
        elif mid == mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_LIST:
            if m.target_system in (0, mavlink_io.SYSTEM_ID):
                names = list(self.params)
                self._emit([self._param_value(n, i) for i, n in enumerate(names)])
        elif mid == mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_READ:
            if m.target_system in (0, mavlink_io.SYSTEM_ID):
                names = list(self.params)
                pid = m.param_id.rstrip("\x00") if isinstance(m.param_id, str) else ""
                idx = m.param_index if m.param_index >= 0 else (names.index(pid) if pid in names else -1)
                if 0 <= idx < len(names):
                    self._emit([self._param_value(names[idx], idx)])

    def _param_value(self, name: str, index: int):
        return self.mav.param_value_encode(
            name.encode(), float(self.params[name]), mavlink.MAV_PARAM_TYPE_REAL32, len(self.params), index
        )

    def _handle_offset(self, m) -> None:
        self.c["offsets_rx"] += 1
        c0, c1 = float(m.controls[0]), float(m.controls[1])
        if m.target_system != mavlink_io.SYSTEM_ID or m.target_component not in (0, mavlink_io.COMPONENT_ID):
            reason = "foreign_target"
        elif m.group_mlx != 0:
            reason = "group"
        elif not (math.isfinite(c0) and math.isfinite(c1)):
            reason = "non_finite"
        elif not self._armed():
            reason = "disarmed"
        else:
            reason = ""
        accepted = not reason
        if accepted:
            self.sim.set_offset(c0, c1)
            self.c["offsets_accepted"] += 1
            self.last_offset = (c0, c1)
            self.last_offset_usec = int(m.time_usec)
        else:
            self._ignore(reason)
        if self._rxlog is not None:
            self._rxlog.writerow((
                f"{time.time():.6f}", f"{self.t_s:.6f}", self.boot_us, m.time_usec, repr(c0), repr(c1),
                m.group_mlx, m.get_srcSystem(), m.get_srcComponent(), m.target_system, m.target_component,
                int(accepted), reason,
            ))
            self._rxlog_f.flush()

    def _handle_command(self, m) -> None:
        self.c["commands"] += 1
        cmd = m.command
        extra = []
        if cmd == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            mid, iv = int(m.param1), float(m.param2)
            name = STREAM_IDS.get(mid)
            if name is None:
                result = mavlink.MAV_RESULT_DENIED
            elif iv < -0.5:
                self.intervals_us[name] = -1
                result = mavlink.MAV_RESULT_ACCEPTED
            elif iv < 0.5:
                self.intervals_us[name] = self._default_interval(name)
                self._next_due[name] = self.t_us
                result = mavlink.MAV_RESULT_ACCEPTED
            else:
                # Streams run on control ticks: faster than one per tick is capped.
                self.intervals_us[name] = max(self.tick_us, int(round(iv)))
                self._next_due[name] = self.t_us
                result = mavlink.MAV_RESULT_ACCEPTED
        elif cmd == mavlink.MAV_CMD_REQUEST_MESSAGE:
            name = ONE_SHOT_IDS.get(int(m.param1))
            if name is None:
                result = mavlink.MAV_RESULT_DENIED
            else:
                extra.append(self._autopilot_version() if name == "AUTOPILOT_VERSION" else self._stream_msg(name, self._sample()))
                result = mavlink.MAV_RESULT_ACCEPTED
        elif cmd == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            extra.append(self._autopilot_version())
            result = mavlink.MAV_RESULT_ACCEPTED
        else:
            result = mavlink.MAV_RESULT_UNSUPPORTED
        ack = self.mav.command_ack_encode(cmd, result, 0, 0, m.get_srcSystem(), m.get_srcComponent())
        self._emit([ack] + extra)

    # ---------------------------------------------------------------- loop
    def _wakeup(self, why: str) -> None:
        w = self._wake
        if w is not None and not w.done():
            w.set_result(why)

    async def _wait(self, delay_s: float) -> str:
        """Sleep up to delay_s [s, wall]; returns what woke it ('time', 'answer', 'peer', 'stop')."""
        loop = asyncio.get_running_loop()
        self._wake = loop.create_future()
        h = loop.call_later(max(0.0, delay_s), self._wakeup, "time")
        try:
            return await self._wake
        finally:
            h.cancel()
            self._wake = None

    def request_stop(self) -> None:
        """End the run at the next tick (summary and truth file still complete)."""
        self._stop = True
        self.stopped_by = "signal"
        self._wakeup("stop")

    def _state_faults(self) -> None:
        """Reboot and disarm transitions at the current tick."""
        while self._reboot_done < len(self._reboots) and self.t_s + 1e-9 >= self._reboots[self._reboot_done]:
            self.boot_epoch_us = int(round(self._reboots[self._reboot_done] * 1e6))
            self._reboot_done += 1
            self._reset_intervals()
            self.sim.set_offset(0.0, 0.0)
            self.last_offset = (0.0, 0.0)
            self.log(f"sim_link: t={self.t_s:.3f}s autopilot reboot (time_boot_ms restarts)")
        dis = self.faults.disarmed(self.t_s)
        if dis != self._was_disarmed:
            self._was_disarmed = dis
            self.sim.set_armed(False if dis else self._armed_initially)
            self.log(f"sim_link: t={self.t_s:.3f}s {'disarmed' if dis else 're-armed'}")

    def _sample(self):
        """The sim's sample of the current tick (taken once per tick)."""
        if self._sample_tick != self.tick:
            self._sample_cache = self.sim.sample()
            self._sample_tick = self.tick
        return self._sample_cache

    def _truth_row(self) -> None:
        s = self._sample()
        rt, pt, _ = quat_to_euler(*[float(v) for v in _get(s, "q_target")])
        self._err2_sum += (_get(s, "roll") - rt) ** 2 + (_get(s, "pitch") - pt) ** 2
        if self._truth is None:
            return
        row = dict(self.sim.truth())
        row.update(
            fcu_time_usec=self.boot_us,
            offset_rx_roll=self.last_offset[0],
            offset_rx_pitch=self.last_offset[1],
            offset_rx_count=self.c["offsets_accepted"],
            offset_rx_time_usec=self.last_offset_usec,
            faults_active=self.faults.active_mask(self.t_s),
            lockstep_timeouts=self.c["lockstep_timeouts"],
        )
        self._truth.write(row)

    async def start(self) -> str:
        """Open the transport and the output files; returns the bound endpoint."""
        await self.transport.open()
        if self.opts.truth_path:
            from .truth import TruthWriter

            self._truth = TruthWriter(self.opts.truth_path)
        if self.opts.rx_log_path:
            self._rxlog_f = open(self.opts.rx_log_path, "w", newline="", buffering=1)
            self._rxlog = csv.writer(self._rxlog_f)
            self._rxlog.writerow(RX_LOG_COLUMNS)
            self._rxlog_f.flush()
        return self.transport.endpoint

    async def _wait_first_peer(self) -> None:
        """Lockstep: hold at t = 0, heartbeating each wall second, until a peer talks."""
        while not self._peer_heard and not self._stop:
            if self.transport.has_peer():
                self._emit([self._heartbeat()])
                self._release_tx()
            await self._wait(1.0)

    async def run(self) -> dict:
        """Tick until the duration or request_stop(); returns the summary dict."""
        opts = self.opts
        loop = asyncio.get_running_loop()
        if opts.lockstep:
            await self._wait_first_peer()
        wall0 = time.monotonic()  # wall time of the ticking only (not the wait for a peer)
        t0_wall = loop.time()
        next_progress = opts.progress_every_s
        timeout_s = opts.lockstep_timeout_ms / 1000.0
        speed = max(1e-6, opts.speed)
        end_us = math.inf if math.isinf(self.duration_s) else int(round(self.duration_s * 1e6))
        try:
            while not self._stop and self.t_us < end_us:
                self._state_faults()
                self._release_rx()
                if not self.faults.silent(self.t_s):
                    self._send_streams()
                att_usec = self._release_tx()
                if opts.lockstep and self._peer_heard and att_usec is not None:
                    self.c["lockstep_waits"] += 1
                    self._awaited_usec = att_usec
                    why = await self._wait(timeout_s)
                    if why == "time":
                        self.c["lockstep_timeouts"] += 1
                    self._awaited_usec = None
                elif not opts.lockstep:
                    deadline = t0_wall + (self.t_us + self.tick_us) / 1e6 / speed
                    now = loop.time()
                    if deadline - now < -0.5:
                        # far behind (machine stalled): re-anchor rather than burst
                        self.c["overruns"] += 1
                        t0_wall = now - (self.t_us + self.tick_us) / 1e6 / speed
                    elif deadline > now:
                        await self._wait(deadline - now)
                    else:
                        self.c["overruns"] += 1
                self._truth_row()
                self.sim.advance(self.dt_s)
                self.tick += 1
                self.t_us += self.tick_us
                self.c["ticks"] += 1
                if self.t_s + 1e-9 >= next_progress:
                    next_progress += opts.progress_every_s
                    w = time.monotonic() - wall0
                    self.log(
                        f"sim_link: t={self.t_s:.1f}s wall={w:.1f}s offsets_rx={self.c['offsets_rx']} "
                        f"accepted={self.c['offsets_accepted']} lockstep_timeouts={self.c['lockstep_timeouts']}"
                    )
        finally:
            wall = time.monotonic() - wall0
            self.close()
        return self.summary(wall)

    def summary(self, wall_s: float) -> dict:
        ticks = self.c["ticks"]
        dec_bad = sum(d.bad_frames for d in self._decoders.values()) + self._scratch.bad_frames
        return {
            "scenario": getattr(self.scn, "name", "?"),
            "endpoint": self.transport.endpoint,
            "lockstep": self.opts.lockstep,
            "seed": self.opts.seed,
            "ticks": ticks,
            "sim_s": round(self.t_s, 6),
            "wall_s": round(wall_s, 3),
            "speed_x": round(self.t_s / wall_s, 3) if wall_s > 0 else None,
            "offsets_rx": self.c["offsets_rx"],
            "offsets_accepted": self.c["offsets_accepted"],
            "offsets_ignored": dict(self.ignored),
            "lockstep_waits": self.c["lockstep_waits"],
            "lockstep_timeouts": self.c["lockstep_timeouts"],
            "att_rms_deg": round(math.degrees(math.sqrt(self._err2_sum / ticks)), 4) if ticks else None,
            "tx_frames": self.c["tx_frames"],
            "tx_dropped_transport": self.transport.stats["tx_dropped"],
            "transport": dict(self.transport.stats),
            "tx_lost_silent": self.c["tx_lost_silent"],
            "rx_messages": self.c["rx_messages"],
            "rx_bad_frames": dec_bad,
            "rx_signing_rejected": sum(d.signing_rejected for d in self._decoders.values())
            + self._scratch.signing_rejected,
            "signing": self.opts.signing_key is not None,
            "peer_heartbeats": self.c["peer_heartbeats"],
            "intervals_us": dict(self.intervals_us),
            "rx_lost_silent": self.c["rx_lost_silent"],
            "rx_errors": self.c["rx_errors"],
            "commands": self.c["commands"],
            "overruns": self.c["overruns"],
            "faults": [f.describe() for f in self.faults.faults],
            "stopped_by": self.stopped_by,
        }

    def close(self) -> None:
        self.transport.close()
        if self._truth is not None:
            self._truth.close()
            self._truth = None
        if self._rxlog_f is not None:
            self._rxlog_f.close()
            self._rxlog_f = None
            self._rxlog = None
