"""Entity paths, timelines and units of everything dnacd logs (docs/telemetry.md mirrors this).

Timelines: ``fcu_time`` (duration, the autopilot's clock: time_boot_ms as
seconds) and ``wall_time`` (timestamp, the companion's clock). Loss rows also
carry ``train_cycle`` (sequence).
"""

from __future__ import annotations

TIMELINE_FCU = "fcu_time"
TIMELINE_WALL = "wall_time"
TIMELINE_CYCLE = "train_cycle"

AXES = ("roll", "pitch")

# Per control step (tel.step). Angles are logged in degrees for people; the
# daemon's own units are rad.
TRACKING_ACTUAL = "/tracking/{axis}/actual"  # attitude x [deg]
TRACKING_TARGET = "/tracking/{axis}/target"  # attitude target x_d [deg]
TRACKING_ERROR = "/tracking/{axis}/error"  # e = x - x_d [deg] (DESIGN sign convention)
OFFSET_ADDED = "/offsets/{axis}/added"  # added torque sent [normalized torque]
OFFSET_TOTAL = "/offsets/{axis}/total"  # total torque applied by the FCU [normalized torque]
F_HAT = "/learning/f_hat/{axis}"  # f_hat(x) [rad/s]
W_NORM = "/learning/w_norm"  # Frobenius norm of W_hat [-]
AUTHORITY = "/watchdog/authority"  # watchdog authority 0..1 [-]

# Per training cycle (tel.training).
LOSS = "/learning/loss"  # smooth-L1 loss of the cycle [-]

# Per event (tel.event).
WATCHDOG_LOG = "/watchdog/log"  # TextLog: watchdog transitions with reason, faults, notices

# Per link-rate report (tel.link_rates).
LINK_RATE = "/link/rate/{msg}"  # received rate of one MAVLink message [Hz]

# Per pose sample (tel.pose). World frame is NED (x north, y east, z down) [m].
WORLD = "/world"
VEHICLE = "/world/vehicle"  # Transform3D: position [m] + attitude quaternion
VEHICLE_BODY = "/world/vehicle/body"  # static Boxes3D
VEHICLE_NOSE = "/world/vehicle/nose"  # static Arrows3D along body x (forward)
VELOCITY = "/world/velocity"  # Arrows3D from the vehicle, velocity [m/s] drawn as 1 m per m/s
PATH = "/world/path"  # LineStrips3D: flown path (decimated) [m]
TARGET_PATH = "/world/target_path"  # LineStrips3D: target path, when the daemon passes one [m]


def step_entities() -> list[str]:
    """Every per-step scalar entity, in the order the sender writes them."""
    out = []
    for axis in AXES:
        out += [TRACKING_ACTUAL.format(axis=axis), TRACKING_TARGET.format(axis=axis),
                TRACKING_ERROR.format(axis=axis)]
    for axis in AXES:
        out += [OFFSET_ADDED.format(axis=axis), OFFSET_TOTAL.format(axis=axis)]
    out += [F_HAT.format(axis="roll"), F_HAT.format(axis="pitch"), W_NORM, AUTHORITY]
    return out
