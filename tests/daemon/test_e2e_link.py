"""End to end against a fake autopilot process (tests/daemon/fakefcu.py) over
real UDP: heartbeats and stream-rate requests seen at the vehicle, foreign
system/component ids ignored and counted, MAVLink 2 signing (signed session,
forged and unsigned frames rejected with no offset derived from them)."""

import json
import subprocess
import sys

import pytest
from pymavlink.dialects.v20 import common as mav

from tests.daemon.dproc import REPO, DaemonProc, base_config, write_config

pytestmark = pytest.mark.e2e
KEY = bytes(range(1, 33))


def run_fcu(tmp, *, daemon_sections=None, fcu_args=(), duration=3.0):
    fcu = subprocess.Popen([sys.executable, "-m", "tests.daemon.fakefcu", "--duration", str(duration), *fcu_args],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=str(REPO))
    port = int(fcu.stdout.readline().split()[2])
    cfg = base_config(tmp, f"udpout:127.0.0.1:{port}", "none", **(daemon_sections or {}))
    with DaemonProc(write_config(tmp / "d.toml", cfg), tmp / "dnacd.sock") as d:
        out, err = fcu.communicate(timeout=duration + 60)
        status = d.status()
        assert d.stop() == 0
    line = [x for x in out.splitlines() if x.startswith("FAKEFCU SUMMARY ")]
    assert line, err
    return json.loads(line[0][len("FAKEFCU SUMMARY "):]), status


def test_heartbeat_stream_requests_and_foreign_ids(tmp_path):
    got, st = run_fcu(tmp_path, fcu_args=["--foreign"], daemon_sections={"controller": {"name": "none"}})
    hb = got["heartbeats"]
    assert len(hb) >= 2 and all(t == mav.MAV_TYPE_ONBOARD_CONTROLLER and c == 191 for _, t, c in hb)
    gaps = [b[0] - a[0] for a, b in zip(hb, hb[1:])]
    assert all(0.8 < g < 1.3 for g in gaps), gaps  # 1 Hz
    assert got["intervals"] == {"30": 4000.0, "83": 4000.0, "140": 4000.0, "32": 20000.0}
    # The step kernels the daemon runs: the choice this process makes from the same tree and environment.
    from dnacd.control import kernels
    assert st["kernels"] == kernels.status(), st["kernels"]
    from dnacd.link import native  # the framing too: native wherever this process's choice is (no signing here)
    assert st["link"]["framing"]["path"] == native.status()["path"], st["link"]["framing"]
    # Frames from system 2 and from component 2 (absurd attitudes) were ignored and counted.
    assert st["link"]["foreign_frames"] > 500
    assert st["vehicle"]["invalid_attitude"] == 0
    # The status is read after the fake FCU stopped streaming: only staleness cuts
    # (its end, or a stall of this shared box) are expected, never one from the foreign data.
    assert set(st["watchdog"]["cuts"]) <= {"attitude_stale"}, st["watchdog"]
    assert got["nonzero_offsets"] == 0 and got["offsets"] > 200  # controller none: zeros, but engaged


def test_signed_session(tmp_path):
    (tmp_path / "key").write_bytes(KEY)
    got, st = run_fcu(tmp_path, fcu_args=["--key", str(tmp_path / "key"), "--verify-key", str(tmp_path / "key")],
                      daemon_sections={"link": {"signing_key_file": str(tmp_path / "key"), "signing_required": True}})
    assert st["link"]["signing_rejected"] == 0 and set(st["watchdog"]["cuts"]) <= {"attitude_stale"}
    assert got["offsets"] > 200
    assert got["unsigned"] == 0 and got["signed"] > 200  # every frame of the daemon verified with the key


@pytest.mark.parametrize("mode", ["forged", "unsigned"])
def test_signing_required_rejects_forged_and_unsigned(tmp_path, mode):
    (tmp_path / "key").write_bytes(KEY)
    (tmp_path / "wrong").write_bytes(bytes(32))
    args = ["--key", str(tmp_path / "wrong")] if mode == "forged" else []
    got, st = run_fcu(tmp_path, fcu_args=args,
                      daemon_sections={"link": {"signing_key_file": str(tmp_path / "key"), "signing_required": True}})
    assert st["link"]["signing_rejected"] > 500
    assert st["link"]["messages"].get("ATTITUDE", {}).get("count", 0) == 0
    assert st["loop"]["steps"] == 0
    assert got["offsets"] == 0, "an offset was derived from rejected frames"
    assert st["watchdog"]["state"] == "cut"
    assert got["counts"].get("HEARTBEAT", 0) >= 1  # the daemon itself kept talking (signed)
