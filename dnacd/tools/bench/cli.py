"""The ``dnacd bench`` subcommand: latency, sweep, step (see the package docstring)."""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SWEEP_RATES = (200.0, 500.0, 1000.0, 2000.0)
REFERENCES = ("echo", "c_echo", "naive")

# The targets (docs/bench.md): limits the figures are reported against.
P99_VS_ECHO_MAX = 1.5        # dnacd p99 / echo p99 at 1000 Hz, training + logging on
TRAIN_P999_VS_OUTSIDE_MAX = 2.0
NAIVE_P99_VS_DNACD_MIN = 10.0  # at 200 Hz
CPU_200HZ_MAX_PERCENT = 10.0


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="bench_command", metavar="BENCH")
    sub.required = True

    q = sub.add_parser("latency", help="ATTITUDE -> offset latency of dnacd beside the references")
    q.add_argument("--rate", type=float, default=1000.0, metavar="HZ", help="tick rate (default 1000)")
    q.add_argument("--duration", type=float, default=10.0, metavar="S", help="measured window (default 10)")
    q.add_argument("--reference", default="echo", metavar="REF",
                   help="echo | c_echo | naive, comma-separated, or none (default echo)")
    q.add_argument("--telemetry", default="off", choices=("off", "save"),
                   help="daemon telemetry: off, or save to a temporary .rrd (default off)")
    q.add_argument("--controller", default="dnac", metavar="NAME", help="daemon controller (default dnac)")
    q.add_argument("--variant", action="append", default=[], metavar="NAME:KEY=VALUE[,KEY=VALUE]",
                   help="experiment (repeatable): measure dnacd once more with these config overrides "
                        "(section.key=value, TOML values) and/or switch_interval_us=US (the daemon launched "
                        "with sys.setswitchinterval) and/or event_loop=asyncio|uvloop|auto (DNACD_EVENT_LOOP for the "
                        "daemon) and/or framing=pure|native (DNACD_PURE_FRAMING for the daemon: its per-sample "
                        "messages framed by the Python loop or the C scanner); e.g. tel100:telemetry.rate_hz=100, "
                        "uv:event_loop=uvloop, py:framing=pure")
    q.add_argument("--record", metavar="FILE.json",
                   help="also write the daemon's step-time distribution (its latency quantiles, us) here: the "
                        "compute model sim_link's link model draws from (sim_link/linkmodel.py, "
                        "sim_link/linkdata/)")
    _common(q)
    q.set_defaults(bench_func=cmd_latency)

    q = sub.add_parser("sweep", help="every rate, telemetry off/save, with both references: one table")
    q.add_argument("--duration", type=float, default=5.0, metavar="S", help="window per run (default 5)")
    q.add_argument("--rates", default=",".join(f"{r:g}" for r in SWEEP_RATES), metavar="LIST",
                   help="comma-separated rates [Hz] (default %(default)s)")
    q.add_argument("--naive-rates", default="200", metavar="LIST",
                   help="rates at which the naive reference runs too (default 200; 'all' = every rate, 'none')")
    q.add_argument("--controller", default="dnac", metavar="NAME", help="daemon controller (default dnac)")
    _common(q)
    q.set_defaults(bench_func=cmd_sweep)

    q = sub.add_parser("hotpath", help="CPU per control tick of the daemon's receive path vs echo, offline, "
                                       "with a profile by module")
    q.add_argument("--ticks", type=int, default=10000, metavar="N", help="ticks fed (default 10000)")
    q.add_argument("--controller", default="dnac", metavar="NAME", help="controller (default dnac)")
    q.set_defaults(bench_func=cmd_hotpath)

    q = sub.add_parser("split", help="live CPU per answer of echo and dnacd, inside and around the receive "
                                     "callback (thread clocks; with --callgrind, instructions)")
    q.add_argument("--rate", type=float, default=400.0, metavar="HZ", help="tick rate (default 400)")
    q.add_argument("--duration", type=float, default=10.0, metavar="S", help="measured window (default 10)")
    q.add_argument("--controllers", default="none,dnac", metavar="LIST",
                   help="daemon controllers, comma-separated (default none,dnac)")
    q.add_argument("--rounds", type=int, default=2, metavar="N",
                   help="rounds, each echo then every controller (default 2)")
    q.add_argument("--segments", action="store_true",
                   help="also split the daemon's callback: decode, core per sample type, send, end_step")
    q.add_argument("--framings", default="native", metavar="LIST",
                   help="the daemon's hot-path framing, comma-separated: native (the run-time choice) and/or pure "
                        "(DNACD_PURE_FRAMING=1, the Python loop); each controller once per framing (default native)")
    q.add_argument("--callgrind", metavar="HZ,HZ", default=None,
                   help="instead: each companion under callgrind at these two rates, instructions per answer "
                        "and per second (minutes per run)")
    q.add_argument("--json", metavar="FILE", help="also write the figures as JSON here")
    q.add_argument("--keep", metavar="DIR", help="keep the run directories here")
    q.set_defaults(bench_func=cmd_split)

    q = sub.add_parser("step", help="each controller's step time alone (dnacd.tools.bench.controller_step)")
    q.add_argument("--steps", type=int, default=20000, metavar="N", help="steps per controller (default 20000)")
    q.add_argument("--json", metavar="FILE", default=None,
                   help="also write the figures as JSON (python -m dnacd.tools.eval.whattofly --cpu FILE)")
    q.set_defaults(bench_func=cmd_step)


