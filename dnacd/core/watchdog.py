"""The watchdog: a pure state machine that decides the augmentation's authority.

No I/O, no asyncio, no clock of its own: the daemon feeds it observations and
the time, and sends whatever it decides. Two clocks, each where it belongs:

- FCU time t_us [us] (the autopilot's clock) for rules about the vehicle's
  data: target/torque staleness relative to the newest ATTITUDE, saturation
  and tracking-error durations, the hold time and the ramp. So lockstep runs
  are deterministic and a slow companion cannot stretch them.
- a monotonic clock now_s [s] for staleness when no data arrives at all
  (ATTITUDE stale, heartbeat lost): then the FCU clock stops too. ATTITUDE
  staleness is also judged on the FCU clock, between two samples: a hole in
  the stream is caught even when the loop wakes only after the next sample.

States: ``cut`` (authority 0), ``ramping`` (0 -> 1 over ramp_s), ``engaged``
(authority 1). Any active cause in ramping/engaged cuts at once. From cut,
re-engagement starts only after every cause has been clear for hold_s of FCU
time; then the authority ramps linearly (bumpless). The daemon, on a cut,
sends ``zero_offsets`` zero offsets and then nothing until re-engaged.

Causes (reason codes, in reporting priority order) are in :data:`REASONS`;
see docs/watchdog.md for each one's rule and how it clears.
"""

from __future__ import annotations

import dataclasses
from collections import deque
from dataclasses import dataclass

from dnacd.control.health import Health
from dnacd.core.params import Params, param, parse_table

REASONS = (
    "operator",          # an operator asked (CLI / control socket); clears on resume
    "latched",           # latch_after cuts for one harm reason: off until an operator resume
    "link_lost",         # the transport is down (serial unplugged); clears when reopened
    "fcu_reboot",        # FCU time went backwards; clears at the next valid ATTITUDE
    "disarmed",          # the autopilot's HEARTBEAT says disarmed
    # Who flies (ROSflight's ROSFLIGHT_STATUS, :meth:`Watchdog.fcu_mode`); each clears with the report that says so.
    "pilot_override",    # the RC sticks / override switch have roll or pitch: the pilot flies the PID alone
    "fcu_failsafe",      # the autopilot is in failsafe
    "not_offboard",      # roll/pitch are not flown by the companion's setpoints (require_offboard)
    "control_mode",      # the attitude loop does not track angles (rates, pass-through) or its mode is unknown
    "bad_input",         # non-finite / out-of-range ATTITUDE; clears at the next valid one
    "controller_fault",  # controller.fault after an update; clears at the next valid ATTITUDE
    "trainer_dead",      # controller.health().trainer_alive is False
    "trainer_hang",      # controller.health().busy_s > hang_timeout_s
    "overrun",           # >= overrun_limit of the last overrun_window steps over step_budget_us
    "divergence",        # rate or attitude error beyond the divergence envelope longer than divergence_s
    "oscillation",       # on one axis, the offset and the body rate both swing oscillation_swings times in a window
    "saturation_share",  # offset at the authority limit more than saturation_share of the last saturation_window_s
    "saturation",        # offset at the authority limit longer than saturation_s
    "tracking_error",    # |x - x_d| above tracking_error_deg longer than tracking_error_s
    "heartbeat_lost",    # no autopilot HEARTBEAT for heartbeat_timeout_s (monotonic)
    "attitude_stale",    # no ATTITUDE for attitude_timeout_ms (monotonic, or between two samples' FCU times)
    "target_stale",      # newest ATTITUDE_TARGET older than target_timeout_ms (FCU)
    "torque_stale",      # newest ACTUATOR_CONTROL_TARGET older than torque_timeout_ms (FCU)
)

CUT, RAMPING, ENGAGED = "cut", "ramping", "engaged"

# The reasons that judge what the augmentation does to the vehicle: repeated cuts
# for one of them back off (longer holds, then latched off). The others are the
# link's, the operator's or the autopilot's (a disarm on landing is not the
# controller's fault) and always re-engage after hold_s.
HARM_REASONS = ("controller_fault", "divergence", "oscillation", "saturation_share", "saturation",
                "tracking_error")
_DEG = 0.017453292519943295


