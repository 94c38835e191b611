"""`dnacd probe` against a real sim_link (MAVSDK over UDP loopback)."""

from __future__ import annotations

import json

import pytest

from dnacd.service.probe import to_mavsdk_url, verdict

from .conftest import dnacd, start_sim, stop_proc

pytestmark = pytest.mark.e2e


def test_probe_reports_streams_and_can_run(sim):
    res = dnacd("probe", sim.dnacd_endpoint, "--duration", "2", "--json", timeout=60)
    assert res.returncode == 0, res.stdout + res.stderr
    rep = json.loads(res.stdout)
    assert rep["can_run"] is True and rep["missing"] == []
    v = rep["vehicle"]
    assert v["system_id"] == 1 and 1 in v["component_ids"]
    assert v["autopilot_type"] == "GENERIC"
    for name in ("ATTITUDE", "ATTITUDE_TARGET", "ACTUATOR_CONTROL_TARGET"):
        assert rep["interval_requests"][name]["result"] == "ACCEPTED"
        assert 200 < rep["streams"][name]["rate_hz"] < 300, rep["streams"][name]
    assert rep["actuator_control_groups"] == [0]
    assert rep["rtt_ms"]["samples"] >= 1 and 0 < rep["rtt_ms"]["p50"] < 50
    human = dnacd("probe", sim.dnacd_endpoint, "--duration", "1", timeout=60)
    assert human.returncode == 0
    assert "CAN run" in human.stdout and "ATTITUDE_TARGET" in human.stdout


def test_probe_names_the_missing_stream(tmp_path):
    s = start_sim(tmp_path, "--fault", "stream_stop:0:1000:message=ATTITUDE_TARGET")
    try:
        res = dnacd("probe", s.dnacd_endpoint, "--duration", "2", "--json", timeout=60)
    finally:
        stop_proc(s.proc)
    assert res.returncode == 6, res.stdout + res.stderr
    rep = json.loads(res.stdout)
    assert rep["can_run"] is False
    assert rep["missing"] == ["ATTITUDE_TARGET: not received"]
    assert rep["streams"]["ATTITUDE"]["rate_hz"] > 200


def test_probe_without_a_vehicle_and_bad_endpoint():
    # a UDP port nobody listens on (we bound it and closed it: free, silent)
    import socket

    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    res = dnacd("probe", f"udpout:127.0.0.1:{port}", "--connect-timeout", "1", timeout=60)
    assert res.returncode == 6 and "no autopilot HEARTBEAT" in res.stdout
    bad = dnacd("probe", "tcp:1.2.3.4:5")
    assert bad.returncode == 2 and "endpoint 'tcp:1.2.3.4:5'" in bad.stderr


def test_endpoint_conversion_and_verdict_rules():
    assert to_mavsdk_url("udpin:0.0.0.0:14550") == "udpin://0.0.0.0:14550"
    assert to_mavsdk_url("udpout:127.0.0.1:14560") == "udpout://127.0.0.1:14560"
    assert to_mavsdk_url("serial:/dev/ttyACM0:921600") == "serial:///dev/ttyACM0:921600"
    for bad in ("serial:/dev/ttyACM0", "udpin:host:0", "udpout:h:x", "foo"):
        with pytest.raises(ValueError):
            to_mavsdk_url(bad)
    good = {"heartbeat_age_s": 0.2, "actuator_control_groups": [0], "rtt_ms": {"p50": 1.0},
            "vehicle": {"version": "1.0.0", "autopilot_type": "GENERIC", "armed": True},
            "streams": {n: {"count": 500, "rate_hz": 250.0}
                        for n in ("ATTITUDE", "ATTITUDE_TARGET", "ACTUATOR_CONTROL_TARGET")}}
    assert verdict(good, 100.0) == ([], [])
    slow = json.loads(json.dumps(good))
    slow["streams"]["ATTITUDE"]["rate_hz"] = 50.0
    slow["actuator_control_groups"] = [1]
    slow["vehicle"]["autopilot_type"] = "PX4"
    missing, warnings = verdict(slow, 100.0)
    assert missing == ["ATTITUDE: 50.0 Hz < 100 Hz needed",
                       "ACTUATOR_CONTROL_TARGET group 0 (total torque): only groups [1] seen"]
    assert any("PX4" in w for w in warnings)
    stale = dict(good, heartbeat_age_s=5.0)
    assert verdict(stale, 100.0)[0][0].startswith("HEARTBEAT")
