"""End to end: the real daemon flies the real sim_link's exp1_circle in
lockstep, over UDP and over a socat pty serial pair; dnac must clearly beat
none in the same test."""

from pathlib import Path

import pytest

from tests.daemon.dproc import DaemonProc, base_config, write_config
from tests.helpers.simproc import PtyPair, SimProc

pytestmark = pytest.mark.e2e
DURATION_S = 8.0


def fly(tmp: Path, controller: str, transport: str) -> tuple[dict, dict]:
    pair = PtyPair() if transport == "serial" else None
    try:
        link = f"serial:{pair.a}:921600" if pair else "udpin:127.0.0.1:0"
        with SimProc("exp1_circle", link=link, lockstep=True, duration=DURATION_S,
                     extra=["--lockstep-timeout-ms", "5"]) as sim:
            ep = f"serial:{pair.b}:921600" if pair else sim.endpoint.replace("udpin", "udpout")
            extra = {"dnac": {"trainer": "inline"}} if controller == "dnac" else {}
            cfg = base_config(tmp, ep, controller, controller={"lockstep": True, **extra},
                              watchdog={"attitude_timeout_ms": 1000.0,
                                                                   # inline training runs inside steps: no overrun rule here
                                                                   "step_budget_us": 1e6})
            with DaemonProc(write_config(tmp / f"{controller}_{transport}.toml", cfg), tmp / "dnacd.sock") as d:
                summary = sim.wait(180)
                status = d.status()
                assert d.stop() == 0
        return summary, status
    finally:
        if pair:
            pair.close()


@pytest.mark.parametrize("transport", ["udp", "serial"])
def test_dnac_beats_none_in_exp1_circle(tmp_path, transport):
    s_none, st_none = fly(tmp_path, "none", transport)
    s_dnac, st_dnac = fly(tmp_path, "dnac", transport)
    print(f"{transport}: att_rms none {s_none['att_rms_deg']} deg, dnac {s_dnac['att_rms_deg']} deg")
    for s, st in ((s_none, st_none), (s_dnac, st_dnac)):
        # Every ATTITUDE was answered and the vehicle applied the offsets.
        assert st["loop"]["steps"] >= 0.9 * s["ticks"]
        assert s["offsets_accepted"] >= 0.8 * s["ticks"]
        # The stream-rate requests reached the vehicle and were acknowledged.
        assert s["commands"] >= 4
        assert set(st["link"]["streams_accepted"]) == {"ATTITUDE", "ATTITUDE_TARGET",
                                                       "ACTUATOR_CONTROL_TARGET", "LOCAL_POSITION_NED"}
        assert st["heartbeats_sent"] >= 1
        assert st["watchdog"]["cuts"] == {}
    assert st_dnac["trainer"]["cycles"] >= 5
    assert s_dnac["att_rms_deg"] < 0.75 * s_none["att_rms_deg"]
