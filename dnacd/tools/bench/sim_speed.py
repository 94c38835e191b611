"""Physics speed of sim_link's vehicle core: simulated seconds per wall second.

    python -m dnacd.tools.bench.sim_speed [--sim-s 20] [--repeat 3] [SCENARIO ...]

For each scenario (default: hover, nominal_circle, exp1_circle, exp2_rose),
measured side by side in one process, best of --repeat runs:

- physics: Sim.advance() per control tick only (1 kHz RK4 step, autopilot at
  250 Hz, the scenario's disturbances) - the target is >= 20x real time for
  exp1_circle;
- +sample+truth: also Sim.sample() and Sim.truth() every tick (what the
  MAVLink server does per tick, minus the wire).

The MAVLink lockstep figure (with a trivial responder) is the MAVLink side's
benchmark. The machine's load average is printed, since other processes on a
2-core machine change the wall figures; "per CPU s" divides by this
process's CPU time instead, i.e. what one idle core would give.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time


from sim_link.core import Sim
from sim_link.scenario import load_scenario


def run(name: str, sim_s: float, with_truth: bool, drop: str | None = None) -> tuple[float, float]:
    """(simulated s per wall s, simulated s per CPU s of this process)."""
    scn = load_scenario(name)
    if drop:
        scn = dataclasses.replace(scn, disturbances=tuple(d for d in scn.disturbances if d.type != drop))
    sim = Sim(scn)
    h = 1.0 / scn.control_rate_hz
    n = int(round(sim_s / h))
    t0 = time.perf_counter()
    c0 = time.process_time()
    if with_truth:
        for _ in range(n):
            sim.advance(h)
            sim.sample()
            sim.truth()
    else:
        for _ in range(n):
            sim.advance(h)
    return sim_s / (time.perf_counter() - t0), sim_s / (time.process_time() - c0)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scenarios", nargs="*", default=["hover", "nominal_circle", "exp1_circle", "exp2_rose"])
    ap.add_argument("--sim-s", type=float, default=20.0, help="simulated seconds per run")
    ap.add_argument("--repeat", type=int, default=3, help="runs per figure (the best is printed)")
    ap.add_argument("--drop", default=None, metavar="TYPE",
                    help="also measure each scenario without its disturbances of this type (e.g. bottle)")
    a = ap.parse_args()
    print(f"load average {os.getloadavg()[0]:.2f}; {a.sim_s:g} simulated s per run, best of {a.repeat}")
    print(f"{'scenario':22s} {'physics [x real]':>16s} {'(per CPU s)':>12s} "
          f"{'+sample+truth [x]':>18s} {'(per CPU s)':>12s} {'us/physics step':>16s}")
    jobs = [(n, None) for n in a.scenarios] + ([(n, a.drop) for n in a.scenarios] if a.drop else [])
    for name, drop in jobs:
        phys = max(run(name, a.sim_s, False, drop) for _ in range(a.repeat))
        full = max(run(name, a.sim_s, True, drop) for _ in range(a.repeat))
        scn = load_scenario(name)
        us = 1e6 / (phys[0] * scn.physics_rate_hz)
        label = name + (f"-{drop}" if drop else "")
        print(f"{label:22s} {phys[0]:16.1f} {phys[1]:12.1f} {full[0]:18.1f} {full[1]:12.1f} {us:16.1f}")
        sys.stdout.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
