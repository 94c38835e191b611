"""The dashboard layout, sent with the recording so the viewer opens ready to read.

Contract: :func:`make_blueprint` returns a ``rerun.blueprint.Blueprint`` (pure;
no I/O). Layout, top row: roll tracking, pitch tracking (stacked), 3D pose and
path; bottom row: offsets, learning (f_hat; loss and |W|), watchdog authority
and link rates, watchdog log. Time-series views show the last ``window_s`` of
the autopilot clock (``fcu_time``); the time panel follows live data.
"""

from __future__ import annotations

import rerun.blueprint as rrb

from dnacd.telemetry import entities as E


def make_blueprint(window_s: float = 30.0) -> rrb.Blueprint:
    """The dnacd dashboard; see the module docstring."""
    window = rrb.VisibleTimeRange(
        E.TIMELINE_FCU,
        start=rrb.TimeRangeBoundary.cursor_relative(seconds=-float(window_s)),
        end=rrb.TimeRangeBoundary.cursor_relative(),
    )

    def ts(name: str, origin: str, contents=None) -> rrb.TimeSeriesView:
        kw = {"contents": contents} if contents is not None else {}
        return rrb.TimeSeriesView(name=name, origin=origin, time_ranges=window, **kw)

    tracking = rrb.Vertical(
        ts("Roll: actual, target, error [deg]", "/tracking/roll"),
        ts("Pitch: actual, target, error [deg]", "/tracking/pitch"),
    )
    world = rrb.Spatial3DView(name="Pose and path (NED) [m]", origin=E.WORLD)
    offsets = ts("Torque: added and total [normalized]", "/offsets")
    learning = rrb.Vertical(
        ts("f_hat [rad/s]", "/learning/f_hat"),
        ts("Training loss, |W_hat|", "/learning", contents=[E.LOSS, E.W_NORM]),
    )
    health = rrb.Vertical(
        ts("Watchdog authority [0..1]", E.AUTHORITY),
        ts("Link rates [Hz]", "/link/rate"),
    )
    log = rrb.TextLogView(name="Watchdog and events", origin=E.WATCHDOG_LOG)
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(tracking, world, column_shares=[3, 2]),
            rrb.Horizontal(offsets, learning, health, log, column_shares=[1, 1, 1, 1]),
            row_shares=[3, 2],
        ),
        rrb.TimePanel(timeline=E.TIMELINE_FCU, play_state="following", state="collapsed"),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        collapse_panels=False,
    )
