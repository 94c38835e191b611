"""One fault-matrix row: a real ``dnacd run`` process and a real sim_link
process, a scripted fault, and checks on what the *vehicle* received.

Reuses the daemon tests' helpers (tests/daemon/dproc.py: DaemonProc,
configs, rx log, LinkedPtys) and sim_link's (tests/helpers/simproc.py:
SimProc). Wiring: the daemon listens first (``udpin:127.0.0.1:0``, it prints
``DNACD LINK <bound>``), then sim_link is started with ``udpout`` to it, so
sim time 0 is when the daemon is already up and the fault windows (sim time)
land where the row says, in real time as in lockstep.

Vehicle-side checks (the rx log, one row per SET_ACTUATOR_CONTROL_TARGET the
vehicle received; FCU times in us):

- :func:`check_limit`: every |controls[0..1]| <= the authority limit;
- :func:`check_cut_reached`: for a cut the daemon reports (reason, FCU time
  of detection), the vehicle received a zero offset within one control
  period of FCU time of that detection;
- :func:`check_ramps`: every time offsets resume after zeros or silence they
  grow from zero under the watchdog's linear ramp envelope (no step);
- :func:`offsets_after`: non-zero offsets after a sim time (recovery).
"""

from __future__ import annotations

import math
import os
import signal
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from sim_link.autopilot import AutopilotParams
from tests.daemon.dproc import DaemonProc, base_config, read_rx, write_config
from tests.helpers.simproc import SimProc

PERIOD_US = 4000          # sim_link control period at 250 Hz [us]
# sim_link's offset_timeout_s default: the vehicle holds the last offset this long [us, FCU]
VEHICLE_HOLD_US = round(AutopilotParams.offset_timeout_s * 1e6)
LIMIT = 0.02              # authority limit of the matrix [normalized torque]
HOLD_S = 0.3              # watchdog hold [s, FCU]
RAMP_S = 0.5              # watchdog ramp [s, FCU]
# MAVLink floats are float32: 0.02 travels as 0.0199999996.
F32_EPS = 1e-6


def row_config(tmp: Path, endpoint: str, *, controller: str = "dnac_outer", lockstep: bool = True,
               watchdog: dict | None = None, **sections) -> dict:
    """The matrix's daemon config: small authority (the controller reaches
    the limit, so the limit check is not vacuous), short hold/ramp. In
    lockstep, the monotonic ATTITUDE timeout is raised to 200 ms so that a
    shared, loaded 2-core CI box cannot cut a row by descheduling sim_link
    (the rows about ATTITUDE staleness run in real time with the default)."""
    # saturation_s 5 s, saturation_share 1 (off): exp1_circle's offsets reach this
    # small limit often (more than half of a second at times); the saturation rules
    # are the watchdog tests' subject, not the matrix's.
    # step_budget_us 50 ms: on a loaded shared box a 2 ms budget cuts rows for
    # overruns that have nothing to do with their fault (overruns are the
    # daemon tests' subject; steps are still timed and counted).
    wd = {"hold_s": HOLD_S, "ramp_s": RAMP_S, "saturation_s": 5.0, "saturation_share": 1.0,
          "step_budget_us": 50_000.0}
    if lockstep:
        wd["attitude_timeout_ms"] = 200.0
    wd.update(watchdog or {})
    cfg = base_config(tmp, endpoint, controller, watchdog=wd,
                      controller={"authority": LIMIT}, **sections)
    return cfg


@dataclass
class RowResult:
    rows: list                 # rx log rows (dicts)
    summary: dict              # sim_link SUMMARY
    status: dict               # daemon status at the end of the flight
    mid: dict = field(default_factory=dict)  # status snapshots taken by actions
    daemon_log: str = ""
    daemon_alive: bool = True  # still running when the vehicle stopped
    daemon_rc: int | None = None
    truth_path: Path | None = None  # sim_link --truth CSV (Row(truth=True))


