"""Tuning spread: the same labels tuned twice (two TPE sampler seeds), side by side.

Run: python -m dnacd.tools.tune.spread A/tuned.json B/tuned.json [--eval A_OUT B_OUT] [--json FILE]
     [--best OUT.json]

Contract (:func:`spread`, pure): from two tuned files (:func:`dnacd.tools.tune.tunedfile.load`)
and optionally the run records of an evaluation of each (``dnacd eval --tuned A
--out A_OUT``, same for B: :func:`dnacd.tools.eval.report.collect`), one row per
label tuned in both files:

- ``best_l2_deg``: each file's best objective (mean attitude L2 over the tuning
  seeds, deg), their difference B - A and its size relative to the lower one (%);
- ``sampler_seed``: each run's TPE seed (from its command; 0 when not given);
- ``setup_differs``: the entry fields other than the sampler seed that must be
  equal for the difference to be the sampler's spread (scenario, backend,
  base, tuning seeds, duration, link model, trials), listed when they are not;
- ``params``: each searched parameter's two values;
- with both evaluations: per group (scenario, backend, link) that flew the
  label in both, each evaluation's mean attitude L2 with its 95 % bootstrap
  interval, and the paired reduction B against A over the seeds both flew
  (:func:`dnacd.tools.eval.report.paired_reduction`: positive = B lower).

Labels in one file only are listed as such. No optuna, no flights.

:func:`best_of` (``--best``): one tuned file with, per label, the entry of the
run whose best objective is lower, i.e. each label at its best of two tunings,
chosen on the tuning seeds only (the evaluation's seeds stay unseen).
"""

from __future__ import annotations

import argparse
import json
import re
import sys

from dnacd.tools.tune import tunedfile

# Entry fields that define a tuning run apart from its sampler seed.
SETUP_KEYS = ("controller", "base", "backend", "scenario_name", "seeds", "duration_s", "link_model", "trials")


def sampler_seed(entry: dict) -> int:
    """The TPE seed an entry was tuned with: ``--sampler-seed S`` in its command, else 0 (the default)."""
    m = re.search(r"--sampler-seed[ =](-?\d+)", entry.get("command") or "")
    return int(m.group(1)) if m else 0


def _eval_l2(recs: list[dict] | None, label: str) -> dict:
    """{group key: {seed: attitude L2 [deg]}} of ``label`` in an evaluation's records."""
    from dnacd.tools.eval import report

    out: dict = {}
    for key, by in report.group(recs or []).items():
        if label in by:
            out[key] = report.by_seed(by[label], "attitude_l2_deg")
    return out


def spread(a: dict, b: dict, eval_a: list[dict] | None = None, eval_b: list[dict] | None = None) -> dict:
    """The rows described in the module docstring: {"rows": [...], "only_a": [...], "only_b": [...]}."""
    from dnacd.tools.eval import report

    la, lb = a.get("labels", {}), b.get("labels", {})
    rows = []
    for label in [lab for lab in la if lab in lb]:
        ea, eb = la[label], lb[label]
        ba, bb = ea.get("best_l2_deg"), eb.get("best_l2_deg")
        diff = bb - ba if ba is not None and bb is not None else None
        lo = min(ba, bb) if diff is not None else None
        row = {"label": label, "sampler_seed": [sampler_seed(ea), sampler_seed(eb)],
               "best_l2_deg": [ba, bb], "diff_deg": diff,
               "diff_pct": 100.0 * abs(diff) / lo if diff is not None and lo else None,
               "setup_differs": [k for k in SETUP_KEYS if ea.get(k) != eb.get(k)],
               "params": {k: [ea.get("params", {}).get(k), eb.get("params", {}).get(k)]
                          for k in sorted(set(ea.get("params", {})) | set(eb.get("params", {})))},
               "eval": []}
        if eval_a is not None and eval_b is not None:
            ga, gb = _eval_l2(eval_a, label), _eval_l2(eval_b, label)
            for key in [k for k in ga if k in gb]:
                red = report.paired_reduction(ga[key], gb[key])
                row["eval"].append({"group": key, "l2_a": report.mean_ci(list(ga[key].values())),
                                    "l2_b": report.mean_ci(list(gb[key].values())),
                                    "reduction_b_vs_a_pct": red[:3], "seeds_paired": red[3]})
        rows.append(row)
    return {"rows": rows, "only_a": [lab for lab in la if lab not in lb], "only_b": [lab for lab in lb if lab not in la]}


