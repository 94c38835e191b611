"""The ``echo`` reference: the floor for a Python + pymavlink companion.

``python -m dnacd.tools.bench.echo_ref --link udpout:127.0.0.1:PORT``

A minimal asyncio companion: one UDP DatagramProtocol, pymavlink's generated
MAVLink 2 parser and encoder (no mavutil), and for every ATTITUDE exactly one
SET_ACTUATOR_CONTROL_TARGET with a constant offset (controls[0] = 0.01,
controls[1] = -0.01 normalized torque, time_usec = time_boot_ms * 1000).
Nothing else: no state, no controller, no watchdog, no logging; a HEARTBEAT
once per second so the vehicle hears it. Whatever dnacd spends above this is
the cost of its own work. Exits on SIGTERM/SIGINT.
"""

from __future__ import annotations

import argparse
import asyncio
import signal
import sys

from pymavlink.dialects.v20 import common as mav

from dnacd.link.codec import FrameSink
from dnacd.link.endpoint import parse_endpoint

OFFSET = (0.01, -0.01)  # [normalized torque]


class Echo(asyncio.DatagramProtocol):
    def __init__(self) -> None:
        self.sink = FrameSink()
        self.mav = mav.MAVLink(self.sink, srcSystem=1, srcComponent=191)
        self.mav.robust_parsing = True
        self.tr = None
        self.controls = [OFFSET[0], OFFSET[1], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]

    def connection_made(self, transport) -> None:
        self.tr = transport

    def datagram_received(self, data: bytes, addr) -> None:
        for m in self.mav.parse_buffer(data) or ():
            if m.get_msgId() == mav.MAVLINK_MSG_ID_ATTITUDE:
                self.mav.send(mav.MAVLink_set_actuator_control_target_message(
                    m.time_boot_ms * 1000, 0, 1, 1, self.controls))
                self.tr.sendto(self.sink.buf)

    def error_received(self, exc) -> None:
        pass  # vehicle not up yet (ICMP unreachable)

    def heartbeat(self) -> None:
        self.mav.send(mav.MAVLink_heartbeat_message(mav.MAV_TYPE_ONBOARD_CONTROLLER,
                                                    mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_ACTIVE, 3))
        self.tr.sendto(self.sink.buf)


async def _run(host: str, port: int) -> None:
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    for s in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(s, stop.set)
    tr, proto = await loop.create_datagram_endpoint(Echo, remote_addr=(host, port))
    try:
        while not stop.is_set():
            proto.heartbeat()
            try:
                await asyncio.wait_for(stop.wait(), 1.0)
            except asyncio.TimeoutError:
                pass
    finally:
        tr.close()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m dnacd.tools.bench.echo_ref", description=__doc__.split("\n\n")[0])
    p.add_argument("--link", required=True, help="udpout:HOST:PORT of the vehicle")
    args = p.parse_args(argv)
    try:
        ep = parse_endpoint(args.link)
    except ValueError as e:
        print(f"echo_ref: --link {args.link!r}: {e}", file=sys.stderr)
        return 2
    if ep.kind != "udpout":
        print(f"echo_ref: --link {args.link!r}: only udpout:HOST:PORT is supported", file=sys.stderr)
        return 2
    asyncio.run(_run(ep.host, ep.port))
    return 0


if __name__ == "__main__":
    sys.exit(main())
