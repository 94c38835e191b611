"""sim_link's telemetry streams: which message goes out at which tick, and how each is encoded.

- :class:`StreamSchedule` (pure): one interval [us] per stream, on the sim
  clock (so also in lockstep); defaults in :data:`DEFAULT_RATES_HZ`, where
  "control" means one per tick. :meth:`StreamSchedule.set_interval` is
  MAV_CMD_SET_MESSAGE_INTERVAL's meaning: -1 disables, 0 restores the
  default, anything else is the interval [us], capped at one per tick.
  Streams due at the same tick go out in :data:`STREAM_ORDER`.
- :func:`stream_message` and :func:`heartbeat`: the MAVLink message of a
  stream from the sim's sample of the tick.
"""

from __future__ import annotations

from . import mavlink_io
from .mavlink_io import mavlink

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
SAMPLE_FREE = ("HEARTBEAT", "SYS_STATUS")  # streams that need no sample of the sim

_ARMED_MODE = (
    mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
    | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
)


class StreamSchedule:
    """Interval and next due time of every stream; see the module docstring."""

    def __init__(self, tick_us: int) -> None:
        self.tick_us = tick_us  # control period [us]
        self.intervals_us: dict[str, int] = {}  # -1: disabled
        self._next_due: dict[str, int] = {}  # sim time [us]
        self.reset(0)

    def default_interval(self, name: str) -> int:
        """The stream's default interval [us]."""
        hz = DEFAULT_RATES_HZ[name]
        return self.tick_us if hz == "control" else max(self.tick_us, int(round(1e6 / hz)))

    def reset(self, t_us: int) -> None:
        """Every stream back to its default interval, due at sim time t_us [us] (start, autopilot reboot)."""
        for name in STREAM_ORDER:
            self.intervals_us[name] = self.default_interval(name)
            self._next_due[name] = t_us

    def due(self, t_us: int) -> list[str]:
        """The streams due at sim time t_us [us], in STREAM_ORDER; each is scheduled for its next time."""
        names = []
        for name in STREAM_ORDER:
            iv = self.intervals_us[name]
            if iv < 0 or t_us < self._next_due[name]:
                continue
            nd = self._next_due[name] + iv
            self._next_due[name] = nd if nd > t_us else t_us + iv
            names.append(name)
        return names

    def set_interval(self, msg_id: int, interval_us: float, t_us: int) -> bool:
        """MAV_CMD_SET_MESSAGE_INTERVAL at sim time t_us [us]; False if msg_id is not a stream."""
        name = STREAM_IDS.get(msg_id)
        if name is None:
            return False
        if interval_us < -0.5:
            self.intervals_us[name] = -1
        elif interval_us < 0.5:
            self.intervals_us[name] = self.default_interval(name)
            self._next_due[name] = t_us
        else:
            # Streams run on control ticks: faster than one per tick is capped.
            self.intervals_us[name] = max(self.tick_us, int(round(interval_us)))
            self._next_due[name] = t_us
        return True


def sample_value(s, name: str):
    """Field ``name`` of a sim sample (a Sample, or a dict from a stand-in sim)."""
    return s[name] if isinstance(s, dict) else getattr(s, name)


def heartbeat(mav, armed: bool):
    """HEARTBEAT of a quadrotor, armed or standby."""
    mode = _ARMED_MODE | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
    state = mavlink.MAV_STATE_ACTIVE if armed else mavlink.MAV_STATE_STANDBY
    return mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_GENERIC, mode, 0, state)


def stream_message(mav, name: str, s, boot_us: int, armed: bool):
    """The stream ``name``'s message from sample s (None will do for SAMPLE_FREE streams) at FCU time boot_us [us]."""
    ms = boot_us // 1000
    m, g = mav, sample_value
    if name == "ATTITUDE":
        return m.attitude_encode(ms, g(s, "roll"), g(s, "pitch"), g(s, "yaw"), g(s, "p"), g(s, "q"), g(s, "r"))
    if name == "ATTITUDE_TARGET":
        q = [float(v) for v in g(s, "q_target")]
        rt = g(s, "rate_target")
        return m.attitude_target_encode(ms, 0, q, float(rt[0]), float(rt[1]), float(rt[2]), float(g(s, "thrust_target")))
    if name == "ACTUATOR_CONTROL_TARGET":
        tq = g(s, "torque_total")
        controls = [float(tq[0]), float(tq[1]), float(tq[2]), float(g(s, "thrust_target")), 0.0, 0.0, 0.0, 0.0]
        return m.actuator_control_target_encode(ms * 1000, 0, controls)
    if name == "LOCAL_POSITION_NED":
        p, v = g(s, "pos_ned"), g(s, "vel_ned")
        return m.local_position_ned_encode(ms, float(p[0]), float(p[1]), float(p[2]), float(v[0]), float(v[1]), float(v[2]))
    if name == "HEARTBEAT":
        return heartbeat(mav, armed)
    if name == "SYS_STATUS":
        return m.sys_status_encode(0, 0, 0, 0, 16000, -1, 100, 0, 0, 0, 0, 0, 0)
    raise KeyError(name)