def _common(q: argparse.ArgumentParser) -> None:
    q.add_argument("--json", metavar="FILE", help="also write the figures as JSON here")
    q.add_argument("--warmup", type=float, default=1.0, metavar="S",
                   help="seconds of steady answers before the window (default 1)")
    q.add_argument("--keep", metavar="DIR", help="keep the run directories (configs, logs, arrays) here")
    q.add_argument("--sched", default="other", choices=("other", "fifo", "fifo-main"),
                   help="fifo: vehicle and companions under chrt -f 20, like the realtime drop-in; fifo-main: "
                        "the same but the companion's child processes (trainer worker) back to SCHED_OTHER "
                        "(default other)")
    q.add_argument("--quiet", action="store_true", help="no progress lines on stderr")


def main(args: argparse.Namespace) -> int:
    try:
        return int(args.bench_func(args))
    except ValueError as e:
        print(f"dnacd bench: {e}", file=sys.stderr)
        return 2


# -- helpers ----------------------------------------------------------------------------------

def _progress(args):
    if getattr(args, "quiet", False):
        return None
    return lambda s: print(s, file=sys.stderr, flush=True)


def _rates(text: str, what: str) -> list[float]:
    try:
        rates = [float(r) for r in text.split(",") if r.strip()]
    except ValueError:
        raise ValueError(f"{what} {text!r}: expected comma-separated numbers [Hz]") from None
    for r in rates:
        if not (1.0 <= r <= 20000.0):
            raise ValueError(f"{what}: rate {r:g} Hz out of range [1, 20000]")
    if not rates:
        raise ValueError(f"{what} {text!r}: no rate given")
    return rates


def _refs(text: str) -> list[str]:
    if text in ("none", ""):
        return []
    refs = [r.strip() for r in text.split(",") if r.strip()]
    for r in refs:
        if r not in REFERENCES:
            raise ValueError(f"--reference {text!r}: {r!r} is not one of echo, c_echo, naive, none")
    return refs


def parse_variant(text: str) -> tuple[str, dict, float | None, str | None, dict]:
    """'NAME:section.key=value,...' -> (NAME, {section: {key: value}}, switch_interval_us, event_loop,
    env): env holds the daemon's extra environment (``framing=pure``: DNACD_PURE_FRAMING=1).

    Config keys are parsed and checked by the config schema
    (dnacd.config.parse_override); ``controller.<name>.<key>`` lands as
    ``{"controller": {"<name>.<key>": value}}``, a dotted TOML key.
    """
    import tomllib

    from dnacd.config import ConfigError, parse_override

    name, sep, rest = text.partition(":")
    if not sep or not name.strip() or not rest.strip():
        raise ValueError(f"--variant {text!r}: expected NAME:KEY=VALUE[,KEY=VALUE]")
    overrides: dict = {}
    switch = None
    event_loop = None
    env: dict = {}
    for item in rest.split(","):
        key, eq, value = item.partition("=")
        key = key.strip()
        if not eq or not key:
            raise ValueError(f"--variant {text!r}: {item!r} is not KEY=VALUE")
        if key == "switch_interval_us":
            try:
                v = tomllib.loads(f"v = {value.strip()}")["v"]
            except tomllib.TOMLDecodeError:
                v = value.strip()
            if isinstance(v, bool) or not isinstance(v, (int, float)) or v <= 0:
                raise ValueError(f"--variant {text!r}: switch_interval_us={value!r} must be a number > 0")
            switch = float(v)
            continue
        if key == "event_loop":
            from dnacd.service.eventloop import CHOICES
            v = value.strip().strip('"')
            if v not in CHOICES:
                raise ValueError(f"--variant {text!r}: event_loop={value!r} must be one of {', '.join(CHOICES)}")
            event_loop = v
            continue
        if key == "framing":
            from dnacd.link.native import FRAMINGS, framing_env
            v = value.strip().strip('"')
            if v not in FRAMINGS:
                raise ValueError(f"--variant {text!r}: framing={value!r} must be one of {', '.join(FRAMINGS)}")
            env.update(framing_env(v))
            continue
        try:
            dotted, v = parse_override(item)
        except ConfigError as e:
            raise ValueError(f"--variant {text!r}: {e}") from None
        sec, _, k = dotted.partition(".")
        overrides.setdefault(sec, {})[k] = v
    return name.strip(), overrides, switch, event_loop, env


