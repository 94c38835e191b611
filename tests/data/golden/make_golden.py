"""Generate tests/data/golden/hotpath_golden.npz: the golden outputs the hot
path's refactors must reproduce bit for bit (tests/control/test_golden_outputs.py).

    python tests/data/golden/make_golden.py [--check]

Made from the code at the hotpath2 branch point (d6893b9); regenerate only
when an output change is intended, and say so in the commit. Since then only
``core/*/sha256`` (the hash of every byte the core sends) changed, on purpose,
in issue 21's sixth pass: in lockstep the heartbeat goes out by FCU time (7
heartbeats over the trace instead of 6, at other places in the stream); the
bytes without the heartbeats, and every offset, are the same as before.

Two runs over one synthetic trace of N_SAMPLES samples at 400 Hz of FCU time
(roll/pitch sweeps of several frequencies up to 0.5 rad, seeded noise, a
one 80 ms gap that the adaptation must skip, two non-finite samples):

- ``ctl/<name>``: each controller's ``update`` alone over the first N_CTL
  samples, (N_CTL, 2) added torques [normalized torque];
- ``core/<name>``: the daemon's DaemonCore step with that controller through
  the real codec and translator (the steps of dnacd.service.pipeline.Pipeline
  .on_data, with a fixed step latency instead of the wall clock, and the
  companion's clock advancing a third of a period per datagram) over all
  N_SAMPLES: the sha256 of every byte it sends (``/sha256``), the sha256 of
  the float64 (roll, pitch) of every offset (``/offsets_sha256``) and those
  offsets as float32, the wire's precision (``/offsets32``, for a
  diagnosis and the tolerance check on another platform).

``meta/platform``: :func:`platform_fingerprint`. Bit-identity is a promise on
one platform: another CPU's BLAS kernels or another numpy may round a dot
product differently in the last bit, so the test compares bit for bit only
on the fingerprint the fixture was made on (and with a tolerance elsewhere).

Both use the defaults (dnacd.config's, each controller's), with lockstep
training on the inline runner (the same numpy training core as the process
runner, deterministic and without a process).
"""

from __future__ import annotations

import argparse
import hashlib
import math
import platform
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
FIXTURE = HERE / "hotpath_golden.npz"
N_SAMPLES = 2000  # 5 s of FCU time: the watchdog's default hold (1 s) and ramp (2 s), then engaged
N_CTL = 400  # the controllers alone: the first N_CTL samples
PERIOD_US = 2500  # 400 Hz of FCU time
STEP_LATENCY_NS = 300_000  # the step's receive-to-send time fed to the core (the wall clock's in the daemon)
CONTROLLERS = ("none", "mrac", "dmrac", "dnac", "dnac_aw", "dnac2", "dnac_feedback", "dnac_outer")
GAP_AT, GAP_US = 200, 80_000  # one FCU-time gap > max_dt_s: that step must not adapt
NAN_AT = (300, 1700)  # non-finite attitude samples: the second one cuts an engaged core


def trace() -> dict:
    """The synthetic inputs: t_us (N,), x, x_dot, x_d, x_d_dot, u_total (N, 2)."""
    rng = np.random.default_rng(21)
    k = np.arange(N_SAMPLES)
    t_us = (k + 1) * PERIOD_US + np.where(k >= GAP_AT, GAP_US, 0)
    t = t_us * 1e-6
    w = np.array([2 * math.pi * 0.7, 2 * math.pi * 1.9])
    x_d = np.stack([0.4 * np.sin(w[0] * t), 0.25 * np.sin(w[1] * t + 0.5)], axis=1)
    x_d_dot = np.stack([0.4 * w[0] * np.cos(w[0] * t), 0.25 * w[1] * np.cos(w[1] * t + 0.5)], axis=1)
    lag = np.stack([np.sin(w[0] * (t - 0.06)) * 0.45, np.sin(w[1] * (t - 0.04) + 0.5) * 0.22], axis=1)
    x = lag + rng.normal(0.0, 0.01, (N_SAMPLES, 2))
    x_dot = np.stack([0.45 * w[0] * np.cos(w[0] * (t - 0.06)), 0.22 * w[1] * np.cos(w[1] * (t - 0.04) + 0.5)],
                     axis=1) + rng.normal(0.0, 0.05, (N_SAMPLES, 2))
    u_total = np.clip(np.stack([0.3 * np.sin(w[0] * t + 1.0), -0.2 * np.cos(w[1] * t)], axis=1)
                      + rng.normal(0.0, 0.01, (N_SAMPLES, 2)), -1.0, 1.0)
    x[list(NAN_AT), 0] = np.nan
    return {"t_us": t_us.astype(np.int64), "x": x, "x_dot": x_dot, "x_d": x_d, "x_d_dot": x_d_dot,
            "u_total": u_total}


def _params(name: str) -> dict:
    from dnacd.control import CONTROLLERS as REG
    fields = getattr(REG[name], "__dataclass_fields__", {})
    return {"trainer": "inline"} if "trainer" in fields else {}


def run_controller(name: str, tr: dict) -> np.ndarray:
    """Controller ``name`` at its defaults over the trace: (N, 2) outputs."""
    from dnacd.training.build import build_controller

    c = build_controller(name, _params(name) or None, seed=0, lockstep=True)
    out = np.zeros((N_CTL, 2))
    try:
        for i in range(N_CTL):
            out[i] = c.update(int(tr["t_us"][i]), tr["x"][i], tr["x_dot"][i], tr["x_d"][i], tr["x_d_dot"][i],
                              tr["u_total"][i])
    finally:
        c.close()
    return out


