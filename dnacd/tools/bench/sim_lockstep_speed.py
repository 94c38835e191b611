"""Benchmark: sim_link speed in lockstep with the trivial responder, next to
the physics alone, measured side by side in one run.

    python -m dnacd.tools.bench.sim_lockstep_speed [--sim-s 10] [--scenarios hover,exp1_circle] [--serial]

Prints, per scenario: physics alone (Sim.advance + sample per control tick, in
this process) and lockstep end to end (``python -m sim_link --lockstep`` and
``python -m sim_link.responder`` as two processes over UDP, or a socat pty pair
with --serial), in simulated seconds per wall second, and their ratio.
"""

from __future__ import annotations

import argparse
import sys
import time


from tests.helpers.simproc import PtyPair, SimProc, responder_summary, start_responder


def physics_alone(scenario: str, sim_s: float) -> float:
    from sim_link.core import Sim
    from sim_link.scenario import load_scenario

    scn = load_scenario(scenario)
    sim = Sim(scn, seed=0)
    dt = 1.0 / scn.control_rate_hz
    n = int(round(sim_s / dt))
    t0 = time.perf_counter()
    for _ in range(n):
        sim.sample()
        sim.advance(dt)
    return sim_s / (time.perf_counter() - t0)


def lockstep(scenario: str, sim_s: float, serial: bool) -> dict:
    if serial:
        with PtyPair() as pty:
            sim = SimProc(scenario, link=f"serial:{pty.a}:921600", lockstep=True, duration=sim_s)
            resp = start_responder(f"serial:{pty.b}:921600", "--gain", "0.1", "--idle-s", "1")
            s = sim.wait(600)
            responder_summary(resp)
            sim.__exit__(None, None, None)
            return s
    sim = SimProc(scenario, lockstep=True, duration=sim_s)
    resp = start_responder(f"udpout:127.0.0.1:{sim.port}", "--gain", "0.1", "--idle-s", "1")
    s = sim.wait(600)
    responder_summary(resp)
    sim.__exit__(None, None, None)
    return s


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sim-s", type=float, default=10.0, help="simulated seconds per measurement")
    ap.add_argument("--scenarios", default="hover,exp1_circle")
    ap.add_argument("--serial", action="store_true", help="also run lockstep over a socat pty pair")
    args = ap.parse_args()
    print(f"{'scenario':<14} {'physics alone':>15} {'lockstep udp':>14} {'ratio':>7}"
          + (f" {'lockstep pty':>14}" if args.serial else "") + "   [sim s / wall s]")
    for scn in args.scenarios.split(","):
        phys = physics_alone(scn, args.sim_s)
        s = lockstep(scn, args.sim_s, serial=False)
        line = f"{scn:<14} {phys:>14.1f}x {s['speed_x']:>13.2f}x {s['speed_x'] / phys:>7.3f}"
        if args.serial:
            line += f" {lockstep(scn, args.sim_s, serial=True)['speed_x']:>13.2f}x"
        print(line + f"   (timeouts {s['lockstep_timeouts']}, ticks {s['ticks']})", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
