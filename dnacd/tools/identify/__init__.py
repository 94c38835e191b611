"""``dnacd identify``: measure a vehicle's control effectiveness, check the
offsets' axes and signs, and write a starting config (docs/identify.md).

Two sources of data:

- tethered (the default): the daemon itself, in this process (the same
  config, link, dialect, watchdog and zero-on-exit), flies the ``excite``
  controller (dnacd/control/excite.py: a +-amplitude binary sequence per axis,
  amplitude <= 0.1, the authority 1.25 x it) until its ``duration_s`` has passed,
  then stops with zeros; its record is fitted;
- ``--from-csv FILE``: a record written by an earlier run (``--record``), or
  one made from another log with the same columns (excite.COLUMNS).

The fit (dnacd/tools/identify/estimate.py) gives G from the torque stream and
B from the offsets. It REFUSES (exit 1, nothing written, each reason printed)
when the watchdog cut during the excitation, the excitation stopped on bad
data, or G or B is not diagonal-dominant with a positive, well-determined
diagonal (a swapped or sign-flipped offset, or a torque stream that is not
the applied torque). Otherwise it prints G and writes ``--out``: the given
config (or the embedded default) with ``[controller]`` set to the first
authority stage and the controller's effectiveness keys set from G.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import tempfile
import time

# Stages of authority [normalized torque]: the written config starts at the
# first; docs/identify.md says what to check before each next one.
AUTHORITY_STAGES = (0.05, 0.1, 0.2)
# Controllers whose keys are a physical control effectiveness, and how G maps onto
# them: dnac2's g_hat [(rad/s^2) per normalized torque] is one value for both axes
# (the mean of G's diagonal). dnac's g_hat is in (rad/s) per unit of a first-order
# model, not a physical constant (docs/sim_link.md), so it is not written.
# The controllers whose key is a physical control effectiveness in G's unit, (rad/s^2) per
# normalized torque (dnac's g_hat is a first-order model's, in (rad/s): not written).
EFFECTIVENESS_KEYS = {"dnac2": "g_hat", "indi": "g_hat", "l1": "g_hat"}
AUTHORITY_HEADROOM = 1.25  # the excitation's authority over its amplitude
WALL_MARGIN_S = 60.0  # wall seconds beyond settle + duration before a tethered run gives up


def add_arguments(p: argparse.ArgumentParser) -> None:
    from dnacd.service.cli import _add_config

    _add_config(p)
    p.add_argument("--endpoint", metavar="EP",
                   help="MAVLink link: udpin:HOST:PORT | udpout:HOST:PORT | serial:DEVICE:BAUD (default: the config's)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="any other config key, e.g. controller.excite.bit_s=0.02 (repeatable; docs/config.md)")
    p.add_argument("--socket", metavar="PATH", help="control socket path (default: a temporary one)")
    p.add_argument("--log-level", metavar="LEVEL", help="debug|info|warning|error|critical (default warning)")
    p.add_argument("--from-csv", metavar="FILE", help="fit a recorded CSV instead of flying (no link opened)")
    p.add_argument("--record", metavar="FILE", help="write the flown record as CSV (for --from-csv)")
    p.add_argument("--out", metavar="FILE", help="the starting config to write (default: print it only)")
    p.add_argument("--target", default="dnac2", choices=sorted(EFFECTIVENESS_KEYS),
                   help="controller the starting config selects and sets from G (default dnac2)")
    p.add_argument("--amplitude", type=float, metavar="U",
                   help="offset amplitude [normalized torque] (default controller.excite.amplitude, 0.01)")
    p.add_argument("--duration", type=float, metavar="S",
                   help="excitation length [s of FCU time] (default controller.excite.duration_s, 12)")
    p.add_argument("--cutoff", type=float, default=15.0, metavar="HZ",
                   help="low-pass cut-off of the fit [Hz] (default 15)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")


def main(args: argparse.Namespace) -> int:
    from dnacd.service.logs import setup_logging

    setup_logging(args.log_level or "warning")
    try:
        cfg_path, cfg = _config(args)
    except ValueError as e:
        print(f"dnacd identify: {e}", file=sys.stderr)
        return 2
    refusals: list[str] = []
    if args.from_csv:
        try:
            rec = read_csv(args.from_csv)
        except (OSError, ValueError) as e:
            print(f"dnacd identify: {args.from_csv}: {e}", file=sys.stderr)
            return 1
    else:
        rec, refusals = fly(cfg)
        if args.record and len(rec):
            write_csv(args.record, rec)
    from dnacd.tools.identify import estimate

    result = None
    if not refusals:
        try:
            result = estimate.fit(*columns(rec), fc_hz=args.cutoff)
        except estimate.IdentifyError as e:
            refusals.append(f"no fit: {e}")
    if result is not None:
        refusals += estimate.problems(result)
    doc = {"ok": not refusals, "refusals": refusals, "samples": int(len(rec)),
           "result": result.as_dict() if result is not None else None}
    if args.json:
        print(json.dumps(doc, indent=1))
    else:
        print(report(result, refusals))
    if refusals:
        print("dnacd identify: REFUSED: no config written. Do not fly the augmentation until this is "
              "resolved (docs/identify.md).", file=sys.stderr)
        return 1
    text = starting_config(cfg_path, result, args.target)
    if args.out:
        tmp = args.out + ".tmp"
        with open(tmp, "w") as f:
            f.write(text)
        os.replace(tmp, args.out)
        if not args.json:
            print(f"starting config written to {args.out} (authority {AUTHORITY_STAGES[0]}: stage 1 of "
                  f"docs/identify.md)")
    elif not args.json:
        print(text)
    return 0


def _config(args: argparse.Namespace):
    """(config path or None, the validated Config the excitation flies)."""
    from dnacd import config as config_mod
    from dnacd.service.cli import _config_path, run_overrides

    path = _config_path(args)
    over = run_overrides(args)
    over["controller.name"] = "excite"
    ex = config_mod.load_config(path, over).params_for("excite")
    amp = args.amplitude if args.amplitude is not None else ex.get("amplitude", 0.01)
    over["controller.excite.amplitude"] = amp
    # The shell's clamp just above the excitation: a backstop (the sequence is exactly
    # +-amplitude), not the bound itself, which the saturation rules would read as pinned.
    over["controller.authority"] = round(amp * AUTHORITY_HEADROOM, 6)
    if args.duration is not None:
        over["controller.excite.duration_s"] = args.duration
    if not getattr(args, "socket", None):
        # Its own control socket: a daemon already running keeps its own (and a stale one is no obstacle).
        over["control.socket_path"] = os.path.join(tempfile.mkdtemp(prefix="dnacd-identify-"), "d.sock")
    return path, config_mod.load_config(path, over)


def fly(cfg):
    """Fly the excitation through the daemon in this process; (record, refusals)."""
    import asyncio

    import numpy as np

    from dnacd.service import eventloop
    from dnacd.service.daemon import Daemon

    from dnacd.control import controller_params

    daemon = Daemon(cfg)
    refusals: list[str] = []
    p = controller_params("excite", cfg.params_for("excite"))
    limit_s = p.settle_s + p.duration_s + WALL_MARGIN_S

    async def run() -> int:
        import signal

        loop = asyncio.get_running_loop()
        for sig in (signal.SIGTERM, signal.SIGINT):
            loop.add_signal_handler(sig, daemon.request_stop)
        task = asyncio.ensure_future(daemon.run())
        t0 = time.monotonic()
        while not task.done():
            core = daemon.core
            if core is not None and core.controller.done:
                daemon.request_stop()
                break
            if time.monotonic() - t0 > limit_s:
                refusals.append(f"the excitation did not finish within {limit_s:.0f} s wall time "
                                "(no or too few ATTITUDE samples)")
                daemon.request_stop()
                break
            await asyncio.sleep(0.05)
        return await task

    code = eventloop.run(run)
    core = daemon.core
    if core is None:
        return np.zeros((0, 11)), [f"the daemon did not start (exit {code}): see the log above"]
    ctrl = core.controller
    if code != 0:
        refusals.append(f"the daemon exited with {code}")
    if ctrl.aborted:
        refusals.append(f"the excitation stopped on bad data: {ctrl.aborted}")
    if core.wd.cuts:
        refusals.append(f"the watchdog cut during the excitation: {core.wd.cuts}")
    return ctrl.record(), refusals


def columns(rec):
    """estimate.fit's arguments from a record (excite.COLUMNS)."""
    return rec[:, 0], rec[:, 1:3], rec[:, 3:5], rec[:, 5:7], rec[:, 7:9], rec[:, 9:11]