def _check_args(args) -> None:
    if not (args.duration > 0):
        raise ValueError(f"--duration {args.duration}: must be > 0 s")
    if args.warmup < 0:
        raise ValueError(f"--warmup {args.warmup}: must be >= 0 s")
    from dnacd.control import CONTROLLER_NAMES

    if args.controller not in CONTROLLER_NAMES:
        raise ValueError(f"--controller {args.controller!r}: must be one of {', '.join(CONTROLLER_NAMES)}")
    from dnacd.extras import require

    # latency and sweep read CPU and RSS with psutil, a ground package (before any run starts).
    require("ground", f"dnacd bench {args.bench_command} (CPU and RSS readings)", ("psutil",))


class _Workdir:
    def __init__(self, keep: str | None) -> None:
        self.keep = keep
        self._tmp = None

    def __enter__(self) -> Path:
        if self.keep:
            Path(self.keep).mkdir(parents=True, exist_ok=True)
            return Path(self.keep)
        # Short path: the control socket lives here (AF_UNIX paths are <= 107 bytes).
        self._tmp = tempfile.TemporaryDirectory(prefix="dnacd-bench-")
        return Path(self._tmp.name)

    def __exit__(self, *exc) -> None:
        if self._tmp is not None:
            self._tmp.cleanup()


def _machine() -> dict:
    try:
        load = [round(v, 2) for v in os.getloadavg()]
    except OSError:
        load = None
    return {"cpus": os.cpu_count(), "loadavg_1_5_15": load, "python": sys.version.split()[0],
            "unix_time": round(time.time(), 1)}


def _label(r: dict) -> str:
    s = r["target"]
    if r["target"] == "dnacd":
        s = f"dnacd/{r['controller']}/tel={r['telemetry']}"
        if r.get("variant"):
            s += f"/{r['variant']}"
    sched = r.get("sched") or "other"
    return s + ("" if sched == "other" else "/" + sched)


def _fmt(v, width: int, prec: int = 1) -> str:
    if v is None:
        return f"{'-':>{width}}"
    if isinstance(v, float):
        return f"{v:>{width}.{prec}f}"
    return f"{v:>{width}}"


HEADER = (f"{'run':<34} {'rate_hz':>7} {'sent':>6} {'answered':>8} {'p50_us':>8} {'p99_us':>8} "
          f"{'p999_us':>8} {'max_us':>9} {'cpu_%':>6} {'cpu_us/ans':>10} {'rss_mb':>7} {'trn_p999':>8} {'out_p999':>8}")


def _row(r: dict) -> str:
    trn = r.get("training", {}).get("p999_us")
    out = r.get("outside", {}).get("p999_us")
    return (f"{_label(r):<34} {r['rate_hz']:>7g} {r['sent']:>6} {r['answered']:>8} {_fmt(r['p50_us'], 8)} "
            f"{_fmt(r['p99_us'], 8)} {_fmt(r['p999_us'], 8)} {_fmt(r['max_us'], 9)} {_fmt(r['cpu_percent'], 6)} "
            f"{_fmt(r.get('cpu_us_per_answer'), 10)} "
            f"{_fmt(r['rss_mb'], 7)} {_fmt(trn, 8)} {_fmt(out, 8)}")


