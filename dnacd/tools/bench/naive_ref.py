"""The ``naive`` reference: the loop a typical research node has.

``python -m dnacd.tools.bench.naive_ref --link udpout:127.0.0.1:PORT``

What a first implementation of the paper usually looks like, written the
straightforward way on purpose (this is the baseline dnacd is compared to,
not code to copy):

- ``pymavlink.mavutil.mavlink_connection`` and a blocking ``recv_match`` loop
  (mavutil's polling receive with wall-clock timeouts);
- the same DNAC law as dnacd (K = 10, K_s = 0.001, g_hat = 100, Gamma_W = 10,
  the 2-3-4-8 network) but computed with a torch forward pass per step;
- the inner-layer training inline in the loop: when the 100-sample buffer is
  full, 5 epochs x 5 batches of Adam run right there, before the reply to the
  ATTITUDE that filled it;
- torch's default thread settings, no process priority tweaks.

Every ATTITUDE gets one SET_ACTUATOR_CONTROL_TARGET with time_usec =
time_boot_ms * 1000 (the offset contract), so the bench vehicle can time it.
Exits on SIGTERM/SIGINT.
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
import time


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m dnacd.tools.bench.naive_ref", description=__doc__.split("\n\n")[0])
    p.add_argument("--link", required=True, help="udpout:HOST:PORT of the vehicle")
    args = p.parse_args(argv)
    if not args.link.startswith("udpout:"):
        print(f"naive_ref: --link {args.link!r}: only udpout:HOST:PORT is supported", file=sys.stderr)
        return 2

    import torch
    from pymavlink import mavutil

    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    signal.signal(signal.SIGINT, lambda *_: stop.append(1))

    conn = mavutil.mavlink_connection(args.link, source_system=1, source_component=191, dialect="common")
    K, K_s, g_hat, gamma = 10.0, 0.001, 100.0, 10.0
    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Linear(2, 3), torch.nn.Tanh(), torch.nn.Linear(3, 4),
                              torch.nn.LogSigmoid(), torch.nn.Linear(4, 8), torch.nn.Tanh())
    W = torch.zeros(8, 2)
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    buffer = []
    x_d = torch.zeros(2)
    x_d_dot = torch.zeros(2)
    u_total = torch.zeros(2)
    last_t = None
    next_hb = 0.0
    while not stop:
        if time.monotonic() >= next_hb:
            next_hb = time.monotonic() + 1.0
            conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                                    mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        msg = conn.recv_match(type=["ATTITUDE", "ATTITUDE_TARGET", "ACTUATOR_CONTROL_TARGET"],
                              blocking=True, timeout=0.5)
        if msg is None:
            continue
        kind = msg.get_type()
        if kind == "ATTITUDE_TARGET":
            w, qx, qy, qz = msg.q
            x_d = torch.tensor([math.atan2(2 * (w * qx + qy * qz), 1 - 2 * (qx * qx + qy * qy)),
                                math.asin(max(-1.0, min(1.0, 2 * (w * qy - qz * qx))))])
            x_d_dot = torch.tensor([msg.body_roll_rate, msg.body_pitch_rate])
            continue
        if kind == "ACTUATOR_CONTROL_TARGET":
            u_total = torch.tensor([msg.controls[0], msg.controls[1]])
            continue
        x = torch.tensor([msg.roll, msg.pitch])
        x_dot = torch.tensor([msg.rollspeed, msg.pitchspeed])
        t = msg.time_boot_ms * 1e-3
        dt = 0.0 if last_t is None else t - last_t
        last_t = t
        e = x - x_d
        with torch.no_grad():
            phi = net(x)
            f_hat = W.T @ phi
            u = (-K * e - K_s * torch.sign(e) + x_d_dot - f_hat) / g_hat
            if 0.0 < dt < 0.05:
                W += gamma * torch.outer(phi, e) * dt
        u = torch.clamp(u, -0.2, 0.2)
        buffer.append(torch.cat([x_dot, x, g_hat * u_total]))
        if len(buffer) == 100:  # train the inner layers right here, in the loop
            data = torch.stack(buffer)
            buffer = []
            for _ in range(5):
                for idx in torch.randperm(100).view(5, 20):
                    b = data[idx]
                    pred = net(b[:, 2:4]) @ W + b[:, 4:6]
                    loss = torch.nn.functional.smooth_l1_loss(pred, b[:, 0:2])
                    opt.zero_grad()
                    loss.backward()
                    opt.step()
        conn.mav.set_actuator_control_target_send(msg.time_boot_ms * 1000, 0, 1, 1,
                                                  [float(u[0]), float(u[1]), 0, 0, 0, 0, 0, 0])
    conn.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