def write_csv(path: str, rec) -> None:
    from dnacd.control.excite import COLUMNS

    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(COLUMNS)
        for row in rec:
            w.writerow([int(row[0])] + [repr(float(v)) for v in row[1:]])


def read_csv(path: str):
    """A record from CSV with the header excite.COLUMNS (any order, extra columns ignored)."""
    import numpy as np

    from dnacd.control.excite import COLUMNS

    with open(path, newline="") as f:
        r = csv.DictReader(f)
        missing = [c for c in COLUMNS if c not in (r.fieldnames or ())]
        if missing:
            raise ValueError(f"missing columns {missing} (need {', '.join(COLUMNS)})")
        rows = [[float(row[c]) for c in COLUMNS] for row in r]
    return np.array(rows, dtype=float).reshape(-1, len(COLUMNS))


def report(result, refusals: list[str]) -> str:
    lines = []
    if result is not None:
        g, se, b = result.G, result.G_se, result.B
        lines += [f"fit: {result.n} samples over {result.span_s:.1f} s, lag {result.tau_s * 1e3:.1f} ms, "
                  f"R^2 roll {result.r2[0]:.3f} pitch {result.r2[1]:.3f}",
                  "control effectiveness G [(rad/s^2) per normalized torque] (torque stream -> acceleration):",
                  f"  roll  <- roll {g[0, 0]:9.1f} +- {se[0, 0]:.1f}   pitch {g[0, 1]:9.1f} +- {se[0, 1]:.1f}",
                  f"  pitch <- roll {g[1, 0]:9.1f} +- {se[1, 0]:.1f}   pitch {g[1, 1]:9.1f} +- {se[1, 1]:.1f}",
                  "offsets B [(rad/s^2) per normalized torque] (offset sent -> acceleration):",
                  f"  roll  <- roll {b[0, 0]:9.1f}   pitch {b[0, 1]:9.1f}",
                  f"  pitch <- roll {b[1, 0]:9.1f}   pitch {b[1, 1]:9.1f}"]
    lines += [f"REFUSED: {r}" for r in refusals] or ["checks: offsets and torque stream on their own axes, "
                                                      "positive signs: OK"]
    return "\n".join(lines)