def frames(tr: dict) -> list[bytes]:
    """The trace as an autopilot sends it: HEARTBEAT first, then per sample
    ATTITUDE_TARGET, ACTUATOR_CONTROL_TARGET, ATTITUDE (one datagram each), and
    a HEARTBEAT every 100 samples. The body rates are chosen so that the
    daemon's Euler-rate map gives back about the trace's x_dot."""
    from pymavlink.dialects.v20 import common as mav

    from dnacd.core.attitude import euler_to_quat
    from dnacd.link.codec import FrameSink

    sink = FrameSink()
    m = mav.MAVLink(sink, srcSystem=1, srcComponent=1)

    def enc(msg) -> bytes:
        return msg.pack(m)

    hb = mav.MAVLink_heartbeat_message(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_GENERIC,
                                       mav.MAV_MODE_FLAG_SAFETY_ARMED, 0, mav.MAV_STATE_ACTIVE, 3)
    out = [enc(hb)]
    for i in range(N_SAMPLES):
        t_ms = int(tr["t_us"][i]) // 1000
        xd, xdd, x, xdt, u = (tr[k][i] for k in ("x_d", "x_d_dot", "x", "x_dot", "u_total"))
        out.append(enc(mav.MAVLink_attitude_target_message(t_ms, 0, euler_to_quat(float(xd[0]), float(xd[1]), 0.0),
                                                           float(xdd[0]), float(xdd[1]), 0.0, 0.5)))
        out.append(enc(mav.MAVLink_actuator_control_target_message(
            t_ms * 1000, 0, [float(u[0]), float(u[1]), 0.0, 0.5, 0, 0, 0, 0])))
        out.append(enc(mav.MAVLink_attitude_message(t_ms, float(x[0]), float(x[1]), 0.0,
                                                    float(xdt[0]), float(xdt[1]), 0.0)))
        if i % 100 == 99:
            out.append(enc(hb))
    return out


def run_core(name: str, frame_list: list[bytes]) -> tuple[str, np.ndarray]:
    """The daemon's core with controller ``name`` over the frames: (the sha256
    of all bytes sent, (n_offsets, 2) roll/pitch of the offsets)."""
    from dnacd.config import load_config
    from dnacd.core.core import DaemonCore
    from dnacd.core.samples import Offset
    from dnacd.link.stats import LinkStats
    from dnacd.service.daemon import build_controller, build_messages

    table = {"name": name, "lockstep": True}
    p = _params(name)
    if p:
        table[name] = p
    cfg = load_config(None, {"controller": table, "streams": {"attitude_hz": 400.0, "attitude_target_hz": 400.0,
                                                              "actuator_control_target_hz": 400.0}})
    core = DaemonCore(cfg, build_controller(cfg), wall=lambda: 0.0)
    messages = build_messages(cfg, LinkStats(), datagram=True, periods_ms=core.period_ms, signing_timestamp=0)
    sent: list[bytes] = []
    offsets: list[tuple] = []

    def send(cmds) -> None:
        for c in cmds:
            sent.append(messages.encode(c))
            if c.__class__ is Offset:
                offsets.append((float(c.roll), float(c.pitch)))

    try:
        now_s = 100.0
        send(core.tick(now_s))
        for j, data in enumerate(frame_list):
            now_s = 100.0 + j * (PERIOD_US * 1e-6 / 3)  # three datagrams per period
            # dnacd.service.pipeline.Pipeline.on_data's steps, with a fixed step latency
            for s in messages.decode(data):
                cmds = core.on_sample(s, now_s)
                if cmds:
                    send(cmds)
                core.end_step(STEP_LATENCY_NS)
            if j % 30 == 0:
                send(core.tick(now_s))
    finally:
        core.controller.close()
    return hashlib.sha256(b"".join(sent)).hexdigest(), np.array(offsets, dtype=float).reshape(-1, 2)


def generate() -> dict:
    tr = trace()
    out = {f"trace/{k}": v for k, v in tr.items()}
    fl = frames(tr)
    for name in CONTROLLERS:
        out[f"ctl/{name}"] = run_controller(name, tr)
        sha, offsets = run_core(name, fl)
        out[f"core/{name}/sha256"] = np.array(sha)
        out[f"core/{name}/offsets_sha256"] = np.array(hashlib.sha256(offsets.tobytes()).hexdigest())
        out[f"core/{name}/offsets32"] = offsets.astype(np.float32)
    out["meta/platform"] = np.array(platform_fingerprint())
    return out


def platform_fingerprint() -> str:
    """What the last bit of a float result may depend on besides the code:
    CPU architecture and SIMD level, Python, numpy and its BLAS."""
    import json

    cfg = np.show_config(mode="dicts")
    blas = cfg.get("Build Dependencies", {}).get("blas", {})
    return json.dumps({"machine": platform.machine(), "python": platform.python_version(), "numpy": np.__version__,
                       "blas": [blas.get("name"), blas.get("version")],
                       "simd": cfg.get("SIMD Extensions", {}).get("found")}, sort_keys=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="make_golden.py")
    ap.add_argument("--check", action="store_true", help="compare with the committed fixture instead of writing it")
    a = ap.parse_args(argv)
    out = generate()
    if a.check:
        ref = np.load(FIXTURE)
        bad = [k for k in out if k != "meta/platform" and (k not in ref or ref[k].tobytes() != out[k].tobytes())]
        print("identical" if not bad else f"differs: {bad}")
        return 1 if bad else 0
    np.savez_compressed(FIXTURE, **out)
    print(f"wrote {FIXTURE} ({FIXTURE.stat().st_size} B)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
