"""The simulated vehicle: physics + autopilot + disturbances + trajectory.

No I/O and no clock: the MAVLink side (sim_link.server) calls
``advance(1 / control_rate_hz)`` per control tick, ``sample()`` for what the
FCU reports, ``set_offset()`` when a SET_ACTUATOR_CONTROL_TARGET arrives, and
``truth()`` for the ground-truth row.

Timing of one control tick k (period h = 1 / control_rate_hz, at t_k = k h):

1. On reaching t_k the FCU samples its sensors (true state + noise), runs the
   position/velocity loops and sets the attitude target for [t_k, t_k+1).
   ``sample()`` now reports the state at t_k, that target, and the torques
   that were applied over the previous interval [t_k-1, t_k).
2. An offset may arrive (``set_offset``) while the sim time is t_k. Which
   sample it answers is the link's business: sim_link.server hands it over at
   the first tick at or after its modelled arrival (sim_link.linkmodel), so
   under the default link the answer to sample k arrives at t_k+1 or later;
   only the ``ideal`` link model hands it over at t_k itself.
3. ``advance`` starts the interval: the attitude PID runs on the sensors of
   t_k, the current offset (clamped, timed out) is added, the mixer sets the
   motor commands, and the physics integrates to t_k+1 with a fixed internal
   step (1 / physics_rate_hz, RK4).

Disarmed (``set_armed(False)``): the autopilot ignores offsets; the physics
and the PID keep flying so a run can continue (a real FCU would stop the
motors; a fake that falls out of the sky ends the test, which is not useful).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim_link import disturbances as dist
from sim_link.attitude import euler_to_quat, quat_to_rot
from sim_link.autopilot import Autopilot, AutopilotParams
from sim_link.physics import QuadPhysics, load_vehicle
from sim_link.scenario import Scenario, load_scenario
from sim_link.trajectories import make_trajectory


# How far from its position setpoint a vehicle is taken as lost [m]: every
# scenario flies within a few metres of its trajectory, so 50 m is far past
# any recoverable excursion (Sim.lost()).
LOST_DISTANCE_M = 50.0


@dataclass(frozen=True)
class CrashLimits:
    """Limits a real vehicle would not survive (Sim.crash()); a scenario's
    ``[crash]`` table overrides them. Crossing one does not end the flight
    (the physics has no ground and no broken props): it is reported beside
    "lost", which means the simulation itself could not go on.

    tilt_deg [deg]: the body z axis this far from the vertical is a flip: at
    80 deg the rotors' vertical thrust is cos(80 deg) = 17 % of the total, far
    below the weight, at the few metres these scenarios fly.
    rate_radps [rad/s]: any body rate beyond it is past a flight controller's
    gyro range (2000 deg/s = 34.9 rad/s: the MPU-6000 / ICM-206xx full scale
    ROSflight and PX4 boards configure); beyond it the attitude estimate is lost.
    floor_d_m [m, NED down]: the ground; the vehicle's centre at or below it
    (pos_d >= floor_d_m) is ground contact. The scenarios fly at pos_d -1 m
    over a ground at 0.
    """

    tilt_deg: float = 80.0
    rate_radps: float = 34.9
    floor_d_m: float = 0.0


@dataclass(frozen=True)
class Sample:
    """What the FCU reports at ``t_s`` (see the module docstring for timing).

    roll, pitch, yaw [rad]: the FCU's attitude estimate (true + estimate noise).
    p, q, r [rad/s]: gyro (true body rates + noise).
    q_target (w, x, y, z): attitude target; rate_target (p, q, r) [rad/s]:
    feed-forward body rates of the target; thrust_target [0..1 of max thrust].
    torque_total (3,): PID + offset actually applied over the last interval
    [normalized torque]; torque_pid (3,); offset_applied (2,).
    pos_ned (3,) [m], vel_ned (3,) [m/s]: the FCU's position estimate (true).
    """

    t_s: float
    roll: float
    pitch: float
    yaw: float
    p: float
    q: float
    r: float
    q_target: tuple
    rate_target: tuple
    thrust_target: float
    torque_total: tuple
    torque_pid: tuple
    offset_applied: tuple
    pos_ned: tuple
    vel_ned: tuple
    armed: bool


class Sim:
    """One simulated flight of a scenario. ``seed`` overrides the scenario's."""

    def __init__(self, scn: Scenario | str, seed: int | None = None) -> None:
        if isinstance(scn, str):
            scn = load_scenario(scn)
        self.scn = scn
        self.seed = scn.seed if seed is None else int(seed)
        self.vp = load_vehicle(scn.vehicle)
        self.dt = 1.0 / scn.physics_rate_hz
        self.steps_per_tick = int(round(scn.physics_rate_hz / scn.control_rate_hz))
        self.crash_limits = CrashLimits(**getattr(scn, "crash", {}))
        self._cos_tilt = math.cos(math.radians(self.crash_limits.tilt_deg))
        self.tick_s = self.steps_per_tick * self.dt
        self.traj = make_trajectory(scn.trajectory)
        self.ap = Autopilot(AutopilotParams.from_dict({**self.vp.autopilot, **scn.autopilot}),
                            self.vp.gravity_mps2, 4.0 * self.vp.thrust_max_n)
        self.ap.set_armed(scn.armed)
        self.phys = QuadPhysics(self.vp)
        self._overflow: str | None = None  # set once the integration overflowed (advance)
        self.state = dist.VehicleState()
        # One child generator per disturbance: adding one never changes another's draws.
        root = np.random.SeedSequence(self.seed)
        self.dists: list[tuple] = []  # (spec, instance)
        for spec, ss in zip(scn.disturbances, root.spawn(len(scn.disturbances))):
            inst = dist.DISTURBANCES[spec.type](spec.params, self.vp, np.random.default_rng(ss))
            if inst.coupled:
                inst.index = self.phys.add_coupled(inst)
                inst.phys = self.phys
            self.dists.append((spec, inst))
        self._coupled_dists = [(s, d) for s, d in self.dists if d.coupled]
        self._sensor_dists = [(s, d) for s, d in self.dists if d.sensor]
        self._step_dists = [(s, d) for s, d in self.dists if not (d.coupled or d.sensor)]
        self._every_step = any(d.per_step for _, d in self._step_dists)
        sp0 = self.traj.update(0.0)
        init = scn.initial
        self.phys.reset(
            pos_ned=init.get("pos_ned", sp0["pos_ned"]),
            vel_ned=init.get("vel_ned", (0.0, 0.0, 0.0)),
            rpy=init.get("rpy_rad", (0.0, 0.0, sp0["yaw"])),
        )
        self.step_i = 0
        self._dist_out: dict[str, dict] = {}
        self._f_ext = (0.0, 0.0, 0.0)
        self._tau_ext = (0.0, 0.0, 0.0)
        self._motor_scale = (1.0, 1.0, 1.0, 1.0)
        self._att_noise = (0.0, 0.0, 0.0)
        self._gyro_noise = (0.0, 0.0, 0.0)
        self._pending_inner = False
        self._cmd_dirty = True
        # Per-motor commands [0..1 of thrust_max_n] from an external autopilot
        # (sim_link.backend_rosflight: the firmware's mixer): replaces the Python
        # attitude PID + mixer at each tick while set; the outer loop still runs.
        self.external_motor_cmd: tuple | None = None
        self._update_state(self.dt)
        self._update_disturbances(0.0, sensor_tick=True)
        self._on_tick()

    # ---------------------------------------------------------------- API

    @property
    def t_s(self) -> float:
        """Simulated FCU time since boot [s] (an exact multiple of the physics step)."""
        return self.step_i * self.dt

    @property
    def armed(self) -> bool:
        return self.ap.armed

    def set_armed(self, flag: bool) -> None:
        """Arm/disarm; disarmed, offsets are ignored (see module docstring)."""
        self.ap.set_armed(flag)

    @property
    def sensed_gyro(self) -> tuple:
        """The gyro the autopilot reads this tick: body rates plus the sensor noise [rad/s]."""
        return self._sens_gyro

    @property
    def gyro_noise(self) -> tuple:
        """This tick's gyro noise alone [rad/s] (what a gyro at rest reads)."""
        return self._gyro_noise

    def set_motor_commands(self, cmds) -> None:
        """An external autopilot's per-motor commands [0..1 of thrust_max_n], sim_link's
        motor order; they replace the Python attitude PID + mixer from the next physics step."""
        self.external_motor_cmd = tuple(cmds)
        self._cmd_dirty = True

    def set_offset(self, tau_roll: float, tau_pitch: float) -> bool:
        """An offset arrived now [normalized torque]; False if rejected (non-finite) or ignored (disarmed)."""
        return self.ap.set_offset(self.t_s, tau_roll, tau_pitch)

    def advance(self, dt_s: float) -> None:
        """Integrate physics + autopilot over dt_s [s] (rounded to whole physics steps).

        Raises ValueError for a negative or non-finite dt_s."""
        if not (isinstance(dt_s, (int, float)) and math.isfinite(dt_s) and dt_s >= 0):
            raise ValueError(f"advance(dt_s={dt_s!r}): must be a finite number >= 0 [s]")
        n = int(round(dt_s / self.dt))
        if self._overflow:
            return  # the state diverged past a float: lost() says so; nothing after it means anything
        try:
            for _ in range(n):
                self._physics_step()
        except OverflowError as e:
            # A diverging state overflows a float power (the fan's air speed) before
            # it turns non-finite: the same loss, not a crash of sim_link.
            self._overflow = f"non-finite vehicle state (the integration overflowed: {e})"

    def lost(self) -> str | None:
        """Why the vehicle is lost, or None while it flies: a non-finite state
        (the integration diverged), or more than LOST_DISTANCE_M [m] from its
        position setpoint. A lost flight is over (nothing after it means
        anything, and a diverging state soon overflows what MAVLink can carry)."""
        if self._overflow:
            return self._overflow
        ph = self.phys
        y = ph.y
        if not all(math.isfinite(v) for v in y[:13]):
            return "non-finite vehicle state"
        sp = self._sp["pos_ned"]
        p = ph.pos_ned
        d = math.sqrt((p[0] - sp[0]) ** 2 + (p[1] - sp[1]) ** 2 + (p[2] - sp[2]) ** 2)
        if d > LOST_DISTANCE_M:
            return f"{d:.0f} m from the position setpoint (> {LOST_DISTANCE_M:g} m)"
        return None

    def crash(self) -> str | None:
        """The crash limit (:class:`CrashLimits`) the vehicle is beyond now, or
        None: ground contact, then tilt, then body rate. Meaningful only while
        :meth:`lost` is None."""
        lim = self.crash_limits
        y = self.phys.y
        if y[2] >= lim.floor_d_m:
            return f"ground contact (pos_d {y[2]:.2f} m >= floor {lim.floor_d_m:g} m)"
        w, x, yy, z = y[6], y[7], y[8], y[9]
        n2 = w * w + x * x + yy * yy + z * z
        cos_tilt = 1.0 - 2.0 * (x * x + yy * yy) / n2 if n2 > 0 else 1.0  # R[2][2]: body z vs down
        if cos_tilt < self._cos_tilt:
            tilt = math.degrees(math.acos(max(-1.0, min(1.0, cos_tilt))))
            return f"tilt {tilt:.0f} deg (> {lim.tilt_deg:g} deg)"
        rate = max(abs(y[10]), abs(y[11]), abs(y[12]))
        if rate > lim.rate_radps:
            return f"body rate {rate:.1f} rad/s (> {lim.rate_radps:g} rad/s)"
        return None

    def sample(self) -> Sample:
        """What the FCU reports now."""
        ap = self.ap
        rpy = self._sens_rpy
        g = self._sens_gyro
        return Sample(
            t_s=self.t_s,
            roll=rpy[0], pitch=rpy[1], yaw=rpy[2],
            p=g[0], q=g[1], r=g[2],
            q_target=euler_to_quat(*ap.att_target),
            rate_target=ap.rate_target,
            thrust_target=ap.thrust_norm,
            torque_total=ap.torque_total,
            torque_pid=ap.torque_pid,
            offset_applied=ap.offset_applied,
            pos_ned=self.phys.pos_ned,
            vel_ned=self.phys.vel_ned,
            armed=ap.armed,
        )

    def truth(self) -> dict[str, float]:
        """One ground-truth row at the current time (all floats/ints; docs/sim_link.md lists the columns)."""
        ph, ap = self.phys, self.ap
        roll, pitch, yaw = ph.euler()
        pos, vel, w = ph.pos_ned, ph.vel_ned, ph.rates
        sp = self._sp
        row = {
            "t_s": self.t_s,
            "pos_n": pos[0], "pos_e": pos[1], "pos_d": pos[2],
            "vel_n": vel[0], "vel_e": vel[1], "vel_d": vel[2],
            "roll": roll, "pitch": pitch, "yaw": yaw,
            "p": w[0], "q": w[1], "r": w[2],
            "roll_est": self._sens_rpy[0], "pitch_est": self._sens_rpy[1], "yaw_est": self._sens_rpy[2],
            "pos_d_n": sp["pos_ned"][0], "pos_d_e": sp["pos_ned"][1], "pos_d_d": sp["pos_ned"][2],
            "vel_d_n": sp["vel_ned"][0], "vel_d_e": sp["vel_ned"][1], "vel_d_d": sp["vel_ned"][2],
            "roll_target": ap.att_target[0], "pitch_target": ap.att_target[1], "yaw_target": ap.att_target[2],
            "thrust_target": ap.thrust_norm,
            "tau_pid_roll": ap.torque_pid[0], "tau_pid_pitch": ap.torque_pid[1], "tau_pid_yaw": ap.torque_pid[2],
            "tau_total_roll": ap.torque_total[0], "tau_total_pitch": ap.torque_total[1],
            "tau_total_yaw": ap.torque_total[2],
            "offset_rx_roll": ap.offset_raw[0], "offset_rx_pitch": ap.offset_raw[1],
            "offset_rx_age_s": min(self.t_s - ap.offset_t_s, 1e9),
            "offset_applied_roll": ap.offset_applied[0], "offset_applied_pitch": ap.offset_applied[1],
            "offsets_received": ap.offsets_received,
            "armed": int(ap.armed),
            "motor0_n": ph.y[13], "motor1_n": ph.y[14], "motor2_n": ph.y[15], "motor3_n": ph.y[16],
        }
        ftot = [0.0, 0.0, 0.0]
        ttot = [0.0, 0.0, 0.0]
        mask = 0
        for i, (spec, _) in enumerate(self.dists):
            out = self._dist_out.get(spec.label)
            on = out is not None
            mask |= (1 << i) if on else 0
            lab = spec.label
            row[f"{lab}_on"] = int(on)
            f = out["force_ned"] if on else (0.0, 0.0, 0.0)
            t = out["torque_body"] if on else (0.0, 0.0, 0.0)
            row[f"{lab}_fn"], row[f"{lab}_fe"], row[f"{lab}_fd"] = f
            row[f"{lab}_tx"], row[f"{lab}_ty"], row[f"{lab}_tz"] = t
            for k, v in (out.get("info", {}) if on else {}).items():
                row[f"{lab}_{k}"] = v
            for k in _INFO_KEYS.get(spec.type, ()):
                row.setdefault(f"{lab}_{k}", math.nan)
            for j in range(3):
                ftot[j] += f[j]
                ttot[j] += t[j]
        row["dist_fn"], row["dist_fe"], row["dist_fd"] = ftot
        row["dist_tx"], row["dist_ty"], row["dist_tz"] = ttot
        row["dist_mask"] = mask
        return row

    # ---------------------------------------------------------------- internals

    def _update_state(self, dt: float) -> None:
        st, ph = self.state, self.phys
        y = ph.y
        st.t_s = self.step_i * self.dt
        st.pos = (y[0], y[1], y[2])
        st.vel = (y[3], y[4], y[5])
        st.acc = ph.last_acc_ned
        st.R = quat_to_rot(y[6], y[7], y[8], y[9])
        st.rates = (y[10], y[11], y[12])
        st.dt = dt

    def _update_disturbances(self, t: float, sensor_tick: bool) -> None:
        """Evaluate active disturbances at the current state (held over the next step).

        Force/torque disturbances every physics step (``per_step``) or every
        control tick (fan, walls: held in between); sensor ones at control
        ticks; coupled ones (integrated inside the physics) only switch on/off.
        When no per-step disturbance exists this runs at ticks only, so every
        time window opens/closes at the first tick at or after its start_s/end_s.
        """
        outs = self._dist_out
        st = self.state
        if self._coupled_dists:
            for spec, inst in self._coupled_dists:
                self.phys.set_coupled_active(inst.index, spec.start_s <= t < spec.end_s)
        if sensor_tick:
            for spec, inst in self._sensor_dists:
                if spec.start_s <= t < spec.end_s:
                    st.dt = self.tick_s
                    o = inst.update(t, st)
                    st.dt = self.dt
                    self._att_noise = o["att_noise_rad"]
                    self._gyro_noise = o["gyro_noise_radps"]
                    outs[spec.label] = o
                else:
                    outs.pop(spec.label, None)
                    self._att_noise = self._gyro_noise = (0.0, 0.0, 0.0)
        if not (sensor_tick or self._every_step):
            return  # only tick-rate disturbances: their forces are held
        fn = fe = fd = tx = ty = tz = 0.0
        ms = None
        madd, rcom = 0.0, (0.0, 0.0, 0.0)
        for spec, inst in self._step_dists:
            if not (spec.start_s <= t < spec.end_s):
                outs.pop(spec.label, None)
                continue
            if inst.per_step:
                o = inst.update(t, st)
            elif sensor_tick or spec.label not in outs:
                st.dt = self.tick_s  # tick-rate disturbance: the period its update covers
                o = inst.update(t, st)
                st.dt = self.dt
            else:
                o = outs[spec.label]  # held between ticks
            outs[spec.label] = o
            am = o.get("added_mass")
            if am is not None:
                # Carried by the physics itself; combine several as one rigid payload.
                m2, r2 = am
                mt = madd + m2
                rcom = tuple((madd * a + m2 * b) / mt for a, b in zip(rcom, r2)) if mt > 0 else rcom
                madd = mt
                continue
            f, tq = o["force_ned"], o["torque_body"]
            fn += f[0]; fe += f[1]; fd += f[2]
            tx += tq[0]; ty += tq[1]; tz += tq[2]
            sc = o.get("motor_scale")
            if sc is not None:
                ms = sc if ms is None else tuple(x * y for x, y in zip(ms, sc))
        self._f_ext = (fn, fe, fd)
        self._tau_ext = (tx, ty, tz)
        self.phys.added_mass_kg = madd
        self.phys.added_offset_body_m = rcom
        ms = ms or (1.0, 1.0, 1.0, 1.0)
        if ms != self._motor_scale:
            self._motor_scale = ms
            self._cmd_dirty = True

    def _on_tick(self) -> None:
        """Step 1 of a tick (module docstring): sensors, outer loops, target."""
        t = self.t_s
        for spec, inst in self.dists:
            if inst.coupled and spec.start_s <= t < spec.end_s:
                self._dist_out[spec.label] = inst.update(t, self.state)
        roll, pitch, yaw = self.phys.euler()
        an, gn = self._att_noise, self._gyro_noise
        w = self.phys.rates
        self._sens_rpy = (roll + an[0], pitch + an[1], yaw + an[2])
        self._sens_gyro = (w[0] + gn[0], w[1] + gn[1], w[2] + gn[2])
        self._sp = self.traj.update(t)
        self.ap.outer(self.tick_s, self.phys.pos_ned, self.phys.vel_ned, self._sens_rpy[2], self._sp)
        self._pending_inner = True

    def _physics_step(self) -> None:
        ph, ap = self.phys, self.ap
        if self._pending_inner:
            # Step 3 of a tick: attitude PID + offset -> mixer.
            if self.external_motor_cmd is not None:
                self._motor_cmd = list(self.external_motor_cmd)
            else:
                ap.inner(self.t_s, self.tick_s, self._sens_rpy, self._sens_gyro)
                sc = self.vp.torque_scale_nm
                tt = ap.torque_total
                self._motor_cmd = ph.mix(ap.thrust_n, (tt[0] * sc[0], tt[1] * sc[1], tt[2] * sc[2]))
            self._pending_inner = False
            self._cmd_dirty = True
        if self._cmd_dirty:
            ph.set_motor_cmd(self._motor_cmd, self._motor_scale)
            self._cmd_dirty = False
        ph.f_ext = self._f_ext
        ph.tau_ext = self._tau_ext
        ph.step(self.dt)
        self.step_i += 1
        tick = self.step_i % self.steps_per_tick == 0
        # Between ticks only per-step disturbances need the state (the others are held).
        if tick or self._every_step:
            self._update_state(self.dt)
            if self.dists:
                self._update_disturbances(self.t_s, sensor_tick=tick)
        if tick:
            self._on_tick()


# Info columns each disturbance type reports (so inactive ones still have the column).
_INFO_KEYS = {"fan": ("wind_mps", "mean_mps"), "bottle": ("swing_rad", "slosh1_m", "pos_n", "pos_e", "pos_d"), "walls": ("dist_m",)}
