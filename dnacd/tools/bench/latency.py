"""One latency measurement: the bench vehicle against one companion process.

:func:`run_one` starts ``python -m dnacd.tools.bench.vehicle`` and one companion
(the real daemon ``python -m dnacd run --config <generated>``, or the
``echo`` / ``c_echo`` / ``naive`` reference), waits until the companion answers steadily
(the daemon: also until its watchdog is ``engaged``), then lets the vehicle
time a window of ``duration_s`` and returns the figures (see
:func:`dnacd.tools.bench.stats.latency_figures`) plus, for the daemon, its CPU and
memory over the window and the latency split into steps during a training
cycle and outside (the FCU-time windows of ``status.trainer.windows_fcu_us``,
polled every second and merged).

CPU: psutil user+system time of the companion process and all its children
(the trainer worker) over the window, divided by the window's wall time, in
percent of one core. RSS: the sum over the same processes at the window's end.
"""

from __future__ import annotations

import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import tomli_w

from dnacd.tools.bench.stats import latency_figures, merge_windows, split_training
from dnacd.tools.bench.vehicle import default_fcu_step_ms

TARGETS = ("dnacd", "echo", "c_echo", "naive")
STARTUP_TIMEOUT_S = 120.0  # a loaded 2-core box takes seconds to import torch


class BenchError(RuntimeError):
    """A run could not be measured (the message says which process and why)."""


def daemon_config(endpoint: str, workdir: Path, *, controller: str, telemetry: str,
                  fcu_step_ms: int) -> dict:
    """The daemon's config for a bench run, as {section: {key: value}}.

    Stream rates are the FCU-clock rate 1000 / fcu_step_ms Hz (the daemon's
    drop accounting runs on the FCU clock); hold_s/ramp_s are shortened so the
    watchdog engages quickly; everything else is the shipped default.
    """
    hz = 1000.0 / fcu_step_ms
    return {
        "link": {"endpoint": endpoint},
        "streams": {"attitude_hz": hz, "attitude_target_hz": hz, "actuator_control_target_hz": hz,
                    "local_position_ned_hz": 0.0},
        "controller": {"name": controller},
        "watchdog": {"hold_s": 0.2, "ramp_s": 0.2},
        "telemetry": {"mode": telemetry, "path": str(workdir / "bench.rrd")},
        "control": {"socket_path": str(workdir / "dnacd.sock")},
        "log": {"level": "warning"},
    }


def write_toml(path: Path, sections: dict) -> Path:
    path.write_text(tomli_w.dumps(sections))
    return path


class _Lines:
    """stdout lines of a child, read by a thread, so waits can time out."""

    def __init__(self, proc: subprocess.Popen) -> None:
        self.q: queue.Queue = queue.Queue()
        self.t = threading.Thread(target=self._read, args=(proc.stdout,), daemon=True)
        self.t.start()

    def _read(self, fh) -> None:
        for line in fh:
            self.q.put(line.rstrip("\n"))
        self.q.put(None)

    def wait_for(self, prefix: str, timeout_s: float, proc: subprocess.Popen, what: str) -> str:
        end = time.monotonic() + timeout_s
        while True:
            left = end - time.monotonic()
            if left <= 0:
                raise BenchError(f"{what}: no '{prefix}' line within {timeout_s:g} s")
            try:
                line = self.q.get(timeout=min(left, 0.5))
            except queue.Empty:
                continue
            if line is None:
                raise BenchError(f"{what} exited (rc {proc.poll()}) before printing '{prefix}'")
            if line.startswith(prefix):
                return line


def _procs(pid: int):
    import psutil

    try:
        p = psutil.Process(pid)
        return [p] + p.children(recursive=True)
    except psutil.Error:
        return []


def cpu_snapshot(pid: int) -> dict:
    """{pid: user+system CPU seconds} of pid and its children."""
    import psutil

    out = {}
    for p in _procs(pid):
        try:
            t = p.cpu_times()
            out[p.pid] = t.user + t.system
        except psutil.Error:
            pass
    return out


def rss_mb(pid: int) -> tuple[float, float]:
    """(RSS of pid alone, RSS of pid + children) [MB]."""
    import psutil

    total = own = 0.0
    for p in _procs(pid):
        try:
            r = p.memory_info().rss / 1e6
        except psutil.Error:
            continue
        total += r
        if p.pid == pid:
            own = r
    return own, total


RECORD_QUANTILES = 1001  # quantiles 0, 0.1 %, ..., 100 % of the step time: the tail to p99.9 and the max


