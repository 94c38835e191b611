"""The ``dnacd tune`` subcommand (registered in dnacd/service/cli.py's EXTRA_COMMANDS).

    dnacd tune --scenario exp1_circle --controllers pid_i,dnac+pid_i,mrac+pid_i --trials N --out DIR
               [--seeds 100,101] [--duration S] [--autopilot python|rosflight] [--link-model SPEC] [--address ADDR]
               [--jobs J] [--storage URL] [--tuned FILE] [--max-widen R] [--sampler-seed S]

Every label gets the same budget (N COMPLETE trials per round) of Optuna TPE
on tuning seeds (>= 100, disjoint from eval's 0..N-1), each trial flown on Ray
(tuning seeds x scenario + one step test + one delay-margin flight at twice the
link's nominal delay) and judged by one robustness rule;
the bracket rule widens a bound the best value sits on. Writes DIR/tuned.json
(what ``dnacd eval --tuned`` reads by label) and DIR/tune.md. Re-running the
same command resumes (Optuna storage, default DIR/optuna.journal).

Exit codes: 0 every label has a feasible optimum, 1 some label has none, 2 bad arguments.
"""

from __future__ import annotations

import argparse
import os
import shlex
import sys
import zlib
from pathlib import Path

from dnacd.tools.tune import bracket, objective, spaces


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", required=True, metavar="NAME_OR_PATH", help="sim_link scenario tuned on")
    p.add_argument("--controllers", required=True, metavar="LIST",
                   help="comma-separated labels: pid_i, pid_ff, a controller (on the plain PID), <controller>+<base> "
                        "(e.g. dnac+pid_i), or LABEL=NAME; bases are tuned first; search spaces: "
                        f"{', '.join(spaces.SPACES)} (dnacd/tools/tune/spaces.py)")
    p.add_argument("--trials", type=int, required=True, metavar="N",
                   help="COMPLETE trials per label and round (the budget, the same for every label)")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory (storage, flights, tuned.json)")
    p.add_argument("--seeds", default=",".join(map(str, objective.DEFAULT_TUNING_SEEDS)), metavar="S,S",
                   help=f"tuning seeds, each >= {objective.FIRST_TUNING_SEED} (default %(default)s)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="sim seconds per tuning flight (default: the scenario's)")
    p.add_argument("--autopilot", default="python", choices=("python", "rosflight"),
                   help="the vehicle's autopilot (as dnacd eval)")
    p.add_argument("--link-model", default=None, metavar="SPEC",
                   help="sim_link's link model every tuning flight flies (as dnacd eval; default: sim_link's, "
                        "serial:921600,companion=dev,compute=recorded)")
    p.add_argument("--no-delay-margin", action="store_true",
                   help="leave out the delay-margin flight and its rule (for comparison: the rule's cost; "
                        "docs/eval.md, Tuning)")
    p.add_argument("--address", default=None, metavar="ADDR",
                   help="an existing Ray cluster (ray.init(address=...)); default: a local one")
    p.add_argument("--jobs", type=int, default=None, metavar="J",
                   help=f"CPUs of the local Ray cluster = flights at a time (default: cores = {os.cpu_count()})")
    p.add_argument("--storage", default=None, metavar="URL",
                   help="Optuna storage: an RDB URL (sqlite:///PATH, postgresql://...) or journal:PATH "
                        "(default: journal:DIR/optuna.journal)")
    p.add_argument("--tuned", default=None, metavar="FILE",
                   help="a tuned.json whose base entries (pid_i, pid_ff) give the base gains of <controller>+<base>")
    p.add_argument("--max-widen", type=int, default=bracket.MAX_WIDEN, metavar="R",
                   help="bracket rule: widening rounds at most, each another --trials (default %(default)s)")
    p.add_argument("--sampler-seed", type=int, default=0, metavar="S", help="TPE's seed (default 0)")
    p.add_argument("--keep-truth", action="store_true", help="keep every flight's truth.csv")
    p.add_argument("--quiet", action="store_true", help="no progress lines")


def _fail(msg: str) -> int:
    print(f"dnacd tune: {msg}", file=sys.stderr)
    return 2


def parse_seeds(text: str) -> list[int]:
    """``100,101`` -> [100, 101]; ValueError naming the bad item or a reserved seed."""
    try:
        seeds = [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise ValueError(f"--seeds {text!r}: expected comma-separated integers") from None
    objective.check_seeds(seeds)
    return seeds


def plan_labels(controllers: str) -> list[tuple[str, str, str, str]]:
    """[(label, name, controller, base)] with the bases flown alone first
    (so their tuned gains are there for the labels on them)."""
    from dnacd.tools.eval import runner
    from dnacd.tools.tune.spaces import TuneError, space_name

    out = []
    for it in (i.strip() for i in controllers.split(",")):
        if not it:
            continue
        label, sep, name = it.partition("=")
        name = name.strip() if sep else label.strip()
        try:
            ctrl, base = runner.parse_label(name)
        except runner.EvalError as e:
            raise TuneError(str(e)) from None
        space_name(ctrl, base)
        if any(o[0] == label.strip() for o in out):
            raise TuneError(f"--controllers: label {label.strip()!r} given twice")
        out.append((label.strip(), name, ctrl, base))
    if not out:
        raise TuneError("--controllers: no label given")
    return sorted(out, key=lambda x: x[2] != "none")


def _storage(arg: str | None, out: Path):
    from optuna.storages import JournalStorage
    from optuna.storages.journal import JournalFileBackend

    if arg is None or arg.startswith("journal:"):
        path = out / "optuna.journal" if arg is None else Path(arg[len("journal:"):])
        return JournalStorage(JournalFileBackend(str(path)))
    return arg  # an RDB URL: optuna opens it


def main(args: argparse.Namespace) -> int:
    from dnacd.extras import require

    require("tune", "dnacd tune")
    from dnacd.tools.eval import runner
    from dnacd.tools.tune import spaces, tunedfile

    if args.trials < 1:
        return _fail(f"--trials {args.trials}: must be >= 1")
    if args.jobs is not None and args.jobs < 1:
        return _fail(f"--jobs {args.jobs}: must be >= 1")
    if args.max_widen < 0:
        return _fail(f"--max-widen {args.max_widen}: must be >= 0")
    try:
        seeds = parse_seeds(args.seeds)
        if args.duration is not None and args.duration <= runner.DEFAULT_WARMUP_S:
            raise ValueError(f"--duration {args.duration:g}: leaves no metric window after the "
                             f"{runner.DEFAULT_WARMUP_S:g} s warm-up")
        labels = plan_labels(args.controllers)
        from sim_link.linkmodel import DEFAULT_SPEC

        link_model = runner.check_link_model(args.link_model) if args.link_model else DEFAULT_SPEC
        raw, _ = runner.scenario_table(args.scenario, {})
        tuned = tunedfile.load(args.tuned) if args.tuned else None
        base_variants = {lab: spaces.base_variant(name, args.autopilot, args.scenario, tuned)
                         for lab, name, _, _ in labels}
        for lab, name, _, _ in labels:
            base_variants[lab][0].label = lab
    except (ValueError, runner.EvalError) as e:  # TuneError, TunedFileError, EvalError are ValueErrors
        return _fail(str(e))

    import optuna

    from dnacd.tools.tune import ray_exec, study as st

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    storage = _storage(args.storage, out)
    cmd = "dnacd tune " + " ".join(shlex.quote(a) for a in sys.argv[2:]) if len(sys.argv) > 2 else None
    scen = raw.get("name", Path(args.scenario).stem)
    cpus = ray_exec.init(args.address, args.jobs)
    entries: dict[str, dict] = {}
    summary = []
    rc = 0
    try:
        for lab, name, ctrl, base in labels:
            basev, base_tuned = base_variants[lab]
            if base != "pid" and ctrl != "none" and base in entries:  # tuned in this same command
                basev, base_tuned = spaces.base_variant(name, args.autopilot, args.scenario,
                                                        {"labels": entries})
                basev.label = lab
            dims = spaces.space_for(ctrl, base, args.autopilot, raw)
            margin = None if args.no_delay_margin else objective.margin_fault(args.autopilot, link_model)
            flights = (len(seeds) + (1 if args.autopilot in objective.STEP_BACKENDS else 0)
                       + (1 if margin else 0))
            parallel = max(1, -(-cpus // flights))  # ceil: enough trials to keep every CPU busy
            config = {"scenario": scen, "backend": args.autopilot, "seeds": seeds, "duration_s": args.duration,
                      "link_model": link_model,
                      "controller": ctrl, "base": base, "base_scenario": basev.scenario,
                      "base_pid_scale": basev.pid_scale,
                      "dims": [[d.name, d.lo, d.hi, d.log] for d in dims],
                      "delay_margin": margin and [objective.MARGIN_DELAY_FACTOR, objective.MARGIN_ERROR_RATIO, margin],
                      "rule": [objective.OVERSHOOT_MAX, objective.SATURATION_MAX_PCT, objective.STEP_RAD,
                               objective.STEP_DURATION_S]}
            sname = f"{scen}@{args.autopilot}/{lab}"
            sampler = optuna.samplers.TPESampler(seed=args.sampler_seed + zlib.crc32(sname.encode()) % 100000)
            study = optuna.create_study(storage=storage, study_name=sname, direction="minimize",
                                        sampler=sampler, load_if_exists=True)
            have = study.user_attrs.get("config")
            if have is None:
                study.set_user_attr("config", config)
            elif have != _jsonish(config):
                diff = sorted(k for k in config if _jsonish(config)[k] != have.get(k))
                print(f"dnacd tune: study {sname!r} in this storage was made with other settings "
                      f"(differ: {', '.join(diff)}); use another --out or --storage", file=sys.stderr)
                return 2

            def make_specs(values, basev=basev, dims=dims):
                v = spaces.flight_variant(basev, dims, values, args.autopilot, raw)
                return objective.trial_specs(args.scenario, v, seeds, args.duration, args.autopilot,
                                             link_model=args.link_model, margin=not args.no_delay_margin)

            tdir = out / "trials" / f"{scen}@{args.autopilot}" / lab
            ex = ray_exec.RayExecutor(make_specs, lambda n, tdir=tdir: tdir / f"trial{n}", keep_truth=args.keep_truth)
            prog = None if args.quiet else st.Progress(lab)
            try:
                res = st.tune_label(study, dims, args.trials, ex, parallel=parallel, max_widen=args.max_widen,
                                    progress=prog)
            except st.CampaignError as e:
                print(f"dnacd tune: {lab}: {e}", file=sys.stderr)
                return 1
            summary.append((lab, ctrl, base, base_tuned, dims, res))
            if res.best_number is None:
                print(f"dnacd tune: {lab}: no feasible trial in {res.trials}", file=sys.stderr)
                rc = 1
                continue
            fv = spaces.flight_variant(basev, dims, res.best_params, args.autopilot, raw)
            e = {"controller": ctrl, "base": base, "backend": args.autopilot, "scenario_name": scen,
                 "link_model": link_model, "delay_margin": margin,
                 "seeds": seeds, "duration_s": args.duration, "params": res.best_params,
                 "controller_params": fv.params, "scenario": fv.scenario, "base_tuned": base_tuned,
                 "best_l2_deg": res.best_value, "best_trial": res.best_number, "trials": res.trials,
                 "feasible_trials": res.feasible, "bounds": res.bounds, "bracket": res.bracket,
                 "rounds": res.rounds, "widened": res.widened, "wall_s": round(res.wall_s, 1),
                 "step_test": args.autopilot in objective.STEP_BACKENDS, "study": sname, "command": cmd}
            if fv.pid_scale is not None:
                e["pid_scale"] = fv.pid_scale
            entries[lab] = e
            tunedfile.merge_write(out / "tuned.json", {lab: e})
    finally:
        ray_exec.shutdown()
    md = write_summary(out, summary, scen, args.autopilot, seeds, args.trials, cmd,
                       margin=None if args.no_delay_margin else objective.margin_fault(args.autopilot, link_model),
                       link_model=link_model)
    print(md.read_text())
    print(f"wrote {md}, {out / 'tuned.json'}")
    return rc


def _jsonish(d):
    """``d`` as it reads back from the storage (JSON: tuples become lists)."""
    import json

    return json.loads(json.dumps(d))


def write_summary(out: Path, summary: list, scenario: str, backend: str, seeds: list[int], n: int,
                  cmd: str | None, margin: str | None = None, link_model: str | None = None) -> Path:
    """DIR/tune.md: per label the best objective, its parameters, bracket
    status, trials and wall time."""
    lines = ["# dnacd tune", ""]
    if cmd:
        lines += ["Made by:", "", "    " + cmd, ""]
    cut = "a cut (the daemon watchdog or the firmware offset guard)" if backend == "rosflight" else "a watchdog cut"
    lines += [f"{scenario} on the {backend} autopilot, tuning seeds {', '.join(map(str, seeds))}, "
              f"{n} trials per label and round; objective: mean attitude L2 (deg) over the seeds; "
              f"infeasible: {cut}, > {objective.SATURATION_MAX_PCT:g} % of the time at the "
              f"authority limit, or > {100 * objective.OVERSHOOT_MAX:g} % overshoot from a "
              f"{objective.STEP_RAD:g} rad roll step (docs/eval.md, Tuning)"
              + ("." if backend in objective.STEP_BACKENDS else
                 f"; no step test on the {backend} backend (objective.STEP_BACKENDS).")
              + (f" Link model `{link_model}`." if link_model else "")
              + (f" Delay margin: seed {seeds[0]} flown again at {objective.MARGIN_DELAY_FACTOR:g}x the link's "
                 f"nominal sample -> applied delay (`--fault {margin}`); infeasible if it is cut, loses the "
                 f"vehicle, or its attitude L2 exceeds {objective.MARGIN_ERROR_RATIO:g}x its nominal one."
                 if margin else " No delay-margin flight."), "",
              "| label | best L2 (deg) | trials (feasible) | rounds | wall (s) | base gains |", "|---|---|---|---|---|---|"]
    for lab, ctrl, base, base_tuned, dims, r in summary:
        bg = "-" if ctrl == "none" or base == "pid" else ("tuned" if base_tuned else "defaults")
        best = f"{r.best_value:.3f} (#{r.best_number})" if r.best_number is not None else "no feasible trial"
        lines.append(f"| {lab} | {best} | {r.trials} ({r.feasible}) | {r.rounds} | {r.wall_s:.0f} | {bg} |")
    lines += [""]
    for lab, ctrl, base, base_tuned, dims, r in summary:
        lines += [f"## {lab}", "", "| parameter | unit | best | bounds | scale | bracket |", "|---|---|---|---|---|---|"]
        for d in dims:
            val = r.best_params.get(d.name)
            lo, hi = r.bounds[d.name]
            lines.append(f"| {d.name} | {d.unit} | {'-' if val is None else f'{val:.4g}'} | [{lo:.4g}, {hi:.4g}] | "
                         f"{'log' if d.log else 'linear'} | {r.bracket.get(d.name, '-')} |")
        for w in r.widened:
            lines.append(f"\nround {w['round']}: {w['dim']} widened from {w['from']} to {w['to']}")
        lines.append("")
    p = out / "tune.md"
    p.write_text("\n".join(lines))
    return p
