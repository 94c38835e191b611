"""The control task's side of the telemetry: bounded rings it appends to.

Contract: each call (``step``, ``event``, ``training``, ``link_rates``,
``pose``) only appends one tuple to a bounded :class:`~.ring.Ring` (O(1), no
rerun call, no lock, never blocks, never raises; malformed input is counted
in ``bad_inputs``). When the consumer (the sender thread, see
:mod:`.telemetry`) falls behind, a ring overwrites its oldest rows and counts
them in ``dropped``. The row layouts are :data:`STEP_COLS` / :data:`POSE_COLS` / :data:`TRAIN_COLS`
below; :mod:`.sanitize` turns drained rows into what gets logged.

Units in: angles [rad], rates [rad/s], torques [normalized], FCU time [us],
wall time [s] (time.time, stamped here).
"""

from __future__ import annotations

import time

from dnacd.telemetry.ring import Ring

_NAN = float("nan")
STEP_COLS = 14  # t_us, wall_s, x0, x1, xd0, xd1, ua0, ua1, ut0, ut1, f0, f1, w_norm, authority
POSE_COLS = 12  # t_us, wall_s, pos(3), vel(3), quat xyzw(4)  (target path kept aside)
TRAIN_COLS = 4  # t_us, wall_s, cycle, loss
SMALL_RING_ROWS = 4096  # bound of the rings of the sparse streams (events, training, rates, targets)


class Producer:
    """The rings and the producer calls; see the module docstring."""

    def __init__(self, buffer_steps: int) -> None:
        n = buffer_steps
        small = min(n, SMALL_RING_ROWS)
        self.steps = Ring(n)
        self.poses = Ring(n)
        self.events = Ring(small)
        self.train = Ring(small)
        self.rates = Ring(small)
        self.targets = Ring(small)
        self.rings = (self.steps, self.poses, self.events, self.train, self.rates, self.targets)
        self._time = time.time
        self.bad_inputs = 0  # calls whose arguments could not even be made a row

    def dropped(self) -> int:
        """Rows the rings overwrote before they were drained."""
        return sum(r.dropped for r in self.rings)

    def pending(self) -> int:
        """Rows in the rings, not yet drained."""
        return sum(r.pending() for r in self.rings)

    def step(self, t_fcu_us, x, x_d, u_add, u_total, f_hat, w_norm, authority) -> None:
        """One control step.

        t_fcu_us: FCU time [us]; x, x_d: attitude and target [rad] (roll, pitch);
        u_add: added torque sent, u_total: total torque applied [normalized];
        f_hat: f_hat(x) [rad/s] or None; w_norm: |W_hat| or None; authority: watchdog 0..1.
        """
        try:
            if f_hat is None:
                f0 = f1 = _NAN
            else:
                f0 = f_hat[0]
                f1 = f_hat[1]
            self.steps.push((t_fcu_us, self._time(), x[0], x[1], x_d[0], x_d[1], u_add[0], u_add[1],
                             u_total[0], u_total[1], f0, f1, _NAN if w_norm is None else w_norm, authority))
        except Exception:  # malformed input must never reach the control loop
            self.bad_inputs += 1

    def event(self, t_fcu_us, level, text) -> None:
        """A text event (watchdog transition with its reason, fault, notice). level: logging name or int."""
        try:
            self.events.push((t_fcu_us, self._time(), level, text))
        except Exception:
            self.bad_inputs += 1

    def training(self, t_fcu_us, cycle, loss) -> None:
        """One finished training cycle: its number and loss."""
        self.train.push((t_fcu_us, self._time(), cycle, loss))

    def link_rates(self, t_fcu_us, rates) -> None:
        """Message rates: {MSGNAME: rate_hz} or the status shape {MSGNAME: {"rate_hz": ...}}."""
        try:
            self.rates.push((t_fcu_us, self._time(), dict(rates)))
        except Exception:
            self.bad_inputs += 1

    def pose(self, t_fcu_us, pos_ned, vel_ned, quat_wxyz, target_ned=None) -> None:
        """Vehicle pose: position [m] and velocity [m/s] in NED, attitude quaternion (w, x, y, z).

        target_ned: optional position target [m] (drawn as /world/target_path).
        """
        try:
            p, v, q = pos_ned, vel_ned, quat_wxyz
            wall = self._time()
            if q is None:  # position only: the box is drawn level
                self.poses.push((t_fcu_us, wall, p[0], p[1], p[2], v[0], v[1], v[2], _NAN, _NAN, _NAN, _NAN))
            else:  # rerun wants quaternions as (x, y, z, w)
                self.poses.push((t_fcu_us, wall, p[0], p[1], p[2], v[0], v[1], v[2], q[1], q[2], q[3], q[0]))
            if target_ned is not None:
                self.targets.push((t_fcu_us, target_ned[0], target_ned[1], target_ned[2]))
        except Exception:
            self.bad_inputs += 1