def write_record(path, run: dict, machine: dict, command: str) -> dict:
    """Write one run's step-time distribution (what sim_link's link model draws
    its compute time from, sim_link.linkmodel.RecordedCompute) as JSON:
    ``quantiles_us`` are RECORD_QUANTILES evenly spaced quantiles [us] of the
    answered samples' ATTITUDE -> offset latency at the bench vehicle (the
    daemon's receive, step and send, plus UDP loopback both ways), with what
    the daemon ran: its hot-path framing and step kernels (from its status) and
    the environment that chose them (DNACD_PURE_PYTHON, DNACD_PURE_FRAMING)."""
    raw = np.asarray(run["_latency_us"], dtype=float)
    lat = raw[raw >= 0]  # -1 ns = unanswered (counted, not drawn from)
    if lat.size < 100:
        raise BenchError(f"only {lat.size} answered samples: too few to record a distribution")
    q = np.quantile(lat, np.linspace(0.0, 1.0, RECORD_QUANTILES))
    rec = {
        "what": "companion step time: ATTITUDE sent -> SET_ACTUATOR_CONTROL_TARGET received at the bench "
                "vehicle, UDP loopback [us]",
        "command": command, "machine": machine,
        "rate_hz": run["rate_hz"], "controller": run["controller"], "telemetry": run["telemetry"],
        "sched": run["sched"], "samples": int(lat.size), "unanswered": int(raw.size - lat.size),
        "p50_us": round(float(np.quantile(lat, 0.5)), 1), "p99_us": round(float(np.quantile(lat, 0.99)), 1),
        "framing": (run.get("daemon") or {}).get("framing"), "kernels": (run.get("daemon") or {}).get("kernels"),
        "env": {k: os.environ[k] for k in RECORD_ENV if k in os.environ},
        "quantiles_us": [round(float(v), 1) for v in q],
    }
    Path(path).write_text(json.dumps(rec, indent=1) + "\n")
    return rec


SCHEDS = ("other", "fifo", "fifo-main")
RECORD_ENV = ("DNACD_PURE_PYTHON", "DNACD_PURE_FRAMING", "DNACD_EVENT_LOOP")  # what a record says it ran under


def demote_helpers(pid: int) -> int:
    """SCHED_OTHER for every thread of pid's child processes; returns how
    many threads were changed."""
    import psutil

    n = 0
    other = os.sched_param(0)
    try:
        kids = psutil.Process(pid).children(recursive=True)
    except psutil.Error:
        kids = []
    for proc_pid, keep_main in [(k.pid, False) for k in kids]:
        try:
            tids = [int(t) for t in os.listdir(f"/proc/{proc_pid}/task")]
        except OSError:
            continue
        for tid in tids:
            if keep_main and tid == proc_pid:
                continue
            try:
                os.sched_setscheduler(tid, os.SCHED_OTHER, other)
                n += 1
            except OSError:
                pass
    return n


def _status(sock: str) -> dict | None:
    from dnacd.service.ctlsock import request

    try:
        reply = request(sock, {"cmd": "status"}, timeout_s=2.0)
    except (OSError, TimeoutError, ValueError):
        return None
    return reply.get("status") if reply.get("ok") else None


def _stop(proc: subprocess.Popen | None, timeout_s: float = 10.0) -> None:
    if proc is None or proc.poll() is not None:
        return
    proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(5.0)


def _tail(path: Path, n: int = 15) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-n:])
    except OSError:
        return ""


# The daemon launched with a different GIL switch interval (an experiment: the
# shipped daemon keeps Python's default 5 ms), otherwise exactly `dnacd run`.
_SWITCH_WRAPPER = ("import sys; sys.setswitchinterval({s!r}); from dnacd.service.cli import main; "
                   "sys.exit(main(sys.argv[1:]))")