@dataclass(frozen=True)
class TrainerParams(Params):
    """The ``[trainer]`` section: how the watchdog judges the background trainer."""

    SECTION = "trainer"

    hang_timeout_s: float = param(10.0, unit="s", range=(0.1, 3600.0),
                                  doc="A training cycle busy longer than this counts as a hung trainer "
                                      "(watchdog cut).")


@dataclass(frozen=True)
class WatchdogParams(Params):
    """The ``[watchdog]`` section: the thresholds of the cut rules (docs/watchdog.md).

    reboot_threshold_ms and zero_offsets are read by the daemon (VehicleState,
    the zeros it sends on a cut); hang_timeout_s is not a [watchdog] key: it
    comes from [trainer] (:meth:`from_config`).
    """

    SECTION = "watchdog"

    attitude_timeout_ms: float = param(50.0, unit="ms", range=(1.0, 10000.0),
                                       doc="Cut when no ATTITUDE has arrived for this long (monotonic clock), "
                                           "or when a sample comes this long after the one before (FCU clock).")
    target_timeout_ms: float = param(50.0, unit="ms", range=(1.0, 10000.0),
                                     doc="Cut when the newest ATTITUDE_TARGET is this much older than the "
                                         "newest ATTITUDE (FCU clock).")
    torque_timeout_ms: float = param(50.0, unit="ms", range=(1.0, 10000.0),
                                     doc="Cut when the newest ACTUATOR_CONTROL_TARGET is this much older than "
                                         "the newest ATTITUDE (FCU clock).")
    heartbeat_timeout_s: float = param(3.0, unit="s", range=(0.1, 60.0),
                                       doc="Cut when no autopilot HEARTBEAT has arrived for this long "
                                           "(monotonic clock).")
    saturation_s: float = param(2.0, unit="s", range=(0.01, 600.0),
                                doc="Cut when an offset sits at the authority limit longer than this (FCU clock).")
    saturation_share: float = param(0.5, unit="1", range=(0.01, 1.0),
                                    doc="Cut when an offset sat at the authority limit for more than this share "
                                        "of the last saturation_window_s (FCU clock).")
    saturation_window_s: float = param(1.0, unit="s", range=(0.05, 600.0),
                                       doc="The sliding window of the saturation_share rule.")
    oscillation_amplitude: float = param(0.3, unit="1", range=(0.01, 1.0),
                                         doc="A swing: the high-passed offset crosses from below -A to above +A or "
                                             "back, A = this x the authority limit [normalized torque].")
    oscillation_hp_s: float = param(0.1, unit="s", range=(0.001, 10.0),
                                    doc="Time constant of the high-pass filters of the offset and the body rate "
                                        "(the slow part an adaptive term is meant to hold is removed).")
    oscillation_rate_radps: float = param(0.3, unit="rad/s", range=(0.001, 100.0),
                                          doc="A swing of the body rate: its high-passed value crosses from below "
                                              "-this to above +this or back.")
    oscillation_swings: int = param(3, unit="swings", range=(2, 1000),
                                    doc="Cut when, on one axis, both the offset and the body rate make this many "
                                        "swings within oscillation_window_s.")
    oscillation_window_s: float = param(0.5, unit="s", range=(0.01, 60.0),
                                        doc="The sliding window the oscillation swings are counted over "
                                            "(FCU clock).")
    divergence_rate_radps: float = param(4.0, unit="rad/s", range=(0.1, 100.0),
                                         doc="Divergence envelope: body-rate error |dx/dt - dx_d/dt| per axis.")
    divergence_att_deg: float = param(30.0, unit="deg", range=(0.1, 180.0),
                                      doc="Divergence envelope: attitude error |x - x_d| per axis.")
    divergence_s: float = param(0.02, unit="s", range=(0.0, 10.0),
                                doc="Cut when the rate or attitude error stays beyond its envelope longer than "
                                    "this (FCU clock).")
    tracking_error_deg: float = param(15.0, unit="deg", range=(0.1, 180.0),
                                      doc="Tracking-error limit |x - x_d| per axis.")
    tracking_error_s: float = param(0.5, unit="s", range=(0.0, 600.0),
                                    doc="Cut when the tracking error exceeds its limit longer than this "
                                        "(FCU clock).")
    backoff_factor: float = param(2.0, unit="1", range=(1.0, 100.0),
                                  doc="Each repeated cut for the same harm reason multiplies the hold before "
                                      "re-engaging by this.")
    latch_after: int = param(3, unit="cuts", range=(1, 1000),
                             doc="After this many cuts for the same harm reason the augmentation stays off "
                                 "until `dnacd resume`.")
    backoff_reset_s: float = param(60.0, unit="s", range=(0.0, 86400.0),
                                   doc="Fully engaged this long (FCU clock) without a cut forgets the earlier "
                                       "cuts' back-off.")
    step_budget_us: float = param(2000.0, unit="us", range=(10.0, 1e6),
                                  doc="A control step (datagram in -> offset out) longer than this is an overrun.")
    overrun_window: int = param(50, unit="steps", range=(1, 100000),
                                doc="Overruns are counted over the last this-many steps.")
    overrun_limit: int = param(10, unit="steps", range=(1, 100000),
                               doc="Cut when this many overruns fall within the window.")
    reboot_threshold_ms: float = param(500.0, unit="ms", range=(1.0, 1e7),
                                       doc="FCU time going backwards by more than this is an autopilot reboot "
                                           "(less: a reordered sample, dropped).")
    hold_s: float = param(1.0, unit="s", range=(0.0, 600.0),
                          doc="A cut cause must have cleared for this long (FCU clock) before re-engaging.")
    ramp_s: float = param(2.0, unit="s", range=(0.0, 600.0),
                          doc="Authority ramps 0 -> 1 over this long after re-engaging (FCU clock).")
    harm_hold_s: float = param(1.0, unit="s", range=(0.0, 600.0),
                               doc="After a cut for a harm reason the hold is at least this (x the back-off), "
                                   "whatever hold_s says: a short start-up hold never re-engages a harmful "
                                   "augmentation at once.")
    harm_ramp_s: float = param(2.0, unit="s", range=(0.0, 600.0),
                               doc="After a cut for a harm reason the ramp is at least this long, whatever "
                                   "ramp_s says.")
    zero_offsets: int = param(3, unit="frames", range=(1, 100),
                              doc="Zero offsets sent after a cut, then nothing until re-engaged.")
    require_offboard: bool = param(True, unit="",
                                   doc="Cut unless the autopilot's roll/pitch come from offboard setpoints "
                                       "(ROSflight: ROSFLIGHT_STATUS offboard); false also augments manual "
                                       "angle-mode flight, if the firmware allows it.")
    # Not a [watchdog] key (no param()): set from [trainer] hang_timeout_s.
    hang_timeout_s: float = TrainerParams.hang_timeout_s

    def check(self) -> None:
        if self.overrun_limit > self.overrun_window:
            raise self.fail("overrun_limit", f"exceeds watchdog.overrun_window={self.overrun_window!r}; "
                                             "allowed: limit <= window")

    @classmethod
    def from_config(cls, watchdog: "WatchdogParams | dict", trainer: "TrainerParams | dict | None" = None
                    ) -> "WatchdogParams":
        """The watchdog's thresholds from the validated [watchdog] and [trainer] sections."""
        wd = parse_table(cls, watchdog)
        if trainer is None:
            return wd
        return dataclasses.replace(wd, hang_timeout_s=parse_table(TrainerParams, trainer).hang_timeout_s)


