"""A trivial companion for tests and benchmarks: answers every ATTITUDE.

``python -m sim_link.responder --link udpout:127.0.0.1:PORT`` sends a HEARTBEAT
at start and each wall second, and answers each ATTITUDE with one
SET_ACTUATOR_CONTROL_TARGET (time_usec = time_boot_ms * 1000 of that
ATTITUDE, controls[0..1] = ``roll + (-gain) * roll_rad``, ``pitch + (-gain) *
pitch_rad`` [normalized torque], i.e. a constant plus an optional damping-free
proportional term). It is deterministic: the same ATTITUDE stream gives the same
answers. It exits after ``--idle-s`` seconds without traffic once it heard the
vehicle, or at ``--max-s``, and prints one line ``RESPONDER SUMMARY {json}``.

Blocking sockets, no asyncio: the point is to be a cheap, independent peer.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import select
import signal
import socket
import sys
import time

from .mavlink_io import Decoder, Encoder, mavlink
from .transports import parse_endpoint


class _Udp:
    def __init__(self, ep) -> None:
        self.s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        if ep.kind == "udpin":
            self.s.bind((ep.host, ep.port))
            self.dest = None
        else:
            self.s.bind(("127.0.0.1" if ep.host.startswith("127.") else "0.0.0.0", 0))
            self.dest = (ep.host, ep.port)
        self.fd = self.s.fileno()

    def read(self) -> bytes:
        data, addr = self.s.recvfrom(65536)
        if self.dest is None:
            self.dest = addr
        return data

    def write(self, b: bytes) -> None:
        if self.dest is not None:
            try:
                self.s.sendto(b, self.dest)
            except OSError:
                pass


class _Serial:
    def __init__(self, ep) -> None:
        import termios
        import tty

        self.fd = os.open(ep.device, os.O_RDWR | os.O_NOCTTY)
        tty.setraw(self.fd)
        attrs = termios.tcgetattr(self.fd)
        speed = getattr(termios, f"B{ep.baud}")
        attrs[4] = attrs[5] = speed
        termios.tcsetattr(self.fd, termios.TCSANOW, attrs)

    def read(self) -> bytes:
        return os.read(self.fd, 65536)

    def write(self, b: bytes) -> None:
        os.write(self.fd, b)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sim_link.responder", description=__doc__.split("\n\n")[0])
    p.add_argument("--link", required=True, help="udpout:HOST:PORT (to a sim_link udpin) | udpin:HOST:PORT | serial:DEV:BAUD")
    p.add_argument("--roll", type=float, default=0.0, help="constant roll offset [normalized torque]")
    p.add_argument("--pitch", type=float, default=0.0, help="constant pitch offset [normalized torque]")
    p.add_argument("--gain", type=float, default=0.0, help="proportional gain [normalized torque / rad] on -attitude")
    p.add_argument("--target-system", type=int, default=1)
    p.add_argument("--target-component", type=int, default=1)
    p.add_argument("--system", type=int, default=1, help="our system id")
    p.add_argument("--component", type=int, default=191, help="our component id (191 = onboard computer)")
    p.add_argument("--idle-s", type=float, default=2.0, help="exit after this long without traffic [s, wall]")
    p.add_argument("--max-s", type=float, default=600.0, help="exit after this long in any case [s, wall]")
    args = p.parse_args(argv)

    ep = parse_endpoint(args.link)
    io = _Serial(ep) if ep.kind == "serial" else _Udp(ep)
    enc, dec = Encoder(args.system, args.component), Decoder()
    mav = enc.mav
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    hb = mav.heartbeat_encode(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE)
    t_start = last_rx = time.monotonic()
    next_hb = 0.0
    heard = False
    n_att = n_sent = 0
    while not stop:
        now = time.monotonic()
        if now >= next_hb:
            io.write(enc.frame(hb))
            next_hb = now + 1.0
        if now - t_start > args.max_s or (heard and now - last_rx > args.idle_s):
            break
        r, _, _ = select.select([io.fd], [], [], 0.2)
        if not r:
            continue
        try:
            data = io.read()
        except OSError:
            time.sleep(0.05)
            continue
        last_rx = time.monotonic()
        for m in dec.feed(data):
            heard = True
            if m.get_msgId() != mavlink.MAVLINK_MSG_ID_ATTITUDE:
                continue
            n_att += 1
            roll = m.roll if math.isfinite(m.roll) else 0.0
            pitch = m.pitch if math.isfinite(m.pitch) else 0.0
            u = [args.roll - args.gain * roll, args.pitch - args.gain * pitch, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
            msg = mav.set_actuator_control_target_encode(
                m.time_boot_ms * 1000, 0, args.target_system, args.target_component, u
            )
            io.write(enc.frame(msg))
            n_sent += 1
    print("RESPONDER SUMMARY " + json.dumps({"attitude_rx": n_att, "offsets_tx": n_sent, "bad_frames": dec.bad_frames}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
