"""The service unit passes systemd-analyze verify (no warnings) and scores <= 4.0 exposure.

systemd-analyze verify checks that ExecStart's binary exists; /usr/local/bin/dnacd
is the documented install path and does not exist on a test machine, so the test
verifies a temporary copy whose ExecStart points at this interpreter running the
same CLI module (everything else identical).
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
UNIT = ROOT / "systemd" / "dnacd.service"
DROPIN = ROOT / "systemd" / "dnacd.service.d" / "realtime.conf.example"

pytestmark = pytest.mark.skipif(shutil.which("systemd-analyze") is None,
                                reason="systemd-analyze not installed (.ci/setup installs it)")


def _testable_copy(tmp_path: Path, extra: str = "") -> Path:
    text = UNIT.read_text()
    assert "ExecStart=/usr/local/bin/dnacd run --config /etc/dnacd/config.toml" in text
    text = text.replace("ExecStart=/usr/local/bin/dnacd run",
                        f"ExecStart={sys.executable} -m dnacd.service.cli run")
    unit = tmp_path / "dnacd.service"
    unit.write_text(text + extra)
    return unit


def _verify(unit: Path) -> subprocess.CompletedProcess:
    return subprocess.run(["systemd-analyze", "verify", str(unit)], capture_output=True,
                          text=True, timeout=60, cwd=unit.parent)


def test_unit_verifies_without_warnings(tmp_path):
    res = _verify(_testable_copy(tmp_path))
    print(res.stderr)
    assert res.returncode == 0
    assert res.stderr.strip() == ""


def test_realtime_dropin_verifies_without_warnings(tmp_path):
    # The drop-in's [Service] lines appended to the unit = what systemd merges.
    res = _verify(_testable_copy(tmp_path, "\n" + DROPIN.read_text()))
    print(res.stderr)
    assert res.returncode == 0 and res.stderr.strip() == ""


def test_verify_catches_a_bad_key(tmp_path):
    # The check above can fail: a misspelt directive makes stderr non-empty.
    res = _verify(_testable_copy(tmp_path, "\n[Service]\nProtectSistem=strict\n"))
    assert "ProtectSistem" in res.stderr


def test_security_exposure_at_most_4(tmp_path):
    res = subprocess.run(["systemd-analyze", "security", "--offline=yes", str(_testable_copy(tmp_path))],
                         capture_output=True, text=True, timeout=60)
    m = re.search(r"Overall exposure level for \S+: ([0-9.]+)", res.stdout + res.stderr)
    assert m, res.stdout + res.stderr
    score = float(m.group(1))
    print(f"systemd-analyze security --offline=yes exposure: {score}")
    assert score <= 4.0


def test_unit_has_the_required_directives():
    text = UNIT.read_text()
    for line in ("Type=notify", "NotifyAccess=main", "WatchdogSec=2s", "Restart=on-failure",
                 "User=dnacd", "SupplementaryGroups=dialout", "DevicePolicy=closed",
                 "DeviceAllow=char-ttyACM rw", "DeviceAllow=char-ttyUSB rw",
                 "RuntimeDirectory=dnacd", "ConfigurationDirectory=dnacd", "ProtectSystem=strict",
                 "NoNewPrivileges=yes", "PrivateTmp=yes", "IPAddressDeny=any"):
        assert re.search(rf"^{re.escape(line)}$", text, re.M), line