def checks(runs: list[dict]) -> list[dict]:
    """The issue's targets evaluated on the runs at hand (those that apply).

    Each: {"target": text, "value": measured, "limit": limit, "met": bool}.
    """
    from dnacd.tools.bench.stats import ratio

    out = []

    def find(target, rate, telemetry=None):
        for r in runs:
            if r["target"] == target and r["rate_hz"] == rate and (telemetry is None or r["telemetry"] == telemetry):
                return r
        return None

    for d in runs:
        if d["target"] != "dnacd":
            continue
        rate, tel = d["rate_hz"], _label(d)[len("dnacd/"):]
        echo = find("echo", rate)
        if rate == 1000.0:
            out.append({"target": f"1000 Hz {tel}: every ATTITUDE answered", "value": d["answered"],
                        "limit": d["sent"], "met": d["answered"] == d["sent"]})
        if echo is not None and rate == 1000.0:
            v = ratio(d["p99_us"], echo["p99_us"])
            out.append({"target": f"1000 Hz {tel}: p99 / echo p99 <= {P99_VS_ECHO_MAX}", "value": v,
                        "limit": P99_VS_ECHO_MAX, "met": v is not None and v <= P99_VS_ECHO_MAX})
        trn, outs = d.get("training", {}), d.get("outside", {})
        if trn.get("answered") and outs.get("answered"):
            v = ratio(trn["p999_us"], outs["p999_us"])
            out.append({"target": f"{rate:g} Hz {tel}: p99.9 training / outside <= {TRAIN_P999_VS_OUTSIDE_MAX}"
                                  f" ({trn['answered']} training steps)",
                        "value": v, "limit": TRAIN_P999_VS_OUTSIDE_MAX,
                        "met": v is not None and v <= TRAIN_P999_VS_OUTSIDE_MAX})
        naive = find("naive", rate)
        if naive is not None and rate == 200.0:
            v = ratio(naive["p99_us"], d["p99_us"])
            out.append({"target": f"200 Hz {tel}: naive p99 / dnacd p99 >= {NAIVE_P99_VS_DNACD_MIN}", "value": v,
                        "limit": NAIVE_P99_VS_DNACD_MIN, "met": v is not None and v >= NAIVE_P99_VS_DNACD_MIN})
        if rate == 2000.0:
            cuts = sum((d.get("daemon", {}).get("watchdog_cuts") or {}).values())
            ok = (d["answered"] == d["sent"] and d["achieved_rate_hz"] >= 0.99 * rate and cuts == 0)
            out.append({"target": f"2000 Hz {tel}: sustained (all answered, vehicle >= 99% of rate, no cut)",
                        "value": f"{d['answered']}/{d['sent']} at {d['achieved_rate_hz']:g} Hz, {cuts} cuts",
                        "limit": None, "met": ok})
        if rate == 200.0:
            out.append({"target": f"200 Hz {tel}: CPU <= {CPU_200HZ_MAX_PERCENT}% of one core",
                        "value": d["cpu_percent"], "limit": CPU_200HZ_MAX_PERCENT,
                        "met": d["cpu_percent"] <= CPU_200HZ_MAX_PERCENT})
    return out


