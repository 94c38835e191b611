"""End to end: the dnac trainer worker process is killed (a test hook: SIGKILL
to the pid the daemon reports) -> the watchdog cuts with trainer_dead, sends no
offsets while the worker is down, and re-engages once the controller has
restarted it; an operator cut/resume over the control socket is honoured."""

import os
import signal
import subprocess
import sys
import time

import pytest

from tests.daemon.dproc import REPO, DaemonProc, base_config, write_config

pytestmark = pytest.mark.e2e


def test_trainer_killed_cuts_and_operator_cut_resume(tmp_path):
    fcu = subprocess.Popen([sys.executable, "-m", "tests.daemon.fakefcu", "--duration", "30"],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=str(REPO))
    try:
        port = int(fcu.stdout.readline().split()[2])
        cfg = base_config(tmp_path, f"udpout:127.0.0.1:{port}", "dnac",
                          watchdog={"attitude_timeout_ms": 250.0, "step_budget_us": 20000.0})
        with DaemonProc(write_config(tmp_path / "t.toml", cfg), tmp_path / "dnacd.sock", timeout=90) as d:
            d.wait_until(lambda s: s["watchdog"]["state"] == "engaged", 20, "engaged")
            assert d.cmd_("cut", reason="test")["ok"]
            st = d.status()
            assert st["watchdog"]["state"] == "cut" and st["watchdog"]["last_cut_reason"] == "operator"
            time.sleep(0.5)
            assert d.status()["watchdog"]["state"] == "cut", "must stay cut until resume"
            assert d.cmd_("resume")["ok"]
            st = d.wait_until(lambda s: s["watchdog"]["state"] == "engaged", 10, "re-engaged after resume")
            pid = st["trainer"]["pid"]
            assert pid and st["trainer"]["alive"]
            os.kill(pid, signal.SIGKILL)
            st = d.wait_until(lambda s: "trainer_dead" in s["watchdog"]["active"], 5, "trainer_dead")
            assert st["watchdog"]["state"] == "cut" and st["watchdog"]["cuts"].get("trainer_dead") == 1
            n = st["offsets_sent"]
            if not st["trainer"]["alive"]:  # (a restart may already be under way)
                time.sleep(0.3)
                st2 = d.status()
                if not st2["trainer"]["alive"]:
                    assert st2["watchdog"]["state"] == "cut" and st2["offsets_sent"] == n, "offsets without a trainer"
            st = d.wait_until(lambda s: s["trainer"]["alive"] and s["trainer"]["restarts"] == 1, 60, "restarted")
            assert st["trainer"]["pid"] != pid
            st = d.wait_until(lambda s: s["watchdog"]["state"] == "engaged", 20, "re-engaged after restart")
            assert st["offsets_sent"] > n
            assert d.stop() == 0
    finally:
        fcu.kill()
        fcu.wait()
