"""Evaluation outputs: results.json and results.md from the run records.

Records are the metrics.json of every finished run under ``OUT/runs``
(so exp1 and exp2 campaigns written to one OUT directory share one report).
results.md has, per scenario, the paper's table format (mean and spread over
seeds), the reductions in percent of attitude error L2 against each baseline
(beside the paper's where the paper has them), and the per-lap errors.
"""

from __future__ import annotations

import json
import math
from collections import OrderedDict
from pathlib import Path

import numpy as np

# The paper's Table I/II (hardware, ROSflight): {scenario: {label: (att, pos, vel, s_roll, s_pitch)}}.
PAPER = {
    "exp1_circle": {"none": (6.88, 30.0, 40.2, 5.92, 4.09), "mrac": (6.13, 26.7, 32.0, 5.85, 4.02),
                    "dmrac": (4.93, 24.4, 29.4, 4.42, 2.59), "dnac": (3.06, 16.6, 14.9, 3.08, 1.93)},
    "exp2_rose": {"dmrac": (8.31, 70.0, 49.2, 6.41, 3.98), "dnac": (2.10, 47.0, 19.1, 2.35, 1.73)},
}
PAPER_NAMES = {"none": "PID", "mrac": "PID + MRAC", "dmrac": "PID + DMRAC", "dnac": "PID + DNAC"}

COLUMNS = (("attitude_l2_deg", "attitude L2 (deg)"), ("position_l2_cm", "position L2 (cm)"),
           ("velocity_l2_cms", "velocity L2 (cm/s)"), ("sigma_roll_deg", "sigma roll (deg)"),
           ("sigma_pitch_deg", "sigma pitch (deg)"), ("effort_rms", "effort RMS (norm.)"),
           ("saturation_pct", "at limit (%)"))
BASELINES = ("none", "pid_strong", "mrac", "dmrac")


def collect(out: str | Path) -> list[dict]:
    """Every finished run record under OUT/runs, sorted (scenario, label, seed)."""
    recs = []
    for p in sorted(Path(out).glob("runs/*/*/seed*/metrics.json")):
        try:
            r = json.loads(p.read_text())
        except (OSError, ValueError):
            continue
        if r.get("ok"):
            r["run_dir"] = str(p.parent.relative_to(Path(out)))  # where its truth.csv is
            recs.append(r)
    recs.sort(key=lambda r: (r["scenario"], r["controller"], r["seed"]))
    return recs


def group(recs: list[dict]) -> "OrderedDict[str, OrderedDict[str, list[dict]]]":
    """{scenario: {label: [records]}} in first-seen label order."""
    out: OrderedDict = OrderedDict()
    for r in recs:
        out.setdefault(r["scenario"], OrderedDict()).setdefault(r["controller"], []).append(r)
    return out


def stats(rs: list[dict], key: str) -> tuple[float, float]:
    """(mean, sample standard deviation; 0 for one run) of a metric over runs."""
    v = np.array([float(r[key]) for r in rs], dtype=float)
    return float(np.mean(v)), float(np.std(v, ddof=1)) if v.size > 1 else 0.0


def reduction_pct(base: float, new: float) -> float:
    """100 * (base - new) / base: positive = new is better (lower)."""
    return 100.0 * (base - new) / base if base else math.nan


def write_json(out: str | Path, recs: list[dict]) -> Path:
    p = Path(out) / "results.json"
    p.write_text(json.dumps(recs, indent=1, default=str))
    return p


def _order(labels: list[str], order: list[str] | None) -> list[str]:
    if not order:
        return labels
    return [l for l in order if l in labels] + [l for l in labels if l not in order]


def markdown(recs: list[dict], *, order: list[str] | None = None, command: str | None = None) -> str:
    """The results.md text (see the module docstring)."""
    lines = ["# dnacd evaluation results", ""]
    if command:
        lines += ["Made by:", "", "    " + command, ""]
    lines += ["Mean ± standard deviation over seeds; metrics over t >= warm-up (docs/eval.md).", ""]
    for scn, by in group(recs).items():
        labels = _order(list(by), order)
        any_r = by[labels[0]][0]
        durs = sorted({r["duration_s"] for rs in by.values() for r in rs})
        lines += [f"## {scn}", "",
                  f"{', '.join(f'{d:g}' for d in durs)} s flights, warm-up {any_r['warmup_s']:g} s.", "",
                  "| controller | seeds | " + " | ".join(h for _, h in COLUMNS) + " | cuts |",
                  "|---|---|" + "---|" * len(COLUMNS) + "---|"]
        for lab in labels:
            rs = by[lab]
            cells = []
            for k, _ in COLUMNS:
                m, s = stats(rs, k)
                cells.append(f"{m:.3g} ± {s:.2g}" if k in ("effort_rms",) else f"{m:.2f} ± {s:.2f}")
            cuts = sum(sum(r.get("cuts", {}).values()) for r in rs)
            lines.append(f"| {lab} | {len(rs)} | " + " | ".join(cells) + f" | {cuts} |")
        lines.append("")
        paper = PAPER.get(scn, {})
        if paper:
            lines += ["The paper (hardware):", "",
                      "| controller | " + " | ".join(h for _, h in COLUMNS[:5]) + " |",
                      "|---|" + "---|" * 5]
            for lab, vals in paper.items():
                lines.append(f"| {PAPER_NAMES.get(lab, lab)} | " + " | ".join(f"{v:g}" for v in vals) + " |")
            lines.append("")
        bases = [b for b in BASELINES if b in by]
        if bases:
            lines += ["Reduction of attitude error L2 (%, mean over seeds; positive = better than the baseline):", "",
                      "| controller | " + " | ".join(f"vs {b}" for b in bases) + " |",
                      "|---|" + "---|" * len(bases)]
            for lab in labels:
                m = stats(by[lab], "attitude_l2_deg")[0]
                cells = []
                for b in bases:
                    if b == lab:
                        cells.append("-")
                        continue
                    cell = f"{reduction_pct(stats(by[b], 'attitude_l2_deg')[0], m):.1f}"
                    if lab in paper and b in paper:
                        cell += f" (paper {reduction_pct(paper[b][0], paper[lab][0]):.1f})"
                    cells.append(cell)
                lines.append(f"| {lab} | " + " | ".join(cells) + " |")
            lines.append("")
        nlaps = min((len(r.get("lap_attitude_l2_deg") or []) for rs in by.values() for r in rs), default=0)
        if nlaps:
            lines += ["Attitude error L2 per lap (deg, mean over seeds; lap 1 starts at the warm-up):", "",
                      "| controller | " + " | ".join(str(i + 1) for i in range(nlaps)) + " |",
                      "|---|" + "---|" * nlaps]
            for lab in labels:
                arr = np.array([r["lap_attitude_l2_deg"][:nlaps] for r in by[lab]], dtype=float)
                lines.append(f"| {lab} | " + " | ".join(f"{v:.2f}" for v in arr.mean(axis=0)) + " |")
            lines.append("")
        flagged = [r for rs in by.values() for r in rs if (r.get("lockstep_timeouts") or 0) > 1]
        if flagged:
            lines += ["Runs where the vehicle advanced without the daemon's answer after start-up "
                      "(lockstep timeouts; not guaranteed machine-independent): "
                      + ", ".join(f"{r['controller']}/seed{r['seed']} ({r['lockstep_timeouts']})" for r in flagged), ""]
    return "\n".join(lines)


def write_markdown(out: str | Path, recs: list[dict], **kw) -> Path:
    p = Path(out) / "results.md"
    p.write_text(markdown(recs, **kw))
    return p
