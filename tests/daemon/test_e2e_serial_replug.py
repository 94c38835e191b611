"""End to end: the companion's serial device is unplugged and replugged
(socat killed and restarted with the same link name: a new pty appears at the
same path, as a re-enumerated USB adapter does). The daemon survives, cuts
with link_lost meanwhile and resumes the loop. The vehicle is sim_link on
UDP; socat bridges the pty to it."""

import os
import shutil
import subprocess
import time

import pytest

from dnacd.link.ports import free_port
from tests.daemon.dproc import DaemonProc, base_config, write_config
from tests.helpers.simproc import SimProc

pytestmark = pytest.mark.e2e


def bridge(dev: str, port: int) -> subprocess.Popen:
    p = subprocess.Popen(["socat", f"pty,raw,echo=0,link={dev}", f"UDP:127.0.0.1:{port}"],
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    end = time.monotonic() + 5
    while not os.path.exists(dev):
        assert time.monotonic() < end, "socat did not create the pty"
        time.sleep(0.01)
    return p


@pytest.mark.skipif(shutil.which("socat") is None, reason="socat not installed (.ci/setup installs it)")
def test_serial_unplug_replug_survived(tmp_path):
    port = free_port(udp=True)
    dev = str(tmp_path / "ttyFCU")
    cfg = base_config(tmp_path, f"serial:{dev}:921600", "none",
                      link={"reconnect_min_s": 0.05, "reconnect_max_s": 0.2},
                      watchdog={"attitude_timeout_ms": 200.0})
    with DaemonProc(write_config(tmp_path / "s.toml", cfg), tmp_path / "dnacd.sock") as d, \
            SimProc("hover", link=f"udpin:127.0.0.1:{port}", duration=60) as sim:
        sock = bridge(dev, port)
        try:
            st = d.wait_until(lambda s: s["watchdog"]["state"] == "engaged", 20, "engaged")
            steps0 = st["loop"]["steps"]
            sock.terminate()
            sock.wait(5)
            st = d.wait_until(lambda s: "link_lost" in s["watchdog"]["active"], 5, "link_lost")
            assert st["watchdog"]["state"] == "cut"
            time.sleep(0.5)  # unplugged for a while: the daemon retries with backoff
            assert d.proc.poll() is None
            sock = bridge(dev, port)
            st = d.wait_until(lambda s: s["watchdog"]["state"] == "engaged" and s["link"]["reconnects"] >= 1,
                              20, "re-engaged after replug")
            steps1 = st["loop"]["steps"]
            time.sleep(0.5)
            st = d.status()
            assert st["loop"]["steps"] > steps1 > steps0, "the loop resumed"
            assert "link_lost" in st["watchdog"]["triggers"]
            assert st["link"]["connected"]
        finally:
            sock.terminate()
            sock.wait(5)
        assert d.stop() == 0
        summary = sim.stop()
    assert summary["offsets_accepted"] > 100