def starting_config(cfg_path: str | None, result, target: str) -> str:
    """The config to fly next: ``cfg_path``'s tables (or none: the defaults) with
    [controller] name = target, authority = the first stage, and the target's
    effectiveness key from G. Validated by the daemon's own loader."""
    import tomllib

    import tomli_w

    from dnacd import config as config_mod

    raw: dict = {}
    if cfg_path:
        with open(cfg_path, "rb") as f:
            raw = tomllib.load(f)
    ctl = dict(raw.get("controller", {}))
    g = result.G
    key = EFFECTIVENESS_KEYS[target]
    sub = dict(ctl.get(target, {}))
    sub[key] = round(float((g[0, 0] + g[1, 1]) / 2.0), 1)
    ctl.update({"name": target, "authority": AUTHORITY_STAGES[0], target: sub})
    ctl.pop("excite", None)
    raw["controller"] = ctl
    head = (f"# Written by dnacd identify ({time.strftime('%Y-%m-%d %H:%M:%S UTC', time.gmtime())}) from "
            f"{result.n} samples ({result.span_s:.1f} s).\n"
            f"# Measured G [(rad/s^2) per normalized torque]: roll {g[0, 0]:.1f}, pitch {g[1, 1]:.1f} "
            f"(cross {g[0, 1]:.1f}, {g[1, 0]:.1f}); lag {result.tau_s * 1e3:.1f} ms.\n"
            f"# controller.{target}.{key} = the mean of G's diagonal. Authority stage 1 of "
            f"{', '.join(map(str, AUTHORITY_STAGES))}: raise it only as docs/identify.md says.\n")
    text = head + tomli_w.dumps(raw)
    with tempfile.NamedTemporaryFile("w", suffix=".toml", delete=False) as f:
        f.write(text)
    try:
        config_mod.load_config(f.name)  # what the daemon will load: a bad table fails here, not in flight
    finally:
        os.unlink(f.name)
    return text
