"""sim_link over a serial line: a socat pty pair stands in for the cable.

sim_link opens one end (``serial:/dev/pts/N:921600``), the trivial responder
process the other; lockstep proves both directions carry every frame.
"""

from sim_link.truth import read_truth
from tests.helpers.simproc import PtyPair, responder_summary, start_responder


def test_lockstep_over_pty_pair(sim_factory, tmp_path):
    with PtyPair() as pty:
        sim = sim_factory("hover", link=f"serial:{pty.a}:921600", lockstep=True, duration=2.0,
                          truth=tmp_path / "t.csv")
        assert sim.endpoint == f"serial:{pty.a}:921600"
        resp = start_responder(f"serial:{pty.b}:921600", "--roll", "0.05", "--idle-s", "1")
        s = sim.wait(60)
        r = responder_summary(resp)
    assert s["ticks"] == 500
    assert s["offsets_accepted"] == 500 and s["lockstep_timeouts"] == 0 and s["rx_bad_frames"] == 0
    assert r["attitude_rx"] == 500 and r["bad_frames"] == 0
    tr = read_truth(tmp_path / "t.csv")
    assert abs(tr["offset_applied_roll"][1:] - 0.05).max() < 1e-6  # float32 on the wire


def test_bad_serial_device_is_a_clear_error(sim_factory):
    import subprocess
    import sys
    p = subprocess.run([sys.executable, "-m", "sim_link", "--scenario", "hover", "--link",
                        "serial:/dev/does-not-exist:921600"], capture_output=True, text=True, timeout=30)
    assert p.returncode == 1 and "/dev/does-not-exist" in p.stderr
    p = subprocess.run([sys.executable, "-m", "sim_link", "--scenario", "hover", "--link",
                        "serial:/dev/ttyS0:12345"], capture_output=True, text=True, timeout=30)
    assert p.returncode == 2 and "baud 12345" in p.stderr