def _print_runs(runs: list[dict]) -> None:
    from dnacd.tools.bench.stats import ratio

    print(HEADER)
    for r in runs:
        print(_row(r))
    print("latencies at the vehicle [us]: ATTITUDE sendto -> matching SET_ACTUATOR_CONTROL_TARGET received; "
          "cpu_% of one core (companion + children); trn/out_p999: dnacd steps during / outside training cycles")
    by_rate: dict = {}
    for r in runs:
        by_rate.setdefault(r["rate_hz"], []).append(r)
    for rate, rs in by_rate.items():
        echo = next((r for r in rs if r["target"] == "echo"), None)
        cecho = next((r for r in rs if r["target"] == "c_echo"), None)
        naive = next((r for r in rs if r["target"] == "naive"), None)
        for d in rs:
            if d["target"] != "dnacd":
                continue
            name = _label(d)
            parts = []
            if echo is not None:
                parts.append(f"vs echo: p50 x{ratio(d['p50_us'], echo['p50_us'])}, p99 x{ratio(d['p99_us'], echo['p99_us'])}"
                             f", p99.9 x{ratio(d['p999_us'], echo['p999_us'])}")
            if cecho is not None:
                parts.append(f"vs c_echo: p50 x{ratio(d['p50_us'], cecho['p50_us'])}, "
                             f"p99 x{ratio(d['p99_us'], cecho['p99_us'])}")
            for ref in (echo, cecho):
                if ref is not None and d.get("cpu_us_per_answer") and ref.get("cpu_us_per_answer"):
                    parts.append(f"cpu/answer vs {ref['target']} x{ratio(d['cpu_us_per_answer'], ref['cpu_us_per_answer'])}")
            if naive is not None:
                parts.append(f"naive/dnacd: p50 x{ratio(naive['p50_us'], d['p50_us'])}, "
                             f"p99 x{ratio(naive['p99_us'], d['p99_us'])}")
            trn, out = d.get("training", {}), d.get("outside", {})
            if trn:
                parts.append(f"training p99.9/outside p99.9 x{ratio(trn.get('p999_us'), out.get('p999_us'))} "
                             f"({trn.get('answered', 0)} steps in {d.get('training_windows', 0)} cycles)")
            if "cpu_main_percent" in d:
                split = [f"daemon {d['cpu_main_percent']}%"]
                rest = d["cpu_percent"] - d["cpu_main_percent"]
                for role in ("trainer", "telemetry"):
                    if f"cpu_{role}_percent" in d:
                        split.append(f"{role} {d[f'cpu_{role}_percent']}%")
                        rest -= d[f"cpu_{role}_percent"]
                if len(split) == 1 or abs(rest) >= 0.1:
                    split.append(f"other children {round(rest, 1)}%")
                parts.append(f"cpu {d['cpu_percent']}% = " + " + ".join(split))
            dd = d.get("daemon")
            if dd:
                parts.append(f"watchdog cuts {dd['watchdog_cuts'] or 0}, overruns {dd['overruns']}")
            if parts:
                print(f"{rate:g} Hz {name}: " + "; ".join(parts))


def _print_checks(cs: list[dict]) -> None:
    if not cs:
        return
    print("targets:")
    for c in cs:
        print(f"  [{'met' if c['met'] else 'MISSED'}] {c['target']}: {c['value']}")


def _write_json(path: str | None, doc: dict) -> None:
    if path:
        Path(path).write_text(json.dumps(doc, indent=1))


# -- commands ---------------------------------------------------------------------------------

def cmd_latency(args) -> int:
    from dnacd.tools.bench.latency import BenchError, run_one

    _check_args(args)
    if not (1.0 <= args.rate <= 20000.0):
        raise ValueError(f"--rate {args.rate:g}: must be in [1, 20000] Hz")
    refs = _refs(args.reference)
    if "naive" in refs:
        from dnacd.extras import require

        require("torch", "the naive reference (--reference naive: a torch forward pass per step)")
    variants = [parse_variant(v) for v in args.variant]
    log = _progress(args)
    machine = _machine()
    runs = []
    with _Workdir(args.keep) as wd:
        try:
            # References first, dnacd between them: one vehicle implementation, one run.
            order = ([r for r in ("echo", "c_echo") if r in refs] + ["dnacd"]
                     + (["naive"] if "naive" in refs else []))
            plan = [(t, None) for t in order]
            at = order.index("dnacd") + 1
            for v in reversed(variants):
                plan.insert(at, ("dnacd", v))
            for t, v in plan:
                if log:
                    log(f"dnacd bench: {t}{'/' + v[0] if v else ''} at {args.rate:g} Hz for {args.duration:g} s ...")
                runs.append(run_one(t, args.rate, args.duration, wd, controller=args.controller,
                                    telemetry=args.telemetry, warmup_s=args.warmup, sched=args.sched,
                                    variant=v[0] if v else None, overrides=v[1] if v else None,
                                    switch_interval_us=v[2] if v else None, event_loop=v[3] if v else None,
                                    env=v[4] if v else None, log=log))
        except BenchError as e:
            print(f"dnacd bench: {e}", file=sys.stderr)
            return 1
    cs = checks(runs)
    if getattr(args, "record", None):
        from dnacd.tools.bench.latency import write_record

        dn = next(r for r in runs if r["target"] == "dnacd" and not r.get("variant"))
        write_record(args.record, dn, machine, "dnacd bench latency " + " ".join(sys.argv[3:]))
        if log:
            log(f"dnacd bench: step-time distribution written to {args.record}")
    for r in runs:
        r.pop("_latency_us", None)
    print(f"dnacd bench latency: {args.rate:g} Hz, {args.duration:g} s window, controller {args.controller}, "
          f"telemetry {args.telemetry}, FCU step {runs[0]['fcu_step_ms']} ms/sample, "
          f"{machine['cpus']} CPUs, load {machine['loadavg_1_5_15']}")
    _print_runs(runs)
    _print_checks(cs)
    _write_json(args.json, {"command": "latency", "machine": machine, "runs": runs, "checks": cs})
    return 0