class _Sustained:
    """The largest value a signal held for a whole window: max over t of the
    minimum over (t - window, t] (a sliding minimum, O(1) amortized per sample).
    What a rule "above X for longer than window" compares, so its peak is the
    margin to that rule, not to one noisy sample."""

    __slots__ = ("window_us", "q", "start", "peak")

    def __init__(self, window_us: float) -> None:
        self.window_us = window_us
        self.q: deque = deque()  # (t_us, value) of the window, values increasing
        self.start: int | None = None  # the first sample since reset [us]
        self.peak = 0.0

    def add(self, t_us: int, v: float) -> None:
        q = self.q
        if self.start is None:
            self.start = t_us
        while q and q[-1][1] >= v:
            q.pop()
        q.append((t_us, v))
        lo = t_us - self.window_us
        while q[0][0] < lo:
            q.popleft()
        if self.start <= lo and q[0][1] > self.peak:  # only a window the samples cover
            self.peak = q[0][1]

    def reset(self) -> None:
        self.q.clear()
        self.start = None


class _Swings:
    """Swings of one signal: a first-order high-pass (time constant hp_us) through
    a hysteresis band +-band; each crossing from one side of the band to the other
    is a swing; :meth:`add` returns how many fall within the last window_us.
    The high-pass removes what an adaptive term is meant to hold (a slowly
    varying offset, the trajectory's own rates); independent of the authority
    limit being reached: a limit cycle at 60 % of the authority swings too."""

    __slots__ = ("hp_us", "window_us", "lp", "side", "times", "peak_hp")

    def __init__(self, hp_us: float, window_us: float) -> None:
        self.hp_us = hp_us
        self.window_us = window_us
        self.times: deque = deque()  # FCU times [us] of the swings within the window
        self.peak_hp = 0.0
        self.reset()

    def reset(self) -> None:
        self.lp = None  # the low-pass state; starts at the first sample (no spurious step)
        self.side = 0  # -1, 0, +1
        self.times.clear()

    def add(self, t_us: int, dt_us: int, x: float, band: float) -> int:
        lp = self.lp
        lp = x if lp is None else lp + (x - lp) * (dt_us / (self.hp_us + dt_us))
        self.lp = lp
        hp = x - lp
        if abs(hp) > self.peak_hp:
            self.peak_hp = abs(hp)
        side = 1 if hp >= band else (-1 if hp <= -band else 0)
        q = self.times
        if side and side != self.side:
            if self.side:
                q.append(t_us)
            self.side = side
        lo = t_us - self.window_us
        while q and q[0] <= lo:
            q.popleft()
        return len(q)