class Row:
    """Run daemon + sim_link for one row.

    faults: sim_link ``--fault`` specs; actions: list of (sim_time_s, callable(row))
    run from a helper thread once the daemon's FCU time passes sim_time_s
    (the callable gets this Row: ``row.daemon``, ``row.status()``, ``row.mid``).
    """

    def __init__(self, tmp: Path, *, scenario: str = "exp1_circle", duration_s: float = 4.0,
                 lockstep: bool = True, faults=(), actions=(), config: dict | None = None,
                 link: str | None = None, sim_link: str | None = None, seed: int = 3,
                 autopilot: str | None = None, truth: bool = False, lockstep_timeout_ms: float = 10.0,
                 link_model: str | None = "ideal") -> None:
        self.tmp = Path(tmp)
        self.scenario = scenario
        self.duration_s = duration_s
        self.lockstep = lockstep
        self.faults = list(faults)
        self.actions = sorted(actions, key=lambda a: a[0])
        self.seed = seed
        self.link = link or "udpin:127.0.0.1:0"
        self.sim_link = sim_link
        self.autopilot = autopilot  # sim_link --autopilot (None: its default, python)
        self.truth = truth  # also write sim_link's --truth CSV (RowResult.truth_path)
        self.lockstep_timeout_ms = lockstep_timeout_ms
        # sim_link --link-model. The rows check the daemon's contract at the vehicle on the FCU
        # clock (a cut's zero answers the detection sample and lands within one control period,
        # offsets applied as sent in the next step): the ideal link, so no link delay adds to it.
        # Link timing has its own tests (tests/sim/test_linkmodel*.py,
        # tests/firmware/test_linkmodel_rosflight.py); None flies sim_link's default link.
        self.link_model = link_model
        self.cfg = config or row_config(self.tmp, self.link, lockstep=lockstep)
        self.daemon: DaemonProc | None = None
        self.mid: dict = {}
        self.action_errors: list = []

    def status(self) -> dict:
        return self.daemon.status()

    def _run_actions(self, stop: threading.Event) -> None:
        for t_s, fn in self.actions:
            while not stop.is_set():
                try:
                    t = self.status()["vehicle"]["t_fcu_us"]
                except Exception:
                    t = None
                if t is not None and t >= t_s * 1e6:
                    break
                time.sleep(0.01)
            if stop.is_set():
                return
            try:
                fn(self)
            except Exception as e:  # reported by run()
                self.action_errors.append(repr(e))

    def run(self) -> RowResult:
        cfg_path = write_config(self.tmp / "dnacd.toml", self.cfg)
        sock = Path(self.cfg["control"]["socket_path"])
        rx = self.tmp / "rx.csv"
        truth = self.tmp / "truth.csv" if self.truth else None
        with DaemonProc(cfg_path, sock, timeout=60.0) as d:
            self.daemon = d
            link = self.sim_link
            if link is None:
                line = d.proc.stdout.readline()
                assert line.startswith("DNACD LINK udpin:"), (line, d.log())
                link = "udpout:" + line.split()[2].split(":", 1)[1]
            extra = ["--lockstep", "--lockstep-timeout-ms", f"{self.lockstep_timeout_ms:g}"] if self.lockstep else []
            stop = threading.Event()
            with SimProc(self.scenario, link=link, duration=self.duration_s, seed=self.seed,
                         rx_log=str(rx), faults=self.faults, extra=extra, autopilot=self.autopilot,
                         truth=str(truth) if truth else None, link_model=self.link_model) as sim:
                th = threading.Thread(target=self._run_actions, args=(stop,), daemon=True)
                th.start()
                try:
                    summary = sim.wait(timeout=120)
                finally:
                    stop.set()
                    th.join(timeout=10)
                alive = d.proc.poll() is None
                st = d.status() if alive else {}
            rc = d.stop() if alive else d.proc.returncode
            log = d.log()
        assert not self.action_errors, self.action_errors
        return RowResult(read_rx(rx), summary, st, self.mid, log, alive, rc, truth)


# -- vehicle-side checks ---------------------------------------------------------------

def _u(r) -> tuple[float, float]:
    return float(r["control0"]), float(r["control1"])


def is_zero(r) -> bool:
    a, b = _u(r)
    return a == 0.0 and b == 0.0


def check_limit(rows, limit: float = LIMIT) -> float:
    """Every offset the vehicle received is within the limit; returns max |u|."""
    assert rows, "the vehicle received no offset at all"
    worst = 0.0
    for r in rows:
        a, b = _u(r)
        assert math.isfinite(a) and math.isfinite(b), r
        m = max(abs(a), abs(b))
        assert m <= limit * (1 + F32_EPS), f"offset beyond the limit {limit}: {r}"
        worst = max(worst, m)
    return worst


