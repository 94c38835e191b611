"""End to end (issue 19): an augmentation that oscillates is cut, and the offset
the vehicle APPLIES is zero within 250 ms of the augmentation acting, the link
delay included; repeated cuts back off and then latch it off.

The real daemon and the real sim_link over UDP in lockstep, through dnacd
eval's harness (runner.run_one). The oscillation is the one issue 19 found:
dnac2 at the README's tuned gains (tuned on an ideal link) with the latency
fault 4 ms each way, so each offset lands 8 ms after its sample; it bang-bangs
at ~8 Hz between the authority limits. ramp_s = 0 so that every engagement acts
at full authority at once (a ramp would shrink what reaches the vehicle and
flatter the measurement). Everything is measured at the vehicle, on sim_link's
truth.csv (offset_applied_*: what its autopilot added to the torque).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dnacd.tools.eval import runner
from sim_link.truth import read_truth

pytestmark = [pytest.mark.e2e, pytest.mark.slow]

TUNED_DNAC2 = ["controller.dnac2.gamma_w=1.33", "controller.dnac2.K=10.711596162091553",
               "controller.dnac2.Lambda=49.41989821398514", "controller.dnac2.g_hat=134.9797410303522",
               "controller.dnac2.lr=0.022769265277533313"]
LATENCY = "latency:0:1e9:delay_ms=4"
AUTHORITY = 0.2
HOLD_S = 0.3
TARGET_S = 0.25


def _fly(tmp: Path, extra: list[str], duration_s: float) -> tuple[dict, dict]:
    v = runner.make_variants("dnac2", TUNED_DNAC2 + [f"watchdog.hold_s={HOLD_S}", "watchdog.ramp_s=0.0", f"watchdog.harm_hold_s={HOLD_S}", "watchdog.harm_ramp_s=0.0"] + extra)[0]
    # The ideal link plus the latency fault: exactly 8 ms from sample to applied, the delay the
    # rule's 250 ms target was measured with (the default link model's queueing adds a varying
    # tick of its own; the delay sweep flies the watchdog under it).
    spec = runner.RunSpec("exp1_circle", v, 1, duration_s=duration_s, warmup_s=0.5, faults=(LATENCY,),
                          link_model="ideal")
    rec = runner.run_one(spec, tmp)
    return rec, read_truth(tmp / rec["run_dir"] / "truth.csv")


def _episodes(c: dict) -> list[tuple[int, int]]:
    """[first, end) row ranges where the vehicle applied a non-zero offset."""
    on = (c["offset_applied_roll"] != 0.0) | (c["offset_applied_pitch"] != 0.0)
    d = np.diff(np.concatenate([[0], on.astype(int), [0]]))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def _swings(u: np.ndarray, a: float) -> int:
    """Crossings of the band +-a from one side to the other."""
    side, n = 0, 0
    for x in u:
        s = 1 if x >= a else (-1 if x <= -a else 0)
        if s and s != side:
            n += bool(side)
            side = s
    return n


def test_oscillating_augmentation_is_cut_within_250_ms_at_the_vehicle_then_latched(tmp_path):
    rec, c = _fly(tmp_path, [], 4.0)
    t = c["t_s"]
    eps = _episodes(c)
    assert rec["cuts"].get("oscillation", 0) >= 1, rec["cuts"]
    assert rec["watchdog_latched"] == "oscillation", rec
    assert len(eps) == 3, [(t[a], t[b - 1]) for a, b in eps]  # latch_after = 3: never a fourth
    for a, b in eps:
        acted = t[b] - t[a]  # from the first applied non-zero offset to the first applied zero
        assert acted <= TARGET_S, f"applied for {acted * 1000:.0f} ms from t = {t[a]:.3f} s"
        u = c["offset_applied_roll"][a:b]
        w = c["offset_applied_pitch"][a:b]
        # It was oscillating at the vehicle (not a cut before anything happened).
        assert max(np.abs(u).max(), np.abs(w).max()) > 0.9 * AUTHORITY
    # Back-off: the hold before each re-engagement doubles (0.3 s, then 0.6 s).
    gaps = [t[eps[i + 1][0]] - t[eps[i][1]] for i in range(len(eps) - 1)]
    assert gaps[0] == pytest.approx(HOLD_S, abs=0.03) and gaps[1] == pytest.approx(2 * HOLD_S, abs=0.03), gaps
    assert rec["would_have_crashed"] is None


def test_without_the_new_rules_the_same_augmentation_oscillates_uncut(tmp_path):
    off = ["watchdog.oscillation_swings=1000", "watchdog.saturation_share=1.0"]
    rec, c = _fly(tmp_path, off, 2.0)
    assert not rec["cuts"], rec["cuts"]
    eps = _episodes(c)
    t = c["t_s"]
    (a, b), = eps  # engaged once, never cut
    assert t[b - 1] - t[a] > 1.0
    u = c["offset_applied_roll"][a:b]
    w = c["offset_applied_pitch"][a:b]
    assert max(_swings(u, 0.3 * AUTHORITY), _swings(w, 0.3 * AUTHORITY)) >= 8  # kept swinging at the vehicle


def test_a_run_with_cuts_is_reproducible_under_the_default_link(tmp_path):
    """Lockstep stays deterministic for a seed with cuts too (issue 19): the
    delay sweep's worst case (DNAC-2's tuned gains, the default link model plus
    20 ms each way, the evaluation's own watchdog: harm hold and ramp) flown
    twice gives the same truth, row for row: any wall-clock dependence left in
    the chain (daemon, trainer, link model) shows here. The mechanism that broke
    it before (repeated zeros paced by the wall clock, which parted two runs
    right after the first cut when the machine's speed changed between them) is
    pinned by tests/daemon/test_core_lockstep_invalid.py, where the wall clock
    is the test's to set."""
    from dnacd.tools.eval.beyond import delay_spec

    v = runner.make_variants("dnac2", TUNED_DNAC2)[0]
    spec = runner.RunSpec("exp1_circle", v, 0, duration_s=2.0, warmup_s=0.5,
                          link_model=delay_spec(None, 20.0))
    truths, recs = [], []
    for i in range(2):
        d = tmp_path / f"run{i}"
        rec = runner.run_one(spec, d)
        recs.append(rec)
        truths.append(read_truth(d / rec["run_dir"] / "truth.csv"))
    assert recs[0]["cuts"].get("oscillation", 0) >= 1, recs[0]["cuts"]  # it is a run with a cut
    assert recs[0]["cuts"] == recs[1]["cuts"]
    for k in ("roll", "pitch", "offset_applied_roll", "offset_applied_pitch"):
        assert np.array_equal(truths[0][k], truths[1][k]), k
