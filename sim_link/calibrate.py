"""Calibration: fly scenarios with no augmentation (offset 0) and print the
paper's metrics, so the disturbance strengths can be checked against the
paper's PID row (exp. 1: attitude L2 6.88 deg, position 30.0 cm, velocity
40.2 cm/s, sigma roll/pitch 5.92/4.09 deg).

    python -m sim_link.calibrate [SCENARIO ...] [--duration S] [--skip S] [--seed N] [--plot FILE.png] [--json] [--oracle]

Metrics (over t >= skip, to leave out the start-up ramp), all from the truth:

- att_l2_deg: RMS over time of the norm of the roll/pitch error
  (attitude target minus true attitude) [deg];
- sigma_roll_deg / sigma_pitch_deg: standard deviation of each axis' error;
- bias_roll_deg / bias_pitch_deg: mean of each axis' error (the part an
  adaptive feed-forward torque can remove);
- pos_l2_cm / vel_l2_cm_s: RMS of the 3-D position / velocity error norm
  (desired minus true);
- radius_min_m / radius_max_m: range of the horizontal distance from the
  trajectory's centre (a circle flown perfectly gives radius +- 0).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

import numpy as np

from sim_link.core import Sim
from sim_link.scenario import ScenarioError, load_scenario

TICK_HZ = 250


def fly(name: str, duration_s: float | None = None, seed: int | None = None,
        oracle: bool = False) -> dict[str, np.ndarray]:
    """Fly a scenario with zero offsets (or, with ``oracle``, offsets that
    cancel the true disturbance roll/pitch torque of the last tick: an upper
    bound for what a feed-forward augmentation can remove); return the truth columns."""
    scn = load_scenario(name)
    sim = Sim(scn, seed=seed)
    dur = scn.duration_s if duration_s is None else duration_s
    h = 1.0 / scn.control_rate_hz
    sx, sy, _ = sim.vp.torque_scale_nm
    rows = []
    for _ in range(int(round(dur / h))):
        sim.advance(h)
        row = sim.truth()
        rows.append(row)
        if oracle:
            sim.set_offset(-row["dist_tx"] / sx, -row["dist_ty"] / sy)
    return {k: np.array([r[k] for r in rows]) for k in rows[0]}


def metrics(c: dict[str, np.ndarray], skip_s: float = 5.0, center_ne=(0.0, 0.0)) -> dict[str, float]:
    """The paper's error metrics over t >= skip_s (see the module docstring)."""
    k = c["t_s"] >= skip_s
    er = c["roll_target"][k] - c["roll"][k]
    ep = c["pitch_target"][k] - c["pitch"][k]
    dp = np.stack([c["pos_d_n"] - c["pos_n"], c["pos_d_e"] - c["pos_e"], c["pos_d_d"] - c["pos_d"]])[:, k]
    dv = np.stack([c["vel_d_n"] - c["vel_n"], c["vel_d_e"] - c["vel_e"], c["vel_d_d"] - c["vel_d"]])[:, k]
    rad = np.hypot(c["pos_n"][k] - center_ne[0], c["pos_e"][k] - center_ne[1])
    d = math.degrees
    return {
        "att_l2_deg": d(float(np.sqrt(np.mean(er ** 2 + ep ** 2)))),
        "sigma_roll_deg": d(float(np.std(er))),
        "sigma_pitch_deg": d(float(np.std(ep))),
        "bias_roll_deg": d(float(np.mean(er))),
        "bias_pitch_deg": d(float(np.mean(ep))),
        "pos_l2_cm": 100 * float(np.sqrt(np.mean(np.sum(dp ** 2, axis=0)))),
        "vel_l2_cm_s": 100 * float(np.sqrt(np.mean(np.sum(dv ** 2, axis=0)))),
        "radius_min_m": float(rad.min()),
        "radius_max_m": float(rad.max()),
    }


def plot(results: dict[str, dict[str, np.ndarray]], path: str, skip_s: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(results)
    fig, ax = plt.subplots(2, n, figsize=(4.5 * n, 8), squeeze=False)
    for j, (name, c) in enumerate(results.items()):
        k = c["t_s"] >= skip_s
        a = ax[0, j]
        a.plot(c["pos_d_e"][k], c["pos_d_n"][k], "r--", lw=1, label="desired")
        a.plot(c["pos_e"][k], c["pos_n"][k], "b", lw=0.8, label="true")
        a.set_aspect("equal")
        a.set_xlabel("east [m]")
        a.set_ylabel("north [m]")
        a.set_title(name)
        a.legend(loc="upper right", fontsize=8)
        b = ax[1, j]
        er = np.degrees(c["roll_target"] - c["roll"])
        ep = np.degrees(c["pitch_target"] - c["pitch"])
        b.plot(c["t_s"], er, lw=0.6, label="roll error")
        b.plot(c["t_s"], ep, lw=0.6, label="pitch error")
        b.set_xlabel("t [s]")
        b.set_ylabel("target - true [deg]")
        b.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenarios", nargs="*", default=["nominal_circle", "exp1_circle", "exp2_rose"])
    p.add_argument("--duration", type=float, default=None, help="seconds to fly (default: the scenario's)")
    p.add_argument("--skip", type=float, default=5.0, help="leave out t < SKIP seconds (start-up ramp)")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--plot", default=None, help="write trajectory + error plots to this PNG")
    p.add_argument("--json", action="store_true", help="one JSON line per scenario instead of a table")
    p.add_argument("--oracle", action="store_true",
                   help="also fly each scenario with offsets cancelling the true disturbance torque "
                        "(how much a feed-forward augmentation could remove)")


def main(args: argparse.Namespace) -> int:
    try:
        for name in args.scenarios:
            load_scenario(name)
    except ScenarioError as exc:
        print(f"calibrate: {exc}", file=sys.stderr)
        return 2
    results = {}
    cols = ["att_l2_deg", "sigma_roll_deg", "sigma_pitch_deg", "bias_roll_deg", "bias_pitch_deg",
            "pos_l2_cm", "vel_l2_cm_s", "radius_min_m", "radius_max_m"]
    if not args.json:
        print(f"{'scenario':20s} {'wall_s':>6s} " + " ".join(f"{c:>15s}" for c in cols))
    runs = [(n, False) for n in args.scenarios] + ([(n, True) for n in args.scenarios] if args.oracle else [])
    for name, oracle in runs:
        t0 = time.perf_counter()
        c = fly(name, args.duration, args.seed, oracle=oracle)
        wall = time.perf_counter() - t0
        scn = load_scenario(name)
        center = scn.trajectory.get("center_ned", scn.trajectory.get("pos_ned", [0.0, 0.0]))[:2]
        m = metrics(c, args.skip, center)
        label = name + ("+oracle" if oracle else "")
        results[label] = c
        if args.json:
            print(json.dumps({"scenario": name, "oracle": oracle, "duration_s": float(c["t_s"][-1]), **m}))
        else:
            print(f"{label:20s} {wall:6.1f} " + " ".join(f"{m[k]:15.2f}" for k in cols))
        sys.stdout.flush()
    if args.plot:
        plot(results, args.plot, args.skip)
        print(f"plot written to {args.plot}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    ap = argparse.ArgumentParser(prog="python -m sim_link.calibrate", description=__doc__.split("\n\n")[0])
    add_arguments(ap)
    sys.exit(main(ap.parse_args()))
