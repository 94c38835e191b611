"""How much of the attitude error is the FCU's estimate: truth against estimate, per label.

Run: python -m dnacd.tools.eval.estimate OUT   (a dnacd eval --out directory whose runs kept truth.csv)

Contract (:func:`split`, pure, on one run's truth columns over t_s >= warmup_s;
angles in rad in, deg out):

- ``attitude_l2_deg``: the evaluation's error, target - TRUE attitude (metrics.py);
- ``estimate_l2_deg``: RMS norm of (roll - roll_est, pitch - pitch_est), the
  FCU's estimate against the truth;
- ``tracking_est_l2_deg``: RMS norm of (target - estimate), the error the
  autopilot and the companion see and act on.

Why: the companion reads the FCU's attitude, so an augmentation can drive
tracking_est toward zero but cannot remove the estimate's own error; when
estimate_l2 is most of attitude_l2, no controller on the estimate closes the
rest (the firmware's Mahony filter on exp1, docs/eval.md).
"""

from __future__ import annotations

import argparse
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

from dnacd.tools.eval import metrics, report


def _l2(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.sqrt(np.mean(a * a + b * b))) * metrics.DEG


def split(cols: dict, warmup_s: float) -> dict:
    """The three figures of the module docstring for one run; MetricsError on
    a missing column or an empty window."""
    for c in ("t_s", "roll", "pitch", "roll_est", "pitch_est", "roll_target", "pitch_target"):
        if c not in cols:
            raise metrics.MetricsError(f"truth data has no column {c!r}")
    m = metrics.window_mask(cols["t_s"], warmup_s)
    if not m.any():
        raise metrics.MetricsError(f"no truth rows in the window t_s >= {warmup_s} s")
    er, ep = metrics.attitude_errors(cols)  # target - truth, the evaluation's own definition
    r, p, re_, pe = (cols[k][m] for k in ("roll", "pitch", "roll_est", "pitch_est"))
    rt, pt = cols["roll_target"][m], cols["pitch_target"][m]
    return {"attitude_l2_deg": _l2(er[m], ep[m]), "estimate_l2_deg": _l2(r - re_, p - pe),
            "tracking_est_l2_deg": _l2(rt - re_, pt - pe)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m dnacd.tools.eval.estimate", description=__doc__.splitlines()[0])
    ap.add_argument("out", metavar="OUT", help="a dnacd eval --out directory")
    args = ap.parse_args(argv)
    from sim_link.truth import read_truth

    recs = report.collect(args.out)
    if not recs:
        print(f"estimate: {args.out}: no finished runs", file=sys.stderr)
        return 2
    rows: dict = defaultdict(list)
    for r in recs:
        path = Path(args.out) / r["run_dir"] / "truth.csv"
        try:
            rows[(report.group_key(r), r["controller"])].append(split(read_truth(path), r["warmup_s"]))
        except (OSError, metrics.MetricsError) as e:
            print(f"estimate: {path}: {e}", file=sys.stderr)
    print("| group | label | runs | attitude L2 (truth) [deg] | estimate vs truth [deg] | "
          "target vs estimate [deg] |\n|---|---|---|---|---|---|")
    for (g, lab), xs in rows.items():
        mean = {k: float(np.mean([x[k] for x in xs])) for k in xs[0]}
        print(f"| {g} | {lab} | {len(xs)} | {mean['attitude_l2_deg']:.2f} | {mean['estimate_l2_deg']:.2f} | "
              f"{mean['tracking_est_l2_deg']:.2f} |")
    return 0 if rows else 1


if __name__ == "__main__":
    sys.exit(main())
