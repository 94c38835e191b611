"""What to fly: one recommendation per airframe, scenario and backend, under the default link.

Run::

    python -m dnacd.tools.eval.whattofly [AIRFRAME=]RESULTS_DIR[:TAG]... [--delay [AIRFRAME=]SWEEP_DIR]...
        [--cpu STEP.json] [--out FILE] [--into DOC.md]

Inputs:

- RESULTS_DIR: the ``--out`` directory of ``dnacd eval`` runs (their
  ``runs/*/*/seed*/metrics.json`` and ``lost.json``, :func:`report.collect`).
  ``AIRFRAME=`` names the airframe its records flew; without it the record's
  ``vehicle`` field, else ``vehicle <first 8 of vehicle_sha256>``. ``:TAG``
  renames its labels LABEL:TAG: two tunings of a label (two tuned files, each
  evaluated on the same seeds) then compete as two candidates, paired by seed.
- SWEEP_DIR: the ``--out`` of ``dnacd eval --experiment delay`` (its
  ``delay.json`` and the records' scenario) for the delay margin; several per
  airframe and scenario: a label's margin comes from the one that flew its
  parameters (a tagged label by its name without the tag).
- STEP.json: ``python -m dnacd.tools.bench.controller_step --json STEP.json``
  (each controller's update() p50 [us], each training cycle [ms]) for the CPU cost.

Only groups flown under sim_link's default link model count (a group key
without `` [link ...]``: report.group_key). Per group (:func:`recommend`):

1. Clean labels: no watchdog cut, no lost flight and no crash-limit crossing
   in any seed, and, where the delay sweep flew the label with the same
   parameters, at least MIN_DELAY_PERIODS (one control period) of added
   one-way delay held. The others are listed as excluded, with why.
2. The strongest baseline: the clean label without a learned term
   (:func:`report.is_baseline`) with the lowest mean attitude L2.
3. The recommended controller: among the clean learned labels whose paired
   reduction against the strongest baseline has a 95 % interval above zero,
   the one with the lowest mean attitude L2. When none has, the strongest
   baseline itself, and the section says that no learned controller beats it
   (naming the best learned label and its interval): that is the answer.
4. Its margin: the paired reduction (%) of the recommended label against the
   strongest baseline, interval, seeds paired.
5. Its delay margin (:func:`delay_margin`): in the sweep, the largest added
   one-way delay up to which it held every level (flown, none lost, crashed,
   cut, tracking lost or harmful and uncut), in ms and in control periods of
   the backend's ATTITUDE rate, with the sample -> applied delay p50 measured
   there (control periods); none when the sweep flew the label with other
   parameters (another tuned file's entry of that name).
6. Its learning share: the paired reduction against its own feedback-only
   ablation (report.ablation_rows; a baseline has no learned term: none).
7. Its CPU cost (:func:`cpu_cost`): update() p50 x the control rate, plus,
   for a controller that trains, one training cycle per ``memory`` samples,
   in % of one core.

Pure functions (:func:`recommend`, :func:`delay_margin`, :func:`cpu_cost`,
:func:`section`) plus the command; nothing here flies.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from dnacd.tools.eval import report

# A label the delay sweep shows holding less than this much added one-way delay
# [control periods] is not recommended, nor the strongest baseline: one tick of
# extra delay is what a real link adds (DESIGN.md, "Timing").
MIN_DELAY_PERIODS = 1.0

# RESULTS_DIR:TAG: the directory's labels become LABEL:TAG, so two tunings of one
# label (two tuned files, two evaluations) are two candidates in one group.
TAG_SEP = ":"

BEGIN = "<!-- BEGIN what to fly -->"
END = "<!-- END what to fly -->"


def control_rate_hz(backend: str) -> float:
    """The ATTITUDE rate the evaluation's daemon runs its law at [Hz] on ``backend``
    (runner's rosflight streams; else the [streams] default)."""
    from dnacd.config import StreamsParams
    from dnacd.tools.eval import runner

    if backend == "rosflight":
        return float(runner.ROSFLIGHT_STREAMS["attitude_hz"])
    return float(StreamsParams().attitude_hz)


def airframe_of(r: dict) -> str:
    """The airframe a record flew when its directory was not named: ``vehicle``, else its file's hash."""
    return r.get("vehicle") or f"vehicle {str(r.get('vehicle_sha256') or '?')[:8]}"


def clean(rs: list[dict], n_lost: int) -> bool:
    """No cut, no lost flight, no crash-limit crossing in any of a label's runs."""
    return not n_lost and not any(r.get("cuts") and sum(r["cuts"].values()) for r in rs) \
        and not any(r.get("would_have_crashed") for r in rs)


def _l2(by, lab):
    return report.by_seed(by[lab], "attitude_l2_deg")


def recommend(by: dict[str, list[dict]], lost: list[dict] = (), no_margin: dict[str, str] | None = None) -> dict:
    """Steps 1-4 and 6 of the module docstring for one group ({label: records};
    ``lost``: that group's lost runs; ``no_margin``: {label: why} of the labels
    the delay sweep shows holding less than MIN_DELAY_PERIODS, left out like an
    unclean label). Returns {"recommended", "learned": bool,
    "strongest_baseline", "l2": (m, lo, hi), "margin": (r, lo, hi, n) or None,
    "beats_baseline": bool, "best_learned", "best_learned_margin", "excluded",
    "no_margin": {label: why}, "learning_share": (ablation label, (r, lo, hi, n)) or None}."""
    no_margin = {lab: why for lab, why in (no_margin or {}).items() if lab in by}
    n_lost = {lab: sum(1 for x in lost if x["controller"] == lab) for lab in by}
    ok = {lab: rs for lab, rs in by.items() if clean(rs, n_lost[lab]) and lab not in no_margin}
    excluded = [lab for lab in by if lab not in ok and lab not in no_margin]
    sb = report.strongest_baseline(ok)
    learned = sorted((lab for lab in ok if not report.is_baseline(ok[lab][0])),
                     key=lambda lab: float(np.mean([r["attitude_l2_deg"] for r in ok[lab]])))
    margins = {lab: report.paired_reduction(_l2(ok, sb), _l2(ok, lab)) for lab in learned} if sb else {}
    beating = [lab for lab in learned if sb and math.isfinite(margins[lab][1]) and margins[lab][1] > 0]
    best_learned = learned[0] if learned else None
    if beating:
        rec = beating[0]
    elif sb is not None:
        rec = sb
    else:
        rec = best_learned  # no clean baseline: the lowest clean label, said so
    out = {"recommended": rec, "learned": bool(rec and not report.is_baseline(ok[rec][0])),
           "strongest_baseline": sb, "l2": report.stats(ok[rec], "attitude_l2_deg") if rec else None,
           "margin": margins.get(rec), "beats_baseline": bool(beating), "best_learned": best_learned,
           "best_learned_margin": margins.get(best_learned), "excluded": excluded, "no_margin": no_margin,
           "learning_share": None}
    if rec is not None and out["learned"]:
        rows = {lab: (a, red) for lab, a, red in report.ablation_rows(by, "feedback")}
        out["learning_share"] = rows.get(rec)
    return out


def delay_margin(doc: dict, label: str, rate_hz: float) -> dict | None:
    """Step 5 for ``label`` in a delay.json document (beyond.delay); None if the
    sweep did not fly it. {"held_ms": largest added one-way delay [ms] held from
    +0 up (None: not even +0), "held_periods": that in control periods at
    rate_hz, "all_held": every level held (the margin is at least the largest),
    "largest_ms": the largest level flown, "sample_to_applied_periods_p50": the
    measured p50 at the held level [control periods]}."""
    row = next((r for r in doc.get("rows", []) if r.get("controller") == label), None)
    if row is None:
        return None
    per = {float(k): v for k, v in row.get("levels", {}).items()}
    held, at = None, None
    for lv in sorted(float(x) for x in doc.get("levels_ms", per)):
        h = per.get(lv)
        if h is None or not h.get("flights") or h.get("lost") or h.get("would_have_crashed") or h.get("cut") \
                or h.get("tracking_lost") or h.get("harm_uncut"):
            break
        held, at = lv, h
    levels = sorted(per)
    return {"held_ms": held, "held_periods": None if held is None else held * rate_hz / 1000.0,
            "all_held": held is not None and held == (levels[-1] if levels else None),
            "largest_ms": levels[-1] if levels else None,
            "sample_to_applied_periods_p50": None if at is None else at.get("delay_periods_p50")}


def cpu_cost(step: dict, name: str, params: dict | None, rate_hz: float) -> dict | None:
    """Step 7: {"step_p50_us", "train_ms" (None: no training), "core_pct"} of
    controller ``name`` with table ``params``, from a controller_step --json
    document; None if it has no figure for the controller."""
    from dnacd.control import controller_params
    from dnacd.tools.bench.controller_step import TRAINED

    from dnacd.core.params import ConfigError

    c = (step.get("controllers") or {}).get(name)
    if c is None:
        return None
    try:
        p = controller_params(name, params or {})
    except ConfigError:
        return None
    trains = getattr(p, "train_inner", True) and getattr(p, "adapt_outer", True)
    kind = TRAINED.get(name) if trains else None
    t = (step.get("training_ms") or {}).get(kind, {}).get(getattr(p, "train_backend", "numpy")) if kind else None
    pct = c["p50_us"] * 1e-6 * rate_hz * 100.0
    if t is not None:
        pct += t * 1e-3 * rate_hz / p.memory * 100.0
    return {"step_p50_us": c["p50_us"], "train_ms": t, "core_pct": pct}


def what_to_fly(results: list[tuple[str | None, list[dict], list[dict]]], delays: list[tuple[str | None, list[dict], dict]] = (),
                step: dict | None = None) -> list[dict]:
    """One row per (airframe, group) flown under the default link: results are
    (airframe or None, records, lost runs) per directory; delays (airframe or
    None, the sweep's records, its delay.json); step: controller_step's JSON."""
    rows = []
    seen: dict = {}
    for af, recs, lost in results:
        for r in recs:
            a = af or airframe_of(r)
            seen.setdefault((a, report.group_key(r)), ([], []))[0].append(r)
        for x in lost:
            a = af or airframe_of(x)
            seen.setdefault((a, report.group_key(x)), ([], []))[1].append(x)
    sweeps: dict = {}
    for af, recs, doc in delays:
        for r in recs[:1]:
            sweeps.setdefault((af or airframe_of(r), r["scenario"], doc.get("backend") or "python"), []).append(
                (doc, recs))
    for (a, key), (recs, lost) in seen.items():
        if " [link " in key or not recs:
            continue  # the default link only
        by = report.group(recs)[key]
        any_r = next(iter(by.values()))[0]
        backend = any_r.get("backend") or "python"
        rate = control_rate_hz(backend)
        docs = sweeps.get((a, any_r["scenario"], backend), [])
        margins = {lb: _sweep_margin(by[lb], lb, docs, rate) for lb in by}
        no_margin = {}
        for lb, (dm, _) in margins.items():
            if dm is not None and (dm["held_ms"] is None or dm["held_periods"] < MIN_DELAY_PERIODS):
                no_margin[lb] = "did not hold +0 ms" if dm["held_ms"] is None else f"held +{dm['held_ms']:g} ms"
        rec = recommend(by, lost, no_margin)
        lab = rec["recommended"]
        dm, other = margins[lab] if lab else (None, False)
        rec.update(airframe=a, group=key, scenario=any_r["scenario"], backend=backend, rate_hz=rate,
                   seeds=min(len(rs) for rs in by.values()),
                   delay=dm, delay_swept=bool(docs), delay_other_tuning=other,
                   cpu=cpu_cost(step, report.controller_name(by[lab][0]), by[lab][0].get("params"), rate)
                   if step is not None and lab else None)
        rows.append(rec)
    rows.sort(key=lambda r: (r["airframe"], r["scenario"], r["backend"]))
    return rows


def _sweep_margin(results: list[dict], label: str, docs: list[tuple[dict, list[dict]]],
                  rate_hz: float) -> tuple[dict | None, bool]:
    """(:func:`delay_margin` of ``label`` from the first sweep that flew it with the
    parameters of its ``results`` records, or None; whether a sweep flew that name
    with other parameters only). A tagged label (``dnac2+pid_ff:s1``) is looked up
    by its name without the tag. A sweep without records of the label (its
    delay.json alone) is taken as it is."""
    name = label.split(TAG_SEP)[0]
    other = False
    for doc, srecs in docs:
        swept = [r for r in srecs if _swept_label(r) == name]
        if _other_tuning(results, swept):
            other = True
            continue
        dm = delay_margin(doc, name, rate_hz)
        if dm is not None:
            return dm, False
    return None, other


def _swept_label(r: dict) -> str:
    """A sweep record's label without its ``@delay<ms>`` level."""
    return str(r.get("controller", "")).split("@delay")[0]


def _flown(r: dict) -> str:
    """What a record's label flew: its controller parameters and scenario overrides."""
    return json.dumps([r.get("params"), r.get("scenario_overrides"), r.get("pid_scale")], sort_keys=True)


def _other_tuning(results: list[dict], swept: list[dict]) -> bool:
    """The sweep flew the label with other parameters than the results did (another
    tuned file's entry): its delay margin is not this label's. Why: labels are
    names, and two tunings of one label share the name."""
    return bool(swept) and {_flown(r) for r in swept} != {_flown(r) for r in results}


def _red(m) -> str:
    return "-" if m is None else f"{report.fmt_ci(m[0], m[1], m[2], 1)} % ({m[3]} seeds)"


def section(rows: list[dict], command: str | None = None) -> str:
    """The "What to fly" markdown section for :func:`what_to_fly`'s rows."""
    lines = [BEGIN, "", "### What to fly", ""]
    if command:
        lines += ["Generated by:", "", "    " + command, ""]
    lines += ["Per airframe, scenario and autopilot backend under sim_link's default link: the recommended "
              "controller is the clean label (no cut, loss or crash in any seed, and, where the delay sweep flew it, "
              f"at least {MIN_DELAY_PERIODS:g} control period of added one-way delay held) with the lowest mean "
              "attitude L2 among the learned ones that beat the strongest baseline with a 95 % paired interval "
              "above zero; when none does, the strongest baseline (the clean label without a learned term with "
              "the lowest mean L2: the autopilot alone, mrac, indi, l1 and the feedback-only ablations). Margin: its paired reduction "
              "of attitude L2 against the strongest baseline. Delay margin: the largest added one-way delay it "
              "held at every level of the delay sweep from +0 up, in control periods of the ATTITUDE rate. "
              "Learning share: its reduction against its own feedback-only ablation. CPU: update() p50 times the "
              "rate plus one training cycle per replay buffer, % of one core (dnacd bench step).", "",
              "| airframe | scenario | backend | fly | attitude L2 (deg) | margin over the strongest baseline | "
              "delay margin | learning share | CPU |", "|---|---|---|---|---|---|---|---|---|"]
    notes = []
    for r in rows:
        lab = r["recommended"]
        if lab is None:
            lines.append(f"| {r['airframe']} | {r['scenario']} | {r['backend']} | none clean | - | - | - | - | - |")
            continue
        sb = r["strongest_baseline"]
        if r["learned"] and sb:
            margin = f"{_red(r['margin'])} vs `{sb}`"
        elif sb:
            margin = "- (it is the strongest baseline)"
        else:
            margin = "- (no clean baseline)"
        d = r["delay"]
        if d is None and r.get("delay_other_tuning"):
            delay = "the sweep flew another tuning of it"
        elif d is None:
            delay = "not in the sweep" if r["delay_swept"] else "no sweep given"
        elif d["held_ms"] is None:
            delay = "did not hold +0 ms"
        else:
            delay = (f"{'>= ' if d['all_held'] else ''}{d['held_periods']:.2g} periods (+{d['held_ms']:g} ms"
                     + (f"; p50 sample -> applied {d['sample_to_applied_periods_p50']:.2f} periods"
                        if d["sample_to_applied_periods_p50"] is not None else "") + ")")
        if not r["learned"]:
            share = "- (no learned term)"
        elif r["learning_share"] is None:
            share = "feedback-only ablation not flown"
        else:
            share = f"{_red(r['learning_share'][1])} vs `{r['learning_share'][0]}`"
        c = r["cpu"]
        cpu = "-" if c is None else (f"{c['core_pct']:.2g} % ({c['step_p50_us']:.3g} us/step"
                                     + (f", {c['train_ms']:.3g} ms/cycle" if c["train_ms"] is not None else "") + ")")
        lines.append(f"| {r['airframe']} | {r['scenario']} | {r['backend']} | `{lab}` | {report.fmt_ci(*r['l2'])} | "
                     f"{margin} | {delay} | {share} | {cpu} |")
        where = f"{r['airframe']}, {r['scenario']}, {r['backend']}"
        if not r["beats_baseline"] and sb:
            bl = r["best_learned"]
            notes.append(f"- {where}: no learned controller beats the strongest baseline `{sb}` with an interval "
                         "excluding zero" + (f" (best learned: `{bl}`, {_red(r['best_learned_margin'])})" if bl else
                                             " (none flown cleanly)") + f": fly `{sb}`.")
        if not sb:
            notes.append(f"- {where}: no baseline was flown without a cut, loss or crash.")
        if r["excluded"]:
            notes.append(f"- {where}: excluded (cut, lost or crashed in some seed): "
                         + ", ".join(f"`{x}`" for x in r["excluded"]) + ".")
        if r.get("no_margin"):
            notes.append(f"- {where}: excluded for no delay margin (held less than {MIN_DELAY_PERIODS:g} control "
                         "period of added one-way delay in the sweep): "
                         + ", ".join(f"`{x}` ({why})" for x, why in r["no_margin"].items()) + ".")
        if r["seeds"] < report.MIN_SEEDS:
            notes.append(f"- {where}: {r['seeds']} seeds for some label (a campaign flies {report.MIN_SEEDS}).")
    lines += [""] + (notes + [""] if notes else []) + [END]
    return "\n".join(lines) + "\n"


def splice(doc: str, sec: str) -> str:
    """``doc`` with the text between BEGIN and END (inclusive) replaced by ``sec``;
    ValueError when the markers are missing."""
    i, j = doc.find(BEGIN), doc.find(END)
    if i < 0 or j < i:
        raise ValueError(f"no {BEGIN} ... {END} markers")
    return doc[:i] + sec.rstrip("\n") + doc[j + len(END):]


def _tagged(path: str) -> tuple[str, str | None]:
    """``DIR:TAG`` -> (DIR, TAG); a path that exists as given, or has no tag, -> (path, None)."""
    d, sep, tag = path.rpartition(TAG_SEP)
    return (d, tag) if sep and tag and not Path(path).exists() and "/" not in tag else (path, None)


def tag_labels(recs: list[dict], tag: str | None) -> list[dict]:
    """Copies of ``recs`` with ``controller`` (the label) as LABEL:TAG; ``recs`` when no tag."""
    return recs if not tag else [dict(r, controller=f"{r['controller']}{TAG_SEP}{tag}") for r in recs]


def _named(text: str) -> tuple[str | None, str]:
    name, sep, path = text.partition("=")
    return (name, path) if sep and not Path(text).exists() else (None, text)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m dnacd.tools.eval.whattofly", description=__doc__.splitlines()[0])
    ap.add_argument("results", nargs="+", metavar="[AIRFRAME=]RESULTS_DIR[:TAG]",
                    help="dnacd eval --out directories (:TAG: its labels as LABEL:TAG, e.g. another tuning)")
    ap.add_argument("--delay", action="append", default=[], metavar="[AIRFRAME=]SWEEP_DIR",
                    help="a dnacd eval --experiment delay --out directory (repeatable)")
    ap.add_argument("--cpu", metavar="STEP.json", help="python -m dnacd.tools.bench.controller_step --json output")
    ap.add_argument("--out", metavar="FILE", help="write the section here (default: print it)")
    ap.add_argument("--into", action="append", default=[], metavar="DOC.md",
                    help=f"replace the section between the {BEGIN} / {END} markers of this file (repeatable)")
    args = ap.parse_args(argv)
    results = []
    for t in args.results:
        af, d = _named(t)
        d, tag = _tagged(d)
        if not Path(d).is_dir():
            print(f"whattofly: {d}: not a directory", file=sys.stderr)
            return 2
        results.append((af, tag_labels(report.collect(d), tag), tag_labels(report.collect_lost(d), tag)))
    delays = []
    for t in args.delay:
        af, d = _named(t)
        try:
            delays.append((af, report.collect(d), json.loads((Path(d) / "delay.json").read_text())))
        except (OSError, ValueError) as e:
            print(f"whattofly: --delay {d}: {e}", file=sys.stderr)
            return 2
    step = None
    if args.cpu:
        try:
            step = json.loads(Path(args.cpu).read_text())
        except (OSError, ValueError) as e:
            print(f"whattofly: --cpu {args.cpu}: {e}", file=sys.stderr)
            return 2
    rows = what_to_fly(results, delays, step)
    if not rows:
        print("whattofly: no finished run under the default link in the given directories", file=sys.stderr)
        return 1
    cmd = "python -m dnacd.tools.eval.whattofly " + " ".join(argv if argv is not None else sys.argv[1:])
    sec = section(rows, cmd)
    if args.out:
        Path(args.out).write_text(sec)
    for doc in args.into:
        p = Path(doc)
        try:
            p.write_text(splice(p.read_text(), sec))
        except (OSError, ValueError) as e:
            print(f"whattofly: --into {doc}: {e}", file=sys.stderr)
            return 2
    if not args.out and not args.into:
        print(sec, end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
