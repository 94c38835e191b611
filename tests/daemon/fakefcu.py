"""A small fake autopilot for the daemon's signing / foreign-id / heartbeat
tests: a real process on a real UDP socket (``python -m tests.daemon.fakefcu``).

It listens on udpin 127.0.0.1:0 (prints ``FAKEFCU READY <port>``), streams as
system 1 component 1 at 250 Hz ATTITUDE_TARGET, ACTUATOR_CONTROL_TARGET,
ATTITUDE (+ HEARTBEAT 1 Hz, armed), answers SET_MESSAGE_INTERVAL with an
ACCEPTED ack, and at the end prints ``FAKEFCU SUMMARY {json}`` with what it
received. Options: --key FILE signs its frames with that key (a wrong key =
forged frames); --foreign also streams the same messages, with absurd values,
as system 2 and as component 2; --duration S.
"""

import argparse
import json
import math
import socket
import sys
import time

from pymavlink.dialects.v20 import common as mav

from dnacd.config import read_signing_key
from dnacd.link.signing import setup_signing


class Out:
    def __init__(self, sock):
        self.sock, self.peer = sock, None

    def write(self, b):
        if self.peer:
            self.sock.sendto(bytes(b), self.peer)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--key")
    ap.add_argument("--verify-key", help="key to check the daemon's signatures with")
    ap.add_argument("--foreign", action="store_true")
    ap.add_argument("--duration", type=float, default=3.0)
    a = ap.parse_args()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.setblocking(False)
    out = Out(sock)
    tx = {(1, 1): mav.MAVLink(out, 1, 1)}
    if a.foreign:
        tx[(2, 1)] = mav.MAVLink(out, 2, 1)
        tx[(1, 2)] = mav.MAVLink(out, 1, 2)
    if a.key:
        k = read_signing_key(a.key)
        for m in tx.values():
            setup_signing(m, k, 0, True)
    rx = mav.MAVLink(None)
    rx.robust_parsing = True
    if a.verify_key:
        setup_signing(rx, read_signing_key(a.verify_key), 0, False)
    print(f"FAKEFCU READY {sock.getsockname()[1]}", flush=True)
    got = {"counts": {}, "heartbeats": [], "intervals": {}, "offsets": 0, "nonzero_offsets": 0,
           "signed": 0, "unsigned": 0, "statustext": []}
    t0 = None
    tick = 0
    end = None
    while True:
        now = time.monotonic()
        try:
            while True:
                data, addr = sock.recvfrom(65536)
                out.peer = addr
                for m in rx.parse_buffer(data) or []:
                    if m.get_type() == "BAD_DATA":
                        continue
                    got["counts"][m.get_type()] = got["counts"].get(m.get_type(), 0) + 1
                    got["signed" if m.get_signed() else "unsigned"] += 1
                    if m.get_type() == "HEARTBEAT":
                        got["heartbeats"].append([now, m.type, m.get_srcComponent()])
                    elif m.get_type() == "COMMAND_LONG" and m.command == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
                        got["intervals"][str(int(m.param1))] = m.param2
                        tx[(1, 1)].send(mav.MAVLink_command_ack_message(m.command, mav.MAV_RESULT_ACCEPTED))
                    elif m.get_type() == "SET_ACTUATOR_CONTROL_TARGET":
                        got["offsets"] += 1
                        got["nonzero_offsets"] += int(m.controls[0] != 0 or m.controls[1] != 0)
                    elif m.get_type() == "STATUSTEXT":
                        got["statustext"].append(m.text)
        except BlockingIOError:
            pass
        if out.peer is None:
            time.sleep(0.002)
            continue
        if t0 is None:
            t0 = now
            end = now + a.duration
        if now >= end:
            break
        if now >= t0 + tick * 0.004:
            t_ms = tick * 4
            for (sysid, comp), m in tx.items():
                bad = (sysid, comp) != (1, 1)
                if tick % 250 == 0:
                    m.send(mav.MAVLink_heartbeat_message(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_GENERIC,
                                                         mav.MAV_MODE_FLAG_SAFETY_ARMED, 0, mav.MAV_STATE_ACTIVE, 3))
                r = 0.05 * math.sin(t_ms / 500.0)
                q = [math.cos(r / 2), math.sin(r / 2), 0.0, 0.0]
                m.send(mav.MAVLink_attitude_target_message(t_ms, 0, q, 0.0, 0.0, 0.0, 0.5))
                m.send(mav.MAVLink_actuator_control_target_message(t_ms * 1000, 0, [0.01] + [0.0] * 7))
                m.send(mav.MAVLink_attitude_message(t_ms, 1.5 if bad else 0.0, 1.4 if bad else 0.0, 0.0,
                                                    0.0, 0.0, 0.0))
            tick += 1
        time.sleep(0.0005)
    print("FAKEFCU SUMMARY " + json.dumps(got), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
