"""``dnacd probe ENDPOINT``: pre-flight check of a vehicle through MAVSDK.

It answers, before flight: what is on the other end (autopilot type, version,
system and component ids), do the streams dnacd needs arrive and at what rate
after asking for them, what is the link's round-trip time, and can dnacd run
against it (and if not, what is missing). It only listens and sends requests
(SET_MESSAGE_INTERVAL, TIMESYNC); it never sends torque offsets.

Everything goes through MAVSDK (the mavsdk 4.x native binding): connection,
autopilot discovery, Info (AUTOPILOT_VERSION), and its MavlinkDirect plugin to
count arbitrary messages, send COMMAND_LONG with ACK handling and TIMESYNC.
No pymavlink side channel is needed.

Verdict rules (:func:`verdict`): the vehicle must keep sending HEARTBEAT (one
within the last 2 s at the end of the probe), ATTITUDE, ATTITUDE_TARGET and ACTUATOR_CONTROL_TARGET group 0, each at least
``min_rate_hz``. Everything else (version unknown, interval request denied,
slow round trip, disarmed) is a warning.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Any

log = logging.getLogger("dnacd.service.probe")

# Streams dnacd needs, with their MAVLink message ids (for SET_MESSAGE_INTERVAL).
REQUIRED_STREAMS = {"ATTITUDE": 30, "ATTITUDE_TARGET": 83, "ACTUATOR_CONTROL_TARGET": 140}
HEARTBEAT_MIN_HZ = 0.5
MAV_CMD_SET_MESSAGE_INTERVAL = 511
SLOW_RTT_MS = 20.0
MAV_AUTOPILOT = {0: "GENERIC", 3: "ARDUPILOTMEGA", 8: "INVALID", 12: "PX4"}
MAV_RESULT = {0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED",
              4: "FAILED", 5: "IN_PROGRESS", 6: "CANCELLED"}


def to_mavsdk_url(endpoint: str) -> str:
    """Our endpoint string -> MAVSDK connection URL.

    ``udpin:HOST:PORT`` -> ``udpin://HOST:PORT``, ``udpout:HOST:PORT`` ->
    ``udpout://HOST:PORT``, ``serial:DEVICE:BAUD`` -> ``serial://DEVICE:BAUD``.
    Raises ValueError naming the bad part.
    """
    kind, sep, rest = endpoint.partition(":")
    if not sep or kind not in ("udpin", "udpout", "serial"):
        raise ValueError(f"endpoint {endpoint!r}: expected udpin:HOST:PORT, udpout:HOST:PORT "
                         "or serial:DEVICE:BAUD")
    where, sep, num = rest.rpartition(":")
    if not sep or not where:
        raise ValueError(f"endpoint {endpoint!r}: missing {'BAUD' if kind == 'serial' else 'PORT'}")
    try:
        value = int(num)
    except ValueError:
        value = -1
    if kind == "serial":
        if value <= 0:
            raise ValueError(f"endpoint {endpoint!r}: baud {num!r} is not a positive integer")
    elif not 0 < value < 65536:
        raise ValueError(f"endpoint {endpoint!r}: port {num!r} is not in 1..65535 "
                         "(probe needs a fixed port)")
    return f"{kind}://{where}:{value}"


@dataclass
class StreamStats:
    """Arrivals of one message type during the measurement window."""

    count: int = 0
    first_s: float | None = None
    last_s: float | None = None

    def add(self, now_s: float) -> None:
        self.count += 1
        if self.first_s is None:
            self.first_s = now_s
        self.last_s = now_s


@dataclass
class Collector:
    """Thread-safe sink for MAVSDK's message callback (runs on MAVSDK's thread)."""

    sysid: int
    lock: threading.Lock = field(default_factory=threading.Lock)
    streams: dict[str, StreamStats] = field(default_factory=dict)
    heartbeat: dict | None = None
    act_groups: set[int] = field(default_factory=set)
    timesync: dict[int, float] = field(default_factory=dict)  # our ts1 -> reply time [s]
    measuring: bool = False
    last_heartbeat_s: float | None = None

    def on_message(self, msg: Any, _user_data: Any = None) -> None:
        if msg.system_id != self.sysid:
            return
        now = time.monotonic()
        name = msg.message_name
        parse = name in ("HEARTBEAT", "TIMESYNC") or (name == "ACTUATOR_CONTROL_TARGET"
                                                       and len(self.act_groups) == 0)
        fields = {}
        if parse:
            try:
                fields = json.loads(msg.fields_json)
            except ValueError:
                return
        with self.lock:
            if self.measuring:
                self.streams.setdefault(name, StreamStats()).add(now)
            if name == "HEARTBEAT" and msg.component_id == 1:
                self.heartbeat = fields
                self.last_heartbeat_s = now
            elif name == "ACTUATOR_CONTROL_TARGET" and "group_mlx" in fields:
                self.act_groups.add(int(fields["group_mlx"]))
            elif name == "TIMESYNC" and fields.get("tc1", 0) != 0:
                ts1 = int(fields.get("ts1", 0))
                if ts1 in self.timesync and self.timesync[ts1] == 0.0:
                    self.timesync[ts1] = now


def _command_long(direct: Any, sysid: int, compid: int, command: int, *params: float) -> Any:
    from mavsdk.plugins.mavlink_direct.mavlink_direct import MavlinkMessage

    p = list(params) + [0.0] * (7 - len(params))
    fields = {"target_system": sysid, "target_component": compid, "command": command,
              "confirmation": 0, **{f"param{i + 1}": float(v) for i, v in enumerate(p)}}
    return direct.send_command(MavlinkMessage("COMMAND_LONG", 0, 0, sysid, compid, json.dumps(fields)))


def verdict(report: dict, min_rate_hz: float) -> tuple[list[str], list[str]]:
    """(missing, warnings) from a probe report; dnacd can run iff missing is empty."""
    missing: list[str] = []
    warnings: list[str] = []
    streams = report.get("streams", {})
    age = report.get("heartbeat_age_s")
    if age is None or age > 1.0 / HEARTBEAT_MIN_HZ:
        missing.append("HEARTBEAT: none in the last "
                       f"{1.0 / HEARTBEAT_MIN_HZ:g} s (link lost during the probe?)")
    for name in REQUIRED_STREAMS:
        s = streams.get(name, {})
        rate = s.get("rate_hz", 0.0)
        if not s.get("count"):
            missing.append(f"{name}: not received")
        elif rate < min_rate_hz:
            missing.append(f"{name}: {rate:.1f} Hz < {min_rate_hz:g} Hz needed")
    groups = report.get("actuator_control_groups", [])
    if streams.get("ACTUATOR_CONTROL_TARGET", {}).get("count") and 0 not in groups:
        missing.append(f"ACTUATOR_CONTROL_TARGET group 0 (total torque): only groups {groups} seen")
    for name, req in report.get("interval_requests", {}).items():
        if req.get("result") != "ACCEPTED":
            warnings.append(f"SET_MESSAGE_INTERVAL for {name}: {req.get('result')}")
    rtt = report.get("rtt_ms", {})
    if rtt.get("p50") is None:
        warnings.append("round-trip time unknown (no TIMESYNC reply)")
    elif rtt["p50"] > SLOW_RTT_MS:
        warnings.append(f"round-trip time p50 {rtt['p50']:.1f} ms > {SLOW_RTT_MS:g} ms")
    vehicle = report.get("vehicle", {})
    if vehicle.get("version") is None:
        warnings.append("autopilot version unknown (no AUTOPILOT_VERSION)")
    if vehicle.get("autopilot_type") in ("PX4", "ARDUPILOT"):
        warnings.append("stock PX4/ArduPilot do not apply SET_ACTUATOR_CONTROL_TARGET torque offsets; "
                        "the firmware must implement dnacd's offset contract (docs)")
    if vehicle.get("armed") is False:
        warnings.append("vehicle is disarmed (dnacd holds zero offsets until armed)")
    return missing, warnings


def run_probe(endpoint: str, *, duration_s: float = 3.0, connect_timeout_s: float = 5.0,
              rate_hz: float = 250.0, request: bool = True, min_rate_hz: float = 100.0) -> dict:
    """Probe the vehicle at ``endpoint``; returns the report dict (see module docstring).

    The report always has "can_run" (bool), "missing" and "warnings" (lists of
    strings); a vehicle that never answers yields can_run False, not an exception.
    """
    from mavsdk import ComponentType, Configuration, Mavsdk, log_subscribe
    from mavsdk.plugins.info.info import Info, InfoError
    from mavsdk.plugins.mavlink_direct.mavlink_direct import (MavlinkDirect, MavlinkDirectError,
                                                              MavlinkMessage)

    def mavsdk_log(level: Any, message: str, _file: Any, _line: int) -> bool:
        log.debug("mavsdk %s: %s", getattr(level, "name", level), message)
        return True  # keep MAVSDK's own printing off stdout (--json must stay clean)

    log_subscribe(mavsdk_log)
    url = to_mavsdk_url(endpoint)
    report: dict[str, Any] = {"endpoint": endpoint, "mavsdk_url": url, "vehicle": {},
                              "streams": {}, "interval_requests": {}, "rtt_ms": {},
                              "actuator_control_groups": []}
    mav = Mavsdk(Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER))
    try:
        result = mav.add_any_connection(url)
        if int(result) != 0:  # ConnectionResult.SUCCESS
            report["missing"] = [f"cannot open {url}: {getattr(result, 'name', result)}"]
            report["warnings"], report["can_run"] = [], False
            return report
        t0 = time.monotonic()
        system = mav.first_autopilot(connect_timeout_s)
        if system is None:
            report["missing"] = [f"no autopilot HEARTBEAT within {connect_timeout_s:g} s on {url}"]
            report["warnings"], report["can_run"] = [], False
            return report
        report["connect_s"] = round(time.monotonic() - t0, 3)
        sysid = system.get_system_id()
        vehicle = report["vehicle"]
        vehicle.update(system_id=sysid, component_ids=list(system.component_ids()),
                       autopilot_type=system.autopilot_type().name,
                       vehicle_type=system.vehicle_type().name, version=None)
        collector = Collector(sysid=sysid)
        direct = MavlinkDirect(system)
        direct.subscribe_message("", collector.on_message)

        # Ask for the streams (MAVSDK retransmits and waits for COMMAND_ACK itself).
        if request:
            interval_us = 1e6 / rate_hz
            for name, msg_id in REQUIRED_STREAMS.items():
                t = time.monotonic()
                try:
                    ack = _command_long(direct, sysid, 1, MAV_CMD_SET_MESSAGE_INTERVAL,
                                        msg_id, interval_us)
                    code = int(json.loads(ack.fields_json).get("result", -1))
                    entry = {"result": MAV_RESULT.get(code, str(code))}
                except MavlinkDirectError as exc:
                    entry = {"result": f"no ack ({exc.result.name})"}
                entry["ack_ms"] = round((time.monotonic() - t) * 1e3, 2)
                report["interval_requests"][name] = entry

        # Measure: count arrivals over the window, TIMESYNC round trips meanwhile.
        with collector.lock:
            collector.streams.clear()
            collector.measuring = True
        start = time.monotonic()
        pings = max(5, int(duration_s * 4))
        sent_at: dict[int, float] = {}
        for i in range(pings):
            ts1 = time.monotonic_ns() // 1000 * 1000 + i  # unique per ping
            with collector.lock:
                collector.timesync[ts1] = 0.0
            sent = time.monotonic()
            sent_at[ts1] = sent
            try:
                direct.send_message(MavlinkMessage("TIMESYNC", 0, 0, sysid, 1, json.dumps(
                    {"tc1": 0, "ts1": ts1, "target_system": sysid, "target_component": 1})))
            except MavlinkDirectError:
                pass
            time.sleep(max(0.0, start + (i + 1) * duration_s / pings - time.monotonic()))
        with collector.lock:
            collector.measuring = False
            window = time.monotonic() - start
            for name, s in sorted(collector.streams.items()):
                report["streams"][name] = {"count": s.count, "rate_hz": round(s.count / window, 2)}
            rtts = sorted((collector.timesync[k] - sent_at[k]) * 1e3
                          for k in collector.timesync if collector.timesync[k] and k in sent_at)
            report["actuator_control_groups"] = sorted(collector.act_groups)
            hb = collector.heartbeat or {}
            if collector.last_heartbeat_s is not None:
                report["heartbeat_age_s"] = round(time.monotonic() - collector.last_heartbeat_s, 3)
        report["window_s"] = round(window, 3)
        report["rtt_ms"] = {"method": "TIMESYNC", "samples": len(rtts), "sent": pings,
                            "p50": round(rtts[len(rtts) // 2], 3) if rtts else None,
                            "max": round(rtts[-1], 3) if rtts else None}
        if hb:
            vehicle["heartbeat_autopilot"] = MAV_AUTOPILOT.get(hb.get("autopilot"), hb.get("autopilot"))
            vehicle["mav_type"] = hb.get("type")
            vehicle["armed"] = bool(int(hb.get("base_mode", 0)) & 128)
            vehicle["system_status"] = hb.get("system_status")
        try:
            ver = Info(system).get_version()
            vehicle["version"] = (f"{ver.flight_sw_major}.{ver.flight_sw_minor}."
                                  f"{ver.flight_sw_patch}")
            if ver.flight_sw_git_hash.strip("0"):
                vehicle["version"] += f" ({ver.flight_sw_git_hash[:8]})"
        except InfoError as exc:
            log.debug("no version: %s", exc)
        missing, warnings = verdict(report, min_rate_hz)
        report.update(missing=missing, warnings=warnings, can_run=not missing)
        return report
    finally:
        mav.destroy()


def format_report(r: dict) -> str:
    """Human-readable probe report."""
    v = r.get("vehicle", {})
    lines = [f"endpoint:   {r['endpoint']} (MAVSDK {r['mavsdk_url']})"]
    if v:
        lines.append(f"vehicle:    system {v.get('system_id')} components {v.get('component_ids')}  "
                     f"autopilot {v.get('autopilot_type')} ({v.get('heartbeat_autopilot', '?')})  "
                     f"type {v.get('vehicle_type')}  version {v.get('version') or 'unknown'}  "
                     f"{'armed' if v.get('armed') else 'disarmed'}")
    if r.get("interval_requests"):
        lines.append("requests:   " + ", ".join(f"{k} {e['result']} ({e['ack_ms']:.1f} ms)"
                                                for k, e in r["interval_requests"].items()))
    if r.get("streams"):
        lines.append(f"streams over {r.get('window_s', 0):.1f} s:")
        names = ["HEARTBEAT", *REQUIRED_STREAMS]
        others = [n for n in r["streams"] if n not in names]
        for name in names + sorted(others):
            s = r["streams"].get(name, {"count": 0, "rate_hz": 0.0})
            tag = "needed" if name in names else ""
            lines.append(f"  {name:<26} {s['rate_hz']:>8.1f} Hz  {s['count']:>6}  {tag}")
    rtt = r.get("rtt_ms", {})
    if rtt:
        p50 = "-" if rtt.get("p50") is None else f"{rtt['p50']:.2f}"
        mx = "-" if rtt.get("max") is None else f"{rtt['max']:.2f}"
        lines.append(f"round trip: p50 {p50} ms  max {mx} ms  "
                     f"({rtt.get('samples')}/{rtt.get('sent')} TIMESYNC replies)")
    for w in r.get("warnings", []):
        lines.append(f"warning:    {w}")
    if r.get("can_run"):
        lines.append("verdict:    dnacd CAN run against this vehicle")
    else:
        lines.append("verdict:    dnacd CANNOT run: " + "; ".join(r.get("missing", [])))
    return "\n".join(lines)


def main(args: argparse.Namespace) -> int:
    """CLI entry (arguments defined in dnacd.service.cli): 0 can run, 6 cannot, 2 bad endpoint."""
    if not logging.getLogger().handlers:
        from dnacd.service.logs import setup_logging

        setup_logging("warning")
    try:
        to_mavsdk_url(args.endpoint)
    except ValueError as exc:
        print(f"dnacd probe: {exc}", file=sys.stderr)
        return 2
    for name in ("duration", "connect_timeout", "rate", "min_rate"):
        value = getattr(args, name)
        if not (math.isfinite(value) and value > 0):
            print(f"dnacd probe: --{name.replace('_', '-')} {value} must be a positive number",
                  file=sys.stderr)
            return 2
    report = run_probe(args.endpoint, duration_s=args.duration,
                       connect_timeout_s=args.connect_timeout, rate_hz=args.rate,
                       request=not args.no_request, min_rate_hz=args.min_rate)
    print(json.dumps(report, indent=2) if args.json else format_report(report), flush=True)
    return 0 if report["can_run"] else 6