def check_cut_reached(rows, cut: dict, period_us: int = PERIOD_US) -> int:
    """The vehicle got a zero offset within one control period (FCU time) of
    the cut's detection. cut: a status history entry {reason, t_fcu_us, ...}:
    t_fcu_us is the FCU time of the newest ATTITUDE when the watchdog cut.
    Returns the delay [us, FCU] from detection to the zero's receipt."""
    t = cut["t_fcu_us"]
    assert t is not None, cut
    for r in rows:
        if is_zero(r) and int(r["time_usec"]) == t:
            delay = int(r["fcu_time_usec"]) - t
            assert 0 <= delay <= period_us, (
                f"cut {cut['reason']} at FCU {t} us reached the vehicle {delay} us later "
                f"(> one period {period_us} us): {r}")
            return delay
    raise AssertionError(f"the vehicle never received the zero offset of cut {cut}")


def check_ramps(rows, limit: float = LIMIT, ramp_s: float = RAMP_S, slack_periods: int = 5,
                period_us: int = PERIOD_US, hold_us: int = VEHICLE_HOLD_US) -> int:
    """Whenever offsets resume (the first offset ever, after a zero offset,
    or after silence longer than hold_us of FCU time), the following
    ramp_s of offsets stay under ``limit * (t - t0 + slack) / ramp_s``:
    they grow from zero, never step. The slack (slack_periods control
    periods) covers ATTITUDE samples lost before the first sent offset.
    hold_us: how long the vehicle keeps applying the last offset (sim_link's
    offset_timeout_s, ROSflight's OFFSET_TIMEOUT): a shorter silence is no
    resume on the vehicle, which held the offset through it (a row losing
    30 % of its frames has such silences by chance).
    Returns the number of ramps checked."""
    slack_us = slack_periods * period_us
    ramp_us = ramp_s * 1e6
    t0 = None
    prev_t = None
    resumed = True
    n = 0
    for r in rows:
        t = int(r["time_usec"])
        if is_zero(r):
            resumed, t0 = True, None
            prev_t = t
            continue
        if prev_t is not None and (t < prev_t or t - prev_t > hold_us):
            resumed, t0 = True, None  # silence or an FCU clock restart
        prev_t = t
        if resumed:
            resumed, t0 = False, t
            n += 1
        dt = t - t0
        if dt <= ramp_us:
            env = limit * min(1.0, (dt + slack_us) / ramp_us) * (1 + F32_EPS)
            m = max(abs(v) for v in _u(r))
            assert m <= env, (f"offset steps instead of ramping: |u| = {m:.6f} at {dt} us after "
                              f"resuming at FCU {t0} us, envelope {env:.6f}: {r}")
    return n


def offsets_after(rows, sim_t_s: float) -> list:
    """Non-zero offsets received after sim time sim_t_s."""
    return [r for r in rows if r["sim_t_s"] >= sim_t_s and not is_zero(r)]


def saturates(rows, limit: float = LIMIT) -> bool:
    """The controller reached the limit at least once (the limit check bites)."""
    return any(max(abs(v) for v in _u(r)) >= limit * 0.999 for r in rows)


def cuts_of(status: dict, reason: str) -> list:
    return [c for c in status["watchdog"]["history"] if c["reason"] == reason]


def cuts_before(status: dict, t_s: float) -> list:
    """Cuts detected before FCU time t_s [s] (the end of a run stops the
    vehicle's streams, which the daemon rightly reports as attitude_stale)."""
    return [c for c in status["watchdog"]["history"] if c["t_fcu_us"] is not None and c["t_fcu_us"] < t_s * 1e6]


def signal_trainer(row: Row, sig: int) -> None:
    pid = row.status()["trainer"]["pid"]
    assert pid, "the controller has no trainer process"
    os.kill(pid, sig)
    row.mid.setdefault("signals", []).append((sig, pid))


__all__ = ["Row", "RowResult", "row_config", "check_limit", "check_cut_reached", "check_ramps",
           "offsets_after", "saturates", "cuts_of", "cuts_before", "signal_trainer", "is_zero", "LIMIT", "PERIOD_US",
           "HOLD_S", "RAMP_S", "signal"]