def cmd_sweep(args) -> int:
    from dnacd.tools.bench.latency import BenchError, run_one

    _check_args(args)
    rates = _rates(args.rates, "--rates")
    naive_rates = (rates if args.naive_rates == "all" else
                   [] if args.naive_rates == "none" else _rates(args.naive_rates, "--naive-rates"))
    if naive_rates:
        from dnacd.extras import require

        require("torch", "the naive reference (--naive-rates: a torch forward pass per step; 'none' skips it)")
    log = _progress(args)
    machine = _machine()
    runs = []
    with _Workdir(args.keep) as wd:
        for rate in rates:
            plan = [("echo", "off"), ("dnacd", "off"), ("dnacd", "save")]
            if rate in naive_rates:
                plan.append(("naive", "off"))
            for t, tel in plan:
                if log:
                    log(f"dnacd bench sweep: {t}{' tel=' + tel if t == 'dnacd' else ''} at {rate:g} Hz ...")
                try:
                    runs.append(run_one(t, rate, args.duration, wd, controller=args.controller, telemetry=tel,
                                        warmup_s=args.warmup, sched=args.sched, log=log))
                except BenchError as e:  # one failed run must not lose the others
                    print(f"dnacd bench: {e}", file=sys.stderr)
                    runs.append({"target": t, "rate_hz": rate, "telemetry": tel if t == "dnacd" else None,
                                 "controller": args.controller if t == "dnacd" else None, "error": str(e)})
    ok = [r for r in runs if "error" not in r]
    cs = checks(ok)
    print(f"dnacd bench sweep: {args.duration:g} s per run, controller {args.controller}, "
          f"{machine['cpus']} CPUs, load at start {machine['loadavg_1_5_15']}")
    _print_runs(ok)
    for r in runs:
        if "error" in r:
            print(f"FAILED {r['target']} {r['rate_hz']:g} Hz: {r['error'].splitlines()[0]}")
    _print_checks(cs)
    for r in runs:
        r.pop("_latency_us", None)
    _write_json(args.json, {"command": "sweep", "machine": machine, "runs": runs, "checks": cs})
    return 0 if len(ok) == len(runs) else 1


def cmd_hotpath(args) -> int:
    from dnacd.control import CONTROLLER_NAMES

    if args.controller not in CONTROLLER_NAMES:
        raise ValueError(f"--controller {args.controller!r}: must be one of {', '.join(CONTROLLER_NAMES)}")
    from dnacd.extras import require

    # latency and sweep read CPU and RSS with psutil, a ground package (before any run starts).
    require("ground", f"dnacd bench {args.bench_command} (CPU and RSS readings)", ("psutil",))
    from dnacd.tools.bench.hotpath import main as hotpath_main

    return hotpath_main(args)