def best_of(a: dict, b: dict) -> dict:
    """A tuned-file document: per label in A or B, the entry with the lower
    ``best_l2_deg`` (ties and a missing objective: A's), marked ``best_of``
    {"a": objective, "b": objective, "chosen": "a"|"b", "sampler_seeds": [A's, B's]}.
    A label in one file only is taken as it is. Raises ValueError naming a
    label whose two entries differ in setup (:data:`SETUP_KEYS` but
    ``trials``): their objectives are then not comparable. Why on the tuning
    objective: choosing on an evaluation's seeds would fit the tables to them."""
    la, lb = a.get("labels", {}), b.get("labels", {})
    out = {}
    for label in list(la) + [lab for lab in lb if lab not in la]:
        ea, eb = la.get(label), lb.get(label)
        if ea is None or eb is None:
            out[label] = dict(ea or eb)
            continue
        differs = [k for k in SETUP_KEYS if k != "trials" and ea.get(k) != eb.get(k)]
        if differs:
            raise ValueError(f"--best: {label!r} was tuned with other settings in the two files "
                             f"(differ: {', '.join(differs)}); its objectives are not comparable")
        oa, ob = ea.get("best_l2_deg"), eb.get("best_l2_deg")
        pick_b = oa is None and ob is not None or (oa is not None and ob is not None and ob < oa)
        e = dict(eb if pick_b else ea)
        e["best_of"] = {"a": oa, "b": ob, "chosen": "b" if pick_b else "a",
                        "sampler_seeds": [sampler_seed(ea), sampler_seed(eb)]}
        out[label] = e
    return {"format": tunedfile.FORMAT, "labels": out}


def _g(v) -> str:
    return "-" if v is None else f"{v:.4g}"


def markdown(s: dict, name_a: str = "A", name_b: str = "B") -> str:
    """The spread as text: one table of the objectives, one of the evaluations (if any)."""
    from dnacd.tools.eval.report import fmt_ci

    lines = [f"Tuning spread, {name_a} against {name_b} (best objective: mean attitude L2 over the tuning seeds, deg):",
             "", "| label | sampler seeds | best A | best B | B - A (deg) | abs. diff (% of the lower) | setup differs |",
             "|---|---|---|---|---|---|---|"]
    for r in s["rows"]:
        lines.append(f"| {r['label']} | {r['sampler_seed'][0]}, {r['sampler_seed'][1]} | {_g(r['best_l2_deg'][0])} | "
                     f"{_g(r['best_l2_deg'][1])} | {_g(r['diff_deg'])} | {_g(r['diff_pct'])} | "
                     f"{', '.join(r['setup_differs']) or 'no'} |")
    lines.append("")
    for r in s["rows"]:
        if r["params"]:
            lines.append(f"`{r['label']}` parameters (A, B): "
                         + ", ".join(f"{k} {_g(v[0])}, {_g(v[1])}" for k, v in r["params"].items()))
    ev = [(r["label"], e) for r in s["rows"] for e in r["eval"]]
    if ev:
        lines += ["", "Evaluated (attitude L2, deg, mean [95 % bootstrap interval] over the evaluation seeds; "
                  "reduction of B against A paired by seed, positive = B lower):", "",
                  "| label | group | A | B | reduction B vs A (%) | seeds paired |", "|---|---|---|---|---|---|"]
        for lab, e in ev:
            lines.append(f"| {lab} | {e['group']} | {fmt_ci(*e['l2_a'])} | {fmt_ci(*e['l2_b'])} | "
                         f"{fmt_ci(*e['reduction_b_vs_a_pct'], nd=1)} | {e['seeds_paired']} |")
    for side, labs in (("A", s["only_a"]), ("B", s["only_b"])):
        if labs:
            lines += ["", f"Tuned in {side} only: " + ", ".join(f"`{x}`" for x in labs)]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m dnacd.tools.tune.spread", description=__doc__.splitlines()[0])
    ap.add_argument("a", metavar="A_TUNED", help="tuned.json of the first run")
    ap.add_argument("b", metavar="B_TUNED", help="tuned.json of the second run (another --sampler-seed)")
    ap.add_argument("--eval", nargs=2, metavar=("A_OUT", "B_OUT"),
                    help="the --out directories of dnacd eval --tuned A and --tuned B")
    ap.add_argument("--json", metavar="FILE", help="also write the rows as JSON")
    ap.add_argument("--best", metavar="OUT.json",
                    help="write a tuned file with each label at the better of its two tunings (by the tuning objective)")
    args = ap.parse_args(argv)
    from dnacd.tools.eval import report
    from dnacd.tools.eval.report import _no_nan

    try:
        a, b = tunedfile.load(args.a), tunedfile.load(args.b)
    except tunedfile.TunedFileError as e:
        print(f"spread: {e}", file=sys.stderr)
        return 2
    ev = (report.collect(args.eval[0]), report.collect(args.eval[1])) if args.eval else (None, None)
    s = spread(a, b, *ev)
    print(markdown(s, args.a, args.b), end="")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(_no_nan(s), f, indent=1)
    if args.best:
        try:
            doc = best_of(a, b)
        except ValueError as e:
            print(f"spread: {e}", file=sys.stderr)
            return 2
        with open(args.best, "w") as f:
            json.dump(_no_nan(doc), f, indent=1, sort_keys=True)
            f.write("\n")
        picks = ", ".join(f"{lab} {e['best_of']['chosen'].upper()}" for lab, e in doc["labels"].items()
                          if "best_of" in e)
        print(f"wrote {args.best}: {len(doc['labels'])} labels (best of two: {picks or 'none'})")
    return 0 if s["rows"] else 1


if __name__ == "__main__":
    sys.exit(main())