class Watchdog:
    """The state machine. Feed it, then call :meth:`evaluate`.

    Public read-only attributes: state, authority (0..1), active (set of
    reasons active now), last_cut_reason, cuts {reason: count of cuts it
    caused}, triggers {reason: count of times it became active}, backoff
    {harm reason: its cuts since the back-off was last forgotten}, latched (the
    harm reason that latched the augmentation off, or None), peaks {statistic:
    largest value seen, in the unit of its threshold} (how close a flight came
    to each rule: docs/watchdog.md).
    """

    def __init__(self, params: WatchdogParams | None = None) -> None:
        self.p = params or WatchdogParams()
        p = self.p
        self._att_timeout_s = p.attitude_timeout_ms * 1e-3
        self._target_timeout_us = p.target_timeout_ms * 1e3
        self._torque_timeout_us = p.torque_timeout_ms * 1e3
        self._sat_us = p.saturation_s * 1e6
        self._track_rad = p.tracking_error_deg * _DEG
        self._track_us = p.tracking_error_s * 1e6
        self._div_rate = p.divergence_rate_radps
        self._div_att = p.divergence_att_deg * _DEG
        self._div_us = p.divergence_s * 1e6
        self._share_win_us = p.saturation_window_s * 1e6
        self._osc_win_us = p.oscillation_window_s * 1e6
        self._osc_hp_us = p.oscillation_hp_s * 1e6
        self._reset_us = p.backoff_reset_s * 1e6
        self._hold_us = p.hold_s * 1e6
        self._ramp_us = p.ramp_s * 1e6
        self._harm_hold_us = max(p.hold_s, p.harm_hold_s) * 1e6
        self._harm_ramp_us = max(p.ramp_s, p.harm_ramp_s) * 1e6
        self.state = CUT
        self.authority = 0.0
        self.last_cut_reason: str | None = "startup"
        self.cuts: dict[str, int] = {}
        self.triggers: dict[str, int] = {}
        # Causes set by observations (latched until their clearing rule).
        self._flag = {r: False for r in REASONS}
        self.active: set[str] = set()
        self._att_mono: float | None = None
        self._att_timeout_us = p.attitude_timeout_ms * 1e3
        self._att_gap = False  # the newest ATTITUDE came attitude_timeout_ms of FCU time after the one before
        self._hb_mono: float | None = None
        self._armed = False
        self._t_us: int | None = None
        self._t_target_us: int | None = None
        self._t_torque_us: int | None = None
        self._sat_since: int | None = None
        self._track_since: int | None = None
        self._overruns = [False] * p.overrun_window
        self._overrun_i = 0
        self._overrun_n = 0
        self._clear_since: int | None = None
        self._ramp_start: int | None = None
        # divergence: since when [FCU us] the rate / attitude error is beyond its envelope
        self._rate_err = 0.0
        self._att_err = 0.0
        self._div_since: int | None = None
        # saturation_share: (t_us, us at the limit in the step ending at t_us), oldest first
        self._share_q: deque = deque()
        self._share_us = 0
        self._out_t_us: int | None = None
        self._limit = 0.0  # the authority limit of the last output [normalized torque]
        # oscillation, per axis: swings of the offset sent and of the body rate
        self._osc_u = (_Swings(self._osc_hp_us, self._osc_win_us), _Swings(self._osc_hp_us, self._osc_win_us))
        self._osc_w = (_Swings(self._osc_hp_us, self._osc_win_us), _Swings(self._osc_hp_us, self._osc_win_us))
        # back-off of repeated harm cuts
        self.backoff: dict[str, int] = {}
        self.latched: str | None = None
        self._engaged_since: int | None = None
        self._pk_rate = _Sustained(self._div_us)
        self._pk_att = _Sustained(self._div_us)
        self._pk_track = _Sustained(self._track_us)
        self._peaks = {"rate_error_radps": 0.0, "attitude_error_deg": 0.0, "tracking_error_deg": 0.0,
                      "saturation_share": 0.0, "oscillation_hp": 0.0, "oscillation_rate_radps": 0.0,
                      "oscillation_swings": 0}

    # -- observations ----------------------------------------------------------
    def attitude(self, now_s: float, t_us: int) -> None:
        """A valid ATTITUDE at FCU time t_us [us], received at now_s [monotonic s].
        Clears the one-shot causes (reboot, bad input, controller fault).
        A sample more than attitude_timeout_ms of FCU time after the one
        before makes ``attitude_stale`` active until the next sample: samples
        were lost that long (the vehicle's offset hold may have run out), so
        the offsets resume through hold and ramp, not with a step."""
        self._att_mono = now_s
        prev = self._t_us
        self._att_gap = prev is not None and t_us - prev > self._att_timeout_us
        self._t_us = t_us
        f = self._flag
        f["fcu_reboot"] = f["bad_input"] = f["controller_fault"] = False

    def target(self, t_us: int) -> None:
        """A valid ATTITUDE_TARGET at FCU time t_us [us]."""
        self._t_target_us = t_us

    def torque(self, t_us: int) -> None:
        """A valid ACTUATOR_CONTROL_TARGET at FCU time t_us [us]."""
        self._t_torque_us = t_us

    def heartbeat(self, now_s: float, armed: bool) -> None:
        """An autopilot HEARTBEAT at now_s [monotonic s]."""
        self._hb_mono = now_s
        self._armed = bool(armed)

    def reboot(self, t_target_us: int | None = None, t_torque_us: int | None = None) -> None:
        """The FCU clock went backwards: FCU-time rules restart from the new
        clock; t_target_us / t_torque_us: the newest samples on the new clock
        (None if none yet)."""
        self._flag["fcu_reboot"] = True
        self._t_target_us = t_target_us
        self._t_torque_us = t_torque_us
        self._sat_since = self._track_since = self._div_since = None
        self._clear_since = None
        self._ramp_start = None
        self._engaged_since = None
        for s in (self._pk_rate, self._pk_att, self._pk_track):
            s.reset()
        self._reset_output_rules()

    def bad_input(self) -> None:
        """An ATTITUDE sample was non-finite or out of range (and dropped)."""
        self._flag["bad_input"] = True

    def tracking(self, t_us: int, err_rad: float, rate_err_radps: float | None = None) -> None:
        """Tracking error max|x - x_d| [rad] and body-rate error max|dx/dt - dx_d/dt|
        [rad/s] (None: not known, only the attitude judges divergence) at FCU time
        t_us (every valid step, also while cut: a diverging vehicle is not re-engaged)."""
        r = 0.0 if rate_err_radps is None else rate_err_radps
        self._pk_rate.add(t_us, r)
        self._pk_att.add(t_us, err_rad)
        self._pk_track.add(t_us, err_rad)
        if r > self._div_rate or err_rad > self._div_att:
            if self._div_since is None:
                self._div_since = t_us
            self._flag["divergence"] = t_us - self._div_since >= self._div_us
        else:
            self._div_since = None
            self._flag["divergence"] = False
        if err_rad > self._track_rad:
            if self._track_since is None:
                self._track_since = t_us
            self._flag["tracking_error"] = t_us - self._track_since > self._track_us
        else:
            self._track_since = None
            self._flag["tracking_error"] = False

    def output(self, t_us: int, u0: float, u1: float, limit: float, fault: bool, scale: float = 1.0,
               rate0: float = 0.0, rate1: float = 0.0) -> bool:
        """The controller's output [normalized torque] (before authority scaling)
        at t_us, its authority limit, its fault flag (only while it runs) and the
        authority it is sent with (0..1: the ramp). The saturation rules judge
        the output (the controller pinned at its limit); the oscillation rule the
        offset sent, u x scale (what acts on the vehicle: a start transient
        during the ramp is not an oscillation of the vehicle), together with
        the body rates rate0, rate1 [rad/s] (roll, pitch Euler rates) of the step.
        Returns True if a cause changed (only then can evaluate() decide anew)."""
        f = self._flag
        before = (f["controller_fault"], f["saturation"], f["saturation_share"], f["oscillation"])
        if fault:
            f["controller_fault"] = True
        self._limit = limit
        lim = limit * 0.999
        at_limit = abs(u0) >= lim or abs(u1) >= lim
        if at_limit:
            if self._sat_since is None:
                self._sat_since = t_us
            f["saturation"] = t_us - self._sat_since > self._sat_us
        else:
            self._sat_since = None
            f["saturation"] = False
        # The step's duration [us] since the previous output (0 for the first, and
        # for a gap or a clock step: a lost stretch is not time at the limit).
        prev = self._out_t_us
        self._out_t_us = t_us
        dt = t_us - prev if prev is not None else 0
        if not 0 < dt <= 100_000:
            dt = 0
        self._share(t_us, dt if at_limit else 0)
        band = self.p.oscillation_amplitude * limit
        rb = self.p.oscillation_rate_radps
        ou, ow = self._osc_u, self._osc_w
        n0 = min(ou[0].add(t_us, dt, u0 * scale, band), ow[0].add(t_us, dt, rate0, rb))
        n1 = min(ou[1].add(t_us, dt, u1 * scale, band), ow[1].add(t_us, dt, rate1, rb))
        n = n0 if n0 > n1 else n1
        pk = self._peaks
        if n > pk["oscillation_swings"]:
            pk["oscillation_swings"] = n
        f["oscillation"] = n >= self.p.oscillation_swings
        return (f["controller_fault"], f["saturation"], f["saturation_share"], f["oscillation"]) != before

    def _share(self, t_us: int, sat_us: int) -> None:
        """saturation_share: time at the limit within (t_us - window, t_us] over the window."""
        q = self._share_q
        q.append((t_us, sat_us))
        self._share_us += sat_us
        lo = t_us - self._share_win_us
        while q and q[0][0] <= lo:
            self._share_us -= q.popleft()[1]
        share = self._share_us / self._share_win_us
        if share > self._peaks["saturation_share"]:
            self._peaks["saturation_share"] = share
        self._flag["saturation_share"] = share > self.p.saturation_share

    def _reset_output_rules(self) -> None:
        self._sat_since = None
        self._share_q.clear()
        self._share_us = 0
        self._out_t_us = None
        for sw in self._osc_u + self._osc_w:
            sw.reset()
        f = self._flag
        f["saturation"] = f["saturation_share"] = f["oscillation"] = False

    def not_running(self) -> None:
        """The controller did not run this step (cut): the rules on its output
        start afresh when it runs again (no saturation or swing carries over a cut)."""
        if self._out_t_us is not None or self._flag["saturation"]:
            self._reset_output_rules()

    def latency(self, step_us: float) -> None:
        """A control step's latency [us] (datagram in -> offset out)."""
        over = step_us > self.p.step_budget_us
        i = self._overrun_i
        self._overrun_n += over - self._overruns[i]
        self._overruns[i] = over
        self._overrun_i = (i + 1) % len(self._overruns)
        self._flag["overrun"] = self._overrun_n >= self.p.overrun_limit

    def trainer(self, health: Health) -> None:
        """controller.health(): trainer_alive, busy_s [s] (None counts as idle)."""
        self._flag["trainer_dead"] = not health.trainer_alive
        self._flag["trainer_hang"] = float(health.busy_s or 0.0) > self.p.hang_timeout_s

    def link(self, up: bool) -> None:
        """The transport is up (False: serial device lost)."""
        self._flag["link_lost"] = not up

    def fcu_mode(self, *, pilot_override: bool, failsafe: bool, offboard: bool, angle_mode: bool,
                 known: bool = True) -> None:
        """Who flies, as the autopilot last reported it (a ROSflight status): the
        causes pilot_override, fcu_failsafe, not_offboard (only with
        require_offboard) and control_mode hold until a report clears them.
        known False: the report was rejected, so nothing in it is believed
        (control_mode: the mode is unknown)."""
        f = self._flag
        if not known:
            f["control_mode"] = True
            return
        f["pilot_override"] = bool(pilot_override)
        f["fcu_failsafe"] = bool(failsafe)
        f["not_offboard"] = self.p.require_offboard and not offboard
        f["control_mode"] = not angle_mode

    def fcu_mode_reset(self) -> None:
        """A new autopilot link (dialect decided anew): forget what the last one reported."""
        f = self._flag
        f["pilot_override"] = f["fcu_failsafe"] = f["not_offboard"] = f["control_mode"] = False

    def operator_cut(self) -> None:
        self._flag["operator"] = True

    def operator_resume(self) -> None:
        """Clears an operator cut and a latch; the back-off starts afresh."""
        self._flag["operator"] = False
        self._flag["latched"] = False
        self.latched = None
        self.backoff.clear()

    def next_deadline_s(self) -> float | None:
        """When [monotonic s] a rule on the monotonic clock (ATTITUDE stale,
        heartbeat lost) becomes true if nothing arrives before; None if both
        already are. Every other rule changes only with an observation, so a
        caller that evaluates at each observation and at this time misses
        nothing, and need not poll."""
        d = None
        if self._att_mono is not None and "attitude_stale" not in self.active:
            d = self._att_mono + self._att_timeout_s
        if self._hb_mono is not None and "heartbeat_lost" not in self.active:
            h = self._hb_mono + self.p.heartbeat_timeout_s
            d = h if d is None or h < d else d
        return d

    # -- decision --------------------------------------------------------------
    def evaluate(self, now_s: float) -> list[str] | None:
        """Update the active causes, state and authority.

        now_s: monotonic time [s]. Returns None, or the list of causes that
        just became active (first the one that cut, if this call cut).
        After the call, ``self.state`` / ``self.authority`` hold the decision.
        """
        p = self.p
        f = self._flag
        f["attitude_stale"] = (self._att_mono is None or now_s - self._att_mono > self._att_timeout_s
                               or self._att_gap)
        f["heartbeat_lost"] = self._hb_mono is None or now_s - self._hb_mono > p.heartbeat_timeout_s
        f["disarmed"] = not self._armed and not f["heartbeat_lost"]
        t = self._t_us
        if t is None:
            f["target_stale"] = f["torque_stale"] = True
        else:
            f["target_stale"] = self._t_target_us is None or t - self._t_target_us > self._target_timeout_us
            f["torque_stale"] = self._t_torque_us is None or t - self._t_torque_us > self._torque_timeout_us
        edges = None
        active = self.active
        # Engaged and healthy, nothing is active and no flag is set: the per-reason
        # walk below would change nothing (any() over the dict is one C loop).
        for r in (REASONS if active or any(f.values()) else ()):
            if f[r]:
                if r not in active:
                    active.add(r)
                    self.triggers[r] = self.triggers.get(r, 0) + 1
                    if edges is None:
                        edges = []
                    edges.append(r)
            elif r in active:
                active.discard(r)
        if active:
            self._clear_since = None
            if self.state != CUT:
                reason = next(r for r in REASONS if r in active)
                self.state = CUT
                self.authority = 0.0
                self._ramp_start = None
                self.last_cut_reason = reason
                self.cuts[reason] = self.cuts.get(reason, 0) + 1
                self._engaged_since = None
                if reason in HARM_REASONS:
                    n = self.backoff[reason] = self.backoff.get(reason, 0) + 1
                    if n >= p.latch_after and self.latched is None:
                        # Stays off: the flag is a cause that only an operator resume clears.
                        self.latched = reason
                        f["latched"] = True
                        active.add("latched")
                        self.triggers["latched"] = self.triggers.get("latched", 0) + 1
                        if edges is None:
                            edges = []
                        edges.append("latched")
                # The cause that cut goes first (it is always a new edge here:
                # an active cause cuts at the evaluation where it appears).
                if edges is None:
                    edges = [reason]
                elif reason in edges:
                    edges.remove(reason)
                    edges.insert(0, reason)
            return edges
        if t is None:
            return edges
        if self.state == CUT:
            if self._clear_since is None or t < self._clear_since:
                self._clear_since = t
            if t - self._clear_since >= self.hold_us():
                self.state = RAMPING
                self._ramp_start = t
        if self.state == RAMPING:
            if t < self._ramp_start:
                self._ramp_start = t
            ramp_us = self.ramp_us()
            a = 1.0 if ramp_us <= 0 else (t - self._ramp_start) / ramp_us
            if a >= 1.0:
                self.state = ENGAGED
                self.authority = 1.0
                self._engaged_since = t
            else:
                self.authority = a
        if self.state == ENGAGED and self.backoff:
            if self._engaged_since is None or t < self._engaged_since:
                self._engaged_since = t
            if t - self._engaged_since >= self._reset_us:
                self.backoff.clear()  # engaged long enough without a cut: the earlier cuts are forgiven
        return edges

    def hold_us(self) -> float:
        """The hold [FCU us] every cause must have cleared for before re-engaging:
        max(hold_s, harm_hold_s) x backoff_factor^(n - 1), n >= 1 the most cuts any
        harm reason has in :attr:`backoff`; hold_s when none has."""
        n = max(self.backoff.values(), default=0)
        if n == 0:
            return self._hold_us
        return self._harm_hold_us * (self.p.backoff_factor ** (n - 1) if n > 1 else 1.0)

    def ramp_us(self) -> float:
        """The ramp [FCU us] of a re-engagement: max(ramp_s, harm_ramp_s) while any
        harm reason has cuts in :attr:`backoff`, ramp_s otherwise."""
        return self._harm_ramp_us if self.backoff else self._ramp_us

    @property
    def peaks(self) -> dict:
        """:meth:`peaks_now`."""
        return self.peaks_now()

    def peaks_now(self) -> dict:
        """The peaks (see the class docstring): rate_error_radps, attitude_error_deg:
        the largest error held for divergence_s; tracking_error_deg: held for
        tracking_error_s; saturation_share: the largest share of a window;
        oscillation_hp: the largest |high-passed offset| / limit (a swing needs
        oscillation_amplitude); oscillation_rate_radps: the largest |high-passed
        body rate| (a swing needs oscillation_rate_radps); oscillation_swings:
        the most swings in a window made by both on one axis."""
        pk = self._peaks
        pk["oscillation_hp"] = max(sw.peak_hp for sw in self._osc_u) / self._limit if self._limit else 0.0
        pk["oscillation_rate_radps"] = max(sw.peak_hp for sw in self._osc_w)
        pk["rate_error_radps"] = self._pk_rate.peak
        pk["attitude_error_deg"] = self._pk_att.peak / _DEG
        pk["tracking_error_deg"] = self._pk_track.peak / _DEG
        return dict(pk)

    def status(self) -> dict:
        """The status document's "watchdog" part."""
        reengage = None  # FCU seconds until the ramp starts, if nothing else goes wrong
        if self.state == CUT and not self.active and self._t_us is not None and self._clear_since is not None:
            reengage = round(max(0.0, (self._clear_since + self.hold_us() - self._t_us) * 1e-6), 3)
        return {
            "state": self.state,
            "authority": round(self.authority, 4),
            "last_cut_reason": self.last_cut_reason,
            "active": [r for r in REASONS if r in self.active],
            "cuts": dict(self.cuts),
            "triggers": dict(self.triggers),
            "latched": self.latched,
            "backoff": dict(self.backoff),
            "hold_s": round(self.hold_us() * 1e-6, 3),
            "reengage_in_s": reengage,
            "peaks": {k: (round(v, 4) if isinstance(v, float) else v) for k, v in self.peaks_now().items()},
        }