def cmd_split(args) -> int:
    from dnacd.control import CONTROLLER_NAMES

    ctls = [c for c in args.controllers.split(",") if c]
    bad = [c for c in ctls if c not in CONTROLLER_NAMES]
    if bad or not ctls:
        raise ValueError(f"--controllers {args.controllers!r}: each must be one of {', '.join(CONTROLLER_NAMES)}")
    if not (args.rate > 0 and args.duration > 0 and args.rounds >= 1):
        raise ValueError("--rate and --duration must be > 0 and --rounds >= 1")
    rates = None
    if args.callgrind is not None:
        try:
            rates = [float(r) for r in args.callgrind.split(",")]
        except ValueError:
            rates = []
        if len(rates) != 2 or rates[0] == rates[1] or min(rates) <= 0:
            raise ValueError(f"--callgrind {args.callgrind!r}: two different rates [Hz], e.g. 25,50")
        if shutil.which("valgrind") is None or shutil.which("callgrind_control") is None:
            raise ValueError("--callgrind needs valgrind and callgrind_control on PATH (apt-get install valgrind)")
    from dnacd.extras import require

    require("ground", "dnacd bench split (CPU readings)", ("psutil",))
    from dnacd.tools.bench.latency import BenchError
    from dnacd.link.native import FRAMINGS
    from dnacd.tools.bench.split import fit_two_rates, run_callgrind, run_split

    frs = [f.strip() for f in args.framings.split(",") if f.strip()]
    if not frs or any(f not in FRAMINGS for f in frs):
        raise ValueError(f"--framings {args.framings!r}: each must be one of {', '.join(FRAMINGS)}")
    machine = _machine()
    targets = [("echo", None, "native")] + [("dnacd", c, f) for c in ctls for f in frs]
    runs, fits = [], []
    with _Workdir(args.keep) as wd:
        if rates is not None:
            for t, c, fr in targets:
                pair = []
                for r in rates:
                    print(f"dnacd bench split: {t} {c or ''} {fr if c else ''} under callgrind at {r:g} Hz for "
                          f"{args.duration:g} s ...", file=sys.stderr, flush=True)
                    try:
                        pair.append(run_callgrind(t, r, args.duration, wd, controller=c or "dnac", framing=fr))
                    except (BenchError, subprocess.SubprocessError) as e:
                        print(f"dnacd bench split: {e}", file=sys.stderr)
                runs += pair
                if len(pair) == 2:
                    fits.append(dict(companion=pair[0]["companion"], **fit_two_rates(*pair)))
            print(f"dnacd bench split --callgrind: {rates[0]:g} and {rates[1]:g} Hz, {args.duration:g} s windows, "
                  f"{machine['cpus']} CPUs")
            print(f"{'companion':<24} {'instructions/answer [k]':>24} {'instructions/s [M]':>19}")
            for f in fits:
                print(f"{f['companion']:<24} {f['per_answer_k']:>24} {f['per_second_M']:>19}")
        else:
            for rnd in range(args.rounds):
                for t, c, fr in targets:
                    print(f"dnacd bench split: round {rnd + 1}, {t} {c or ''} {fr if c else ''} at {args.rate:g} Hz "
                          f"for {args.duration:g} s ...", file=sys.stderr, flush=True)
                    try:
                        r = run_split(t, args.rate, args.duration, wd / f"r{rnd + 1}", controller=c or "dnac",
                                      segments=args.segments, framing=fr)
                    except BenchError as e:
                        print(f"dnacd bench split: {e}", file=sys.stderr)
                        continue
                    runs.append(dict(round=rnd + 1, **r))
            print(f"dnacd bench split: {args.rate:g} Hz, {args.duration:g} s windows, {machine['cpus']} CPUs, "
                  f"load {machine['loadavg_1_5_15']}; us of CPU per answered sample")
            print(f"{'round':>5} {'companion':<20} {'process':>8} {'main thread':>12} {'in callback':>12} "
                  f"{'around it':>10} {'callbacks/answer':>17}")
            for r in runs:
                print(f"{r['round']:>5} {r['companion']:<20} {r['process_cpu_us_per_answer']:>8} "
                      f"{r['thread_cpu_us_per_answer']:>12} {r['callback_us_per_answer']:>12} "
                      f"{r['outside_us_per_answer']:>10} {r['callbacks_per_answer']:>17}")
                if r.get("segments_us_per_answer"):
                    print("      segments: " + ", ".join(f"{k} {v}" for k, v in r["segments_us_per_answer"].items()))
            echo = {r["round"]: r for r in runs if r["companion"] == "echo"}
            for r in runs:
                e = echo.get(r["round"])
                if r["companion"] != "echo" and e:
                    print(f"round {r['round']} {r['companion']} vs echo: process x"
                          f"{r['process_cpu_us_per_answer'] / e['process_cpu_us_per_answer']:.2f}, in callback x"
                          f"{r['callback_us_per_answer'] / e['callback_us_per_answer']:.2f}, around it x"
                          f"{r['outside_us_per_answer'] / e['outside_us_per_answer']:.2f}")
    _write_json(args.json, {"command": "split", "machine": machine, "runs": runs, "fits": fits})
    expected = len(targets) * (2 if rates is not None else args.rounds)
    return 0 if len(runs) == expected else 1


def cmd_step(args) -> int:
    if args.steps < 100:
        raise ValueError(f"--steps {args.steps}: must be >= 100")
    # Its own process: the step timings must not share an interpreter with the CLI's imports.
    extra = ["--json", args.json] if args.json else []
    return subprocess.call([sys.executable, "-m", "dnacd.tools.bench.controller_step", "--steps", str(args.steps),
                            *extra])
