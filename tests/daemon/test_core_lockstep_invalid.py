"""In lockstep (controller.lockstep) the vehicle waits for the answer to each
ATTITUDE, so the daemon core answers every sample, also one it cannot use
(non-finite or out of range: a tumbling vehicle): a zero stamped with that
sample's own time. Out of lockstep an unusable sample after the cut's zeros
gets no answer (the service's behaviour is unchanged)."""

from __future__ import annotations

import math

from dnacd.config import load_config
from dnacd.core.core import DaemonCore
from dnacd.core.samples import Attitude, AttitudeTarget, Heartbeat, Offset, Torque
from dnacd.service.daemon import build_controller


def _core(lockstep: bool, **watchdog) -> DaemonCore:
    cfg = load_config(None, {"controller": {"name": "none", "lockstep": lockstep},
                             "watchdog": {"hold_s": 0.0, "ramp_s": 0.0, **watchdog}})
    core = DaemonCore(cfg, build_controller(cfg))
    core.on_sample(Heartbeat(True), 0.0)
    return core


def _sample(core: DaemonCore, k: int, *, roll: float = 0.01, target: bool = True) -> list:
    """Step k at 250 Hz (FCU and monotonic time 4k ms): target, torque, ATTITUDE; its commands."""
    t_ms = 4 * k
    now = t_ms * 1e-3
    if target:
        core.on_sample(AttitudeTarget(t_ms, (1.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0, 0), now)
    core.on_sample(Torque(t_ms * 1000, 0, [0.0] * 8), now)
    return core.on_sample(Attitude(t_ms, roll, 0.0, 0.0, 0.0, 0.0, 0.0), now)


def _fly(lockstep: bool) -> list[list[Offset]]:
    core = _core(lockstep, zero_offsets=3)
    answers = []
    for k in range(1, 40):
        t_ms = 4 * k
        roll = 0.01 if k < 20 else math.nan  # from step 20 on the vehicle reports garbage
        out = _sample(core, k, roll=roll)
        answers.append((t_ms * 1000, [c for c in out if isinstance(c, Offset)]))
        core.end_step(1000)
    return answers


def test_lockstep_answers_every_invalid_sample_with_a_zero_of_its_own_time():
    answers = _fly(lockstep=True)
    for t_us, offs in answers:
        assert len(offs) == 1, (t_us, offs)
        assert offs[0].t_us == t_us
    bad = [offs[0] for t_us, offs in answers if t_us >= 80_000]
    assert all(o.zero for o in bad) and bad[0].cut  # the first bad sample cuts, the rest are zeros


def test_out_of_lockstep_the_cut_sends_its_zeros_then_stays_silent():
    answers = _fly(lockstep=False)
    bad = [offs for t_us, offs in answers if t_us >= 80_000]
    assert bad[0] and bad[0][0].cut
    assert not any(bad[5:])  # after the cut's repeated zeros, silence (nothing to answer)


def _fly_target_loss(ticks_per_step: int) -> list:
    """Lockstep; the ATTITUDE_TARGET stream stops at step 20 (target_stale cuts
    50 ms later); ``ticks_per_step`` calls of tick() between samples, at wall
    times spread over the step (a fast or a slow machine). Every Offset, in order."""
    core = _core(True, zero_offsets=100, attitude_timeout_ms=10000.0)
    sent = []
    for k in range(1, 60):
        t_ms = 4 * k
        now = t_ms * 1e-3
        out = _sample(core, k, target=k < 20)
        offs = [c for c in out if isinstance(c, Offset)]
        assert len(offs) == 1, (t_ms, offs)  # one answer per sample, the cutting one included
        sent += [(o.t_us, o.zero, o.cut) for o in offs]
        core.end_step(1000)
        for j in range(ticks_per_step):
            sent += [(o.t_us, o.zero, o.cut) for o in core.tick(now + 0.004 * (j + 1) / (ticks_per_step + 1))
                     if isinstance(o, Offset)]
    return sent


def test_lockstep_cut_zeros_ride_on_the_samples_not_the_wall_clock():
    """The repeated zeros after a cut are one per sample in lockstep, however often
    (at whatever wall times) tick() runs: a cut run is reproducible."""
    quiet, busy = _fly_target_loss(0), _fly_target_loss(8)
    assert quiet == busy
    cut = [i for i, (_, zero, c) in enumerate(quiet) if c]
    assert len(cut) == 1 and all(z for _, z, _ in quiet[cut[0]:])  # cut once, zeros from then on


def _beats(out) -> int:
    from dnacd.core.samples import Beat
    return sum(1 for c in out if isinstance(c, Beat))


def test_lockstep_heartbeats_ride_on_the_answers_by_fcu_time():
    """In lockstep, once samples flow, the heartbeat goes out behind the answer to
    the first sample of each FCU second, never from the wall-clock timer: a frame
    paced by the wall clock lands on the link model's wire at a machine-speed-
    dependent sim time and can push the next answer a period later (two runs of one
    flight parted, tests/daemon/test_e2e_watchdog_oscillation.py). Out of lockstep
    the wall clock paces it, samples or not."""
    for lockstep in (True, False):
        core = _core(lockstep)
        assert _beats(core.tick(0.0)) == 1  # start-up: before any sample, the wall clock
        beats_on_samples = beats_on_ticks = 0
        for k in range(1, 751):  # 3 s of FCU time at 250 Hz
            out = _sample(core, k)
            beats_on_samples += _beats(out)
            if lockstep:
                assert not _beats(out) or isinstance(out[0], Offset)  # behind the answer
            core.end_step(1000)
            # a slow machine: 0.37 s of wall clock between two samples
            beats_on_ticks += _beats(core.tick(0.37 * k))
        if lockstep:
            assert beats_on_ticks == 0 and beats_on_samples == 3, (beats_on_samples, beats_on_ticks)
        else:
            assert beats_on_samples == 0 and beats_on_ticks > 200, (beats_on_samples, beats_on_ticks)


def test_lockstep_invalid_samples_keep_the_heartbeat():
    core = _core(True, zero_offsets=3)
    beats = 0
    for k in range(1, 600):
        out = _sample(core, k, roll=math.nan)  # a tumbling vehicle, answered with zeros
        beats += _beats(out)
        core.end_step(1000)
        core.tick(0.37 * k)
    assert beats == 3  # FCU 4 ms .. 2.396 s: at 4 ms, 1.004 s and 2.004 s
