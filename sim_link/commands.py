"""sim_link's command and parameter responder (the vehicle side; the companion stand-in is :mod:`.responder`).

:meth:`CommandResponder.handle` takes one received message and returns the
messages that answer it (an empty list: none):

- COMMAND_LONG / COMMAND_INT to system 1 (or 0), component 1 (or 0): a
  COMMAND_ACK to its sender, MAV_RESULT_ACCEPTED / DENIED / UNSUPPORTED.
  MAV_CMD_SET_MESSAGE_INTERVAL (param1 message id, param2 interval [us]: -1
  disables, 0 restores the default; unknown ids DENIED) goes to the
  :class:`~.streams.StreamSchedule`; MAV_CMD_REQUEST_MESSAGE (a stream or
  AUTOPILOT_VERSION) and MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES follow their
  ACK with that message; any other command is UNSUPPORTED.
- TIMESYNC requests (tc1 = 0): answered with tc1 = FCU time [ns].
- PARAM_REQUEST_LIST / PARAM_REQUEST_READ to system 1 (or 0): PARAM_VALUE
  (REAL32) from the short list ``params``.
"""

from __future__ import annotations

from . import mavlink_io
from .clock import SimClock
from .mavlink_io import mavlink
from .streams import STREAM_IDS, StreamSchedule

ONE_SHOT_IDS = {**STREAM_IDS, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION: "AUTOPILOT_VERSION"}


def autopilot_version(mav):
    """AUTOPILOT_VERSION: MAVLink 2, COMMAND_INT, float params; firmware 0.1.0 (official)."""
    caps = (
        mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
        | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    )
    return mav.autopilot_version_encode(
        caps, (0 << 24) | (1 << 16) | (0 << 8) | 255, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0x51A71A
    )


class CommandResponder:
    """Answers commands, TIMESYNC and the parameter protocol; see the module docstring. Counters: commands, timesync."""

    def __init__(self, mav, clock: SimClock, schedule: StreamSchedule, params: dict[str, float], stream_now) -> None:
        """stream_now(name): the stream's message for the current tick (MAV_CMD_REQUEST_MESSAGE)."""
        self.mav = mav
        self.clock = clock
        self.schedule = schedule
        self.params = params
        self._stream_now = stream_now
        self.commands = 0
        self.timesync = 0

    def handle(self, m) -> list:
        """The answers to message m (none for messages that are not ours to answer)."""
        mid = m.get_msgId()
        if mid in (mavlink.MAVLINK_MSG_ID_COMMAND_LONG, mavlink.MAVLINK_MSG_ID_COMMAND_INT):
            if m.target_system in (0, mavlink_io.SYSTEM_ID) and m.target_component in (0, mavlink_io.COMPONENT_ID):
                return self._command(m)
        elif mid == mavlink.MAVLINK_MSG_ID_TIMESYNC:
            if m.tc1 == 0:
                self.timesync += 1
                return [self.mav.timesync_encode(self.clock.boot_us * 1000, m.ts1)]
        elif mid == mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_LIST:
            if m.target_system in (0, mavlink_io.SYSTEM_ID):
                return [self._param_value(n, i) for i, n in enumerate(self.params)]
        elif mid == mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_READ:
            if m.target_system in (0, mavlink_io.SYSTEM_ID):
                names = list(self.params)
                pid = m.param_id.rstrip("\x00") if isinstance(m.param_id, str) else ""
                idx = m.param_index if m.param_index >= 0 else (names.index(pid) if pid in names else -1)
                if 0 <= idx < len(names):
                    return [self._param_value(names[idx], idx)]
        return []

    def _param_value(self, name: str, index: int):
        return self.mav.param_value_encode(
            name.encode(), float(self.params[name]), mavlink.MAV_PARAM_TYPE_REAL32, len(self.params), index
        )

    def _command(self, m) -> list:
        self.commands += 1
        cmd = m.command
        extra = []
        if cmd == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            known = self.schedule.set_interval(int(m.param1), float(m.param2), self.clock.t_us)
            result = mavlink.MAV_RESULT_ACCEPTED if known else mavlink.MAV_RESULT_DENIED
        elif cmd == mavlink.MAV_CMD_REQUEST_MESSAGE:
            name = ONE_SHOT_IDS.get(int(m.param1))
            if name is None:
                result = mavlink.MAV_RESULT_DENIED
            else:
                extra.append(autopilot_version(self.mav) if name == "AUTOPILOT_VERSION" else self._stream_now(name))
                result = mavlink.MAV_RESULT_ACCEPTED
        elif cmd == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            extra.append(autopilot_version(self.mav))
            result = mavlink.MAV_RESULT_ACCEPTED
        else:
            result = mavlink.MAV_RESULT_UNSUPPORTED
        ack = self.mav.command_ack_encode(cmd, result, 0, 0, m.get_srcSystem(), m.get_srcComponent())
        return [ack] + extra