def run_one(target: str, rate_hz: float, duration_s: float, workdir: Path, *, controller: str = "dnac",
            telemetry: str = "off", warmup_s: float = 1.0, fcu_step_ms: int | None = None,
            sched: str = "other", switch_interval_us: float | None = None, variant: str | None = None,
            overrides: dict | None = None, event_loop: str | None = None, env: dict | None = None,
            log=None) -> dict:
    """Measure one companion; returns the run's figures (latency in us).

    sched: "other" (default scheduling) or "fifo": the vehicle and the
    companion run under ``chrt -f 20`` (what systemd/dnacd.service.d/
    realtime.conf.example sets for the daemon; children inherit it); "fifo-main":
    the same, then the companion's child processes (the trainer worker) are put
    back to SCHED_OTHER (an experiment). Threads of the companion itself stay:
    a demoted thread holding the GIL would stall the realtime loop (priority
    inversion; seen while developing this, p99 ~90 ms with telemetry on).
    switch_interval_us: dnacd only, run it with sys.setswitchinterval(us/1e6).
    event_loop: dnacd only, its DNACD_EVENT_LOOP (dnacd/service/eventloop.py); None = inherited.
    env: dnacd only, more environment for it (e.g. DNACD_PURE_FRAMING=1).
    variant / overrides: dnacd only, a label and {section: {key: value}}
    merged into the generated config (experiments side by side).
    """
    if target not in TARGETS:
        raise ValueError(f"target {target!r}: must be one of {', '.join(TARGETS)}")
    if sched not in SCHEDS:
        raise ValueError(f"sched {sched!r}: must be one of {', '.join(SCHEDS)}")
    k = fcu_step_ms or default_fcu_step_ms(rate_hz)
    tag = f"{target}-{rate_hz:g}-{telemetry}" if target == "dnacd" else f"{target}-{rate_hz:g}"
    if target == "dnacd" and switch_interval_us:
        tag += f"-sw{switch_interval_us:g}"
    if target == "dnacd" and variant:
        tag += "-" + "".join(ch if ch.isalnum() else "_" for ch in variant)
    tag += "" if sched == "other" else "-" + sched
    prefix = ["chrt", "-f", "20"] if sched != "other" else []
    wd = workdir / tag
    wd.mkdir(parents=True, exist_ok=True)
    out = wd / "vehicle.npz"
    py = sys.executable
    vehicle = companion = None
    veh_err = open(wd / "vehicle.stderr", "w")
    comp_err = open(wd / "companion.stderr", "w")
    try:
        vehicle = subprocess.Popen(prefix + [py, "-m", "dnacd.tools.bench.vehicle", "--rate", str(rate_hz), "--fcu-step-ms",
                                    str(k), "--out", str(out)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                   stderr=veh_err, text=True, bufsize=1)
        vlines = _Lines(vehicle)
        ready = vlines.wait_for("BENCH VEHICLE READY ", 30.0, vehicle, "bench vehicle")
        endpoint = ready.split()[-1]
        port = endpoint.rsplit(":", 1)[1]
        link = f"udpout:127.0.0.1:{port}"
        sock = None
        if target == "dnacd":
            sections = daemon_config(link, wd, controller=controller, telemetry=telemetry, fcu_step_ms=k)
            for sec, table in (overrides or {}).items():
                sections.setdefault(sec, {}).update(table)
            cfg = write_toml(wd / "config.toml", sections)
            sock = str(wd / "dnacd.sock")
            cmd = [py, "-m", "dnacd", "run", "--config", str(cfg)]
            if switch_interval_us:
                cmd = [py, "-c", _SWITCH_WRAPPER.format(s=switch_interval_us * 1e-6), "run", "--config", str(cfg)]
        elif target == "c_echo":
            from dnacd.tools.bench.c_echo import binary
            try:
                cmd = [str(binary()), "127.0.0.1", port]
            except RuntimeError as e:
                raise BenchError(str(e)) from None
        else:
            cmd = [py, "-m", f"dnacd.tools.bench.{target}_ref", "--link", link]
        env_add = dict(env or {}) if target == "dnacd" else {}
        if target == "dnacd" and event_loop:
            env_add["DNACD_EVENT_LOOP"] = event_loop
        env = dict(os.environ, **env_add) if env_add else None
        companion = subprocess.Popen(prefix + cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=comp_err,
                                     env=env)
        try:
            vlines.wait_for("BENCH VEHICLE ANSWERING", STARTUP_TIMEOUT_S, vehicle, "bench vehicle")
        except BenchError as e:
            raise BenchError(f"{tag}: {target} never answered steadily ({e}); its stderr:\n"
                             f"{_tail(wd / 'companion.stderr')}") from None
        if sock is not None:
            end = time.monotonic() + 30.0
            while True:
                st = _status(sock)
                if st is not None and st["watchdog"]["state"] == "engaged":
                    break
                if time.monotonic() > end or companion.poll() is not None:
                    raise BenchError(f"{tag}: the daemon's watchdog did not engage "
                                     f"(status {st and st['watchdog']}); stderr:\n{_tail(wd / 'companion.stderr')}")
                time.sleep(0.1)
        if sched == "fifo-main":
            demote_helpers(companion.pid)
        time.sleep(warmup_s)
        seen: dict = {}
        c0 = cpu_snapshot(companion.pid)
        w0 = time.monotonic()
        vehicle.stdin.write(f"measure {duration_s}\n")
        vehicle.stdin.flush()
        while True:
            left = w0 + duration_s - time.monotonic()
            if left <= 0:
                break
            time.sleep(min(1.0, left))
            if sock is not None and left > 0.2:
                st = _status(sock)
                if st is not None:
                    merge_windows(seen, st["trainer"].get("windows_fcu_us"))
        c1 = cpu_snapshot(companion.pid)
        w1 = time.monotonic()
        own_mb, total_mb = rss_mb(companion.pid)
        vlines.wait_for("BENCH VEHICLE DONE", duration_s + 30.0, vehicle, "bench vehicle")
        final = _status(sock) if sock is not None else None
        if final is not None:
            merge_windows(seen, final["trainer"].get("windows_fcu_us"))
        if companion.poll() is not None:
            raise BenchError(f"{tag}: {target} exited (rc {companion.returncode}) during the window; stderr:\n"
                             f"{_tail(wd / 'companion.stderr')}")
    finally:
        _stop(companion)
        if vehicle is not None and vehicle.poll() is None:
            try:
                vehicle.stdin.write("quit\n")
                vehicle.stdin.flush()
            except (BrokenPipeError, OSError):
                pass
        _stop(vehicle)
        veh_err.close()
        comp_err.close()
    data = np.load(out)
    meta = json.loads((wd / "vehicle.json").read_text())
    res = {"target": target, "rate_hz": rate_hz, "fcu_step_ms": k, "duration_s": duration_s,
           "controller": controller if target == "dnacd" else None,
           "telemetry": telemetry if target == "dnacd" else None, "sched": sched,
           "switch_interval_us": switch_interval_us if target == "dnacd" else None,
           "variant": variant if target == "dnacd" else None,
           "event_loop": event_loop if target == "dnacd" else None, "overrides": overrides if target == "dnacd" else None,
           "env": env_add or None}
    res.update(latency_figures(data["latency_ns"]))
    lat_us = data["latency_ns"] / 1000.0
    res["_latency_us"] = lat_us  # the raw samples, for write_record (not printed, not in --json)
    period_us = 1e6 / rate_hz
    res["late"] = int(np.sum(lat_us > period_us))  # answered after the next sample was due
    res["duplicates"] = int(np.sum(data["dup"]))
    res["achieved_rate_hz"] = round(meta["achieved_rate_hz"], 1)
    res["vehicle_late_ticks"] = meta["late_ticks"]
    res["vehicle_slips"] = meta["slips"]
    cpu_s = sum(c1[p] - c0.get(p, 0.0) for p in c1)
    res["cpu_percent"] = round(100.0 * cpu_s / (w1 - w0), 1)
    # CPU per answered sample [us]: the window's CPU over the answers the vehicle timed in it
    res["cpu_us_per_answer"] = round(1e6 * cpu_s * (duration_s / (w1 - w0)) / res["answered"], 1) if res["answered"] else None
    main_pid = companion.pid
    res["cpu_main_percent"] = round(100.0 * (c1.get(main_pid, 0.0) - c0.get(main_pid, 0.0)) / (w1 - w0), 1)
    res["rss_mb"] = round(total_mb, 1)
    res["rss_main_mb"] = round(own_mb, 1)
    if target == "dnacd":
        windows = sorted([s, e] for s, e in seen.items())
        res.update(split_training(data["t_fcu_us"], data["latency_ns"], windows))
        if final is not None:
            res["daemon"] = {"watchdog_cuts": final["watchdog"]["cuts"],
                             "watchdog_state": final["watchdog"]["state"],
                             "overruns": final["loop"]["overruns"],
                             "loop_latency_us": final["loop"]["latency_us"],
                             "trainer_cycles": final["trainer"]["cycles"],
                             "telemetry": final.get("telemetry"),
                             "framing": (final.get("link") or {}).get("framing"),
                             "kernels": final.get("kernels")}
            # The children's share split by role (the trainer and the telemetry worker).
            span = w1 - w0
            for role, pid in (("trainer", (final.get("trainer") or {}).get("pid")),
                              ("telemetry", (final.get("telemetry") or {}).get("worker_pid"))):
                if pid is not None and pid in c1:
                    res[f"cpu_{role}_percent"] = round(100.0 * (c1[pid] - c0.get(pid, 0.0)) / span, 1)
    if log is not None:
        log(f"  {tag}: answered {res['answered']}/{res['sent']} p50 {res['p50_us']} p99 {res['p99_us']} us")
    return res
