"""MAVLink 2 signing end to end between the real daemon and the real sim_link
(both sign, both verify), and what each side does with frames that are not
signed with its key."""

from pathlib import Path

import pytest

from tests.daemon.dproc import DaemonProc, base_config, read_rx, write_config
from tests.helpers.simproc import SimProc

pytestmark = pytest.mark.e2e


def _key(path: Path, seed: int) -> Path:
    path.write_bytes(bytes((seed * 31 + i * 7) % 256 for i in range(32)))
    return path


def _fly(tmp: Path, sim_key: Path | None, daemon_key: Path | None, sim_required: bool, daemon_required: bool,
         lockstep: bool = True):
    extra = ["--lockstep-timeout-ms", "5"] if lockstep else []
    if sim_key:
        extra += ["--signing-key", str(sim_key)] + (["--signing-required"] if sim_required else [])
    rx = tmp / "rx.csv"
    # Real time runs long enough for the daemon to start (imports take seconds here).
    with SimProc("hover", lockstep=lockstep, duration=2.0 if lockstep else 8.0, rx_log=str(rx), extra=extra) as sim:
        link = {"endpoint": sim.endpoint.replace("udpin", "udpout")}
        if daemon_key:
            link.update(signing_key_file=str(daemon_key), signing_required=daemon_required)
        # Real-time cases fly `none`: no torch import, so the daemon is up within the run.
        name = "dnac" if lockstep else "none"
        ctrl = {"lockstep": True, "dnac": {"trainer": "inline"}} if lockstep else {}
        cfg = base_config(tmp, "", name, link=link, controller=ctrl,
                          watchdog={"attitude_timeout_ms": 1000.0, "step_budget_us": 1e6})
        with DaemonProc(write_config(tmp / "cfg.toml", cfg), tmp / "dnacd.sock") as d:
            summary = sim.wait(120)
            status = d.status()
            assert d.stop() == 0
    return summary, status, read_rx(rx)


def test_signed_session_with_sim_link(tmp_path):
    key = _key(tmp_path / "key", 1)
    summary, status, rx = _fly(tmp_path, key, key, True, True)
    assert summary["signing"] and summary["rx_signing_rejected"] == 0
    assert status["link"]["signing_rejected"] == 0
    assert summary["offsets_accepted"] >= 0.8 * summary["ticks"]  # the vehicle acted on signed offsets
    assert status["loop"]["steps"] >= 0.9 * summary["ticks"]      # the daemon acted on signed telemetry
    assert summary["peer_heartbeats"] >= 1


def test_vehicle_requiring_signing_ignores_an_unsigned_companion(tmp_path):
    # Real time: a lockstep vehicle would wait for a peer it can hear, forever.
    key = _key(tmp_path / "key", 1)
    summary, status, rx = _fly(tmp_path, key, None, True, False, lockstep=False)
    assert summary["rx_signing_rejected"] >= 3  # the daemon's heartbeats and stream requests
    assert summary["rx_messages"] == 0 and summary["commands"] == 0
    assert summary["offsets_accepted"] == 0 and summary["offsets_rx"] == 0
    assert rx == []


def test_companion_requiring_signing_ignores_a_vehicle_with_another_key(tmp_path):
    summary, status, rx = _fly(tmp_path, _key(tmp_path / "k1", 1), _key(tmp_path / "k2", 2), False, True,
                               lockstep=False)
    assert status["link"]["signing_rejected"] > 100
    assert status["loop"]["steps"] == 0
    # Nothing derived from the forged telemetry reached the vehicle: no offsets at all.
    assert summary["offsets_rx"] == 0 and rx == []
