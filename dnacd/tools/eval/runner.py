"""Run evaluation flights: sim_link (lockstep) + the real daemon, over MAVLink UDP.

One run = one (scenario, variant, seed): ``python -m sim_link --lockstep`` on
``udpin:127.0.0.1:0`` and ``python -m dnacd run --config <generated TOML>``
pointed at the port sim_link bound, exactly as onboard (the daemon does not
know it is evaluated, apart from the keys in :data:`EVAL_DAEMON_CONFIG`).
Each run lives in ``OUT/runs/<scenario>/<label>/seed<N>/`` with its generated
scenario.toml and dnacd.toml, truth.csv, both processes' stderr, and
metrics.json, written last and atomically: a run directory with a
metrics.json whose ``spec`` equals the requested one is finished and is
skipped on a rerun (resumable campaigns).

Variants (:class:`Variant`): a label (the name in tables), the controller name
the daemon builds, its ``[controller.<name>]`` parameters, daemon config
overrides and scenario overrides (e.g. the autopilot gains for ``pid_strong``).
"""

from __future__ import annotations

import concurrent.futures as cf
import copy
import functools
import hashlib
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import tomllib
from dataclasses import asdict, dataclass, field
from pathlib import Path

from dnacd.tools.eval import metrics

# Daemon config keys the evaluation sets, and why (everything else stays at the
# service defaults). Lockstep stretches wall time (the vehicle waits for each
# answer, and a training deadline step waits for the trainer), so the rules on
# the wall clock must not fire on it: attitude staleness and heartbeat loss
# (monotonic clock), step overruns (wall-time latency on a shared machine), a busy trainer
# (wall seconds). hold_s = 0 and ramp_s = 0: the augmentation flies at full
# authority from the first fresh ATTITUDE, as in the paper's flights (a cut
# lockstep daemon answers every tick with a zero, so nothing stalls either way).
# They are the start-up's only: after a harm cut the service's harm_hold_s and
# harm_ramp_s hold (an immediate re-engagement at full authority pumped a
# swinging payload until the vehicle was lost, issue 19). zero_offsets = 100:
# out of lockstep, a cut keeps sending zeros for 0.4 s. FCU-time rules
# (tracking error, saturation, oscillation, target/torque staleness) are the
# service's.
EVAL_DAEMON_CONFIG: dict[str, dict] = {
    "controller": {"lockstep": True},
    "telemetry": {"mode": "off"},
    "trainer": {"hang_timeout_s": 120.0},
    "watchdog": {"attitude_timeout_ms": 10000.0, "heartbeat_timeout_s": 60.0, "step_budget_us": 1e6,
                 "hold_s": 0.0, "ramp_s": 0.0, "zero_offsets": 100},
    "log": {"level": "warning"},
    # The flight record is the onboard black box; an evaluation keeps its own
    # records (rx log, truth, metrics), so no per-run record on disk.
    "blackbox": {"enabled": False},
}

# The daemon's link to the ROSflight firmware (sim_link --autopilot rosflight).
ROSFLIGHT_LINK = {"dialect": "rosflight", "target_component": 250}
ROSFLIGHT_STREAMS = {"attitude_hz": 400.0, "attitude_target_hz": 400.0, "actuator_control_target_hz": 400.0}
BACKENDS = ("python", "rosflight")

# Controllers with a background trainer, and the lockstep wait for it [s wall]
# at a weight-apply deadline (the controller's default, 5 s, is exceeded on a
# loaded 2-core machine by the worker's first cycle, which imports torch).
TRAINER_CONTROLLERS = ("dnac", "dnac_feedback", "dnac_outer", "dnac_aw", "dnac2", "dnac2_feedback", "dnac2_outer",
                       "dmrac")
TRAINER_TIMEOUT_S = 60.0

# sim_link's wall-clock wait per tick for the daemon's answer [ms]. Longer than
# any wait of the daemon (TRAINER_TIMEOUT_S), so the vehicle never advances
# without its offset: the run does not depend on the machine's speed or load.
# A run where it still happened records lockstep_timeouts > 0 (flagged in results.md).
LOCKSTEP_TIMEOUT_MS = 90000.0

# The stronger PID baseline ``pid_strong``: the autopilot's own roll/pitch
# attitude gains raised by a bandwidth scale s with the damping ratio kept
# (P * s^2, D * s of the vehicle file's gains; a scenario [autopilot]
# override), s chosen by the sweep in dnacd/tools/bench/eval_sweep.py (docs/eval.md,
# "Baseline gains").
PID_STRONG_SCALE = 1.5

# The baseline with integral action ``pid_i``, python backend: the autopilot's
# roll/pitch attitude integrator I [normalized torque per (rad s)] and its
# clamp [normalized torque]. The vehicle file's clamp (0.03) is below the
# ~0.034 that exp1's hanging bottle needs at hover, so the default raises it
# (issue 13: I = 1.0 with 0.12 gives 1.14 deg on exp1, 3 seeds). `dnacd tune`
# tunes these; these are the untuned defaults.
PID_I_GAIN = 1.0
PID_I_LIMIT = 0.12


def pid_i_gains(raw: dict | None = None) -> dict:
    """{"roll": I, "pitch": I} [normalized torque per (rad s)] of the untuned
    pid_i and pid_ff on the scenario table ``raw``'s vehicle (default
    quad_companion: PID_I_GAIN on both): PID_I_GAIN x the vehicle file's P over
    quad_companion's, per axis. Why: a gain in normalized torque shrinks with
    the vehicle's control effectiveness; PID_I_GAIN unscaled on quad_racer
    (6.8x the effectiveness) puts the integrator's corner at the loop's
    bandwidth and loses the vehicle in 2 s. The same I/P corner holds."""
    from sim_link.physics import VehicleError, load_vehicle

    name = (raw or {}).get("vehicle", "quad_companion")
    try:
        ref, ap = load_vehicle("quad_companion").autopilot, load_vehicle(name).autopilot
    except VehicleError as e:
        raise EvalError(str(e)) from None
    # On quad_companion the ratio is exactly 1.0, so PID_I_GAIN comes back bit for bit.
    return {ax: round(PID_I_GAIN * float(ap[f"{ax}_p"]) / float(ref[f"{ax}_p"]), 6) for ax in ("roll", "pitch")}

# ROSflight's torque unit per sim_link's on quad_companion: 1.0 roll/pitch is
# 2.25 N m there against 6.364 N m here (sim_link/vehicles/quad_companion.toml
# [rosflight]), so a gain in sim_link units is x 6.364 / 2.25 in ROSflight's.
# Another vehicle's ratio comes from its own file: rosflight_torque_ratio().
ROSFLIGHT_TORQUE_RATIO = 6.364 / 2.25

# Controller keys in (rad/s^2) per normalized torque whose defaults are in sim_link's unit:
# on the rosflight backend the offset's unit is the firmware mixer's, so they fly
# / ROSFLIGHT_TORQUE_RATIO (indi, l1: 254.6 -> 90.0 (rad/s^2) per ROSflight unit, the
# same physical effectiveness; the default would stiffen the firmware's loop 2.8 x,
# dnacd/control/indi.py). Tuned values and --set override it.
ROSFLIGHT_G_KEYS = {"indi": "g_hat", "l1": "g_hat"}


def backend_params(controller: str, backend: str, raw: dict | None = None) -> dict:
    """The [controller.<name>] keys ``controller`` flies on ``backend`` before tuning
    and --set: its effectiveness in the firmware's torque unit on rosflight (the
    scenario table ``raw``'s vehicle ratio, :func:`rosflight_torque_ratio`), else none."""
    key = ROSFLIGHT_G_KEYS.get(controller)
    if backend != "rosflight" or key is None:
        return {}
    from dnacd.control import controller_params

    return {key: round(getattr(controller_params(controller), key) / rosflight_torque_ratio(raw), 3)}


def rosflight_torque_ratio(raw: dict | None = None) -> float:
    """sim_link's roll/pitch torque unit over ROSflight's on the scenario's
    vehicle (``raw``: the scenario table; default quad_companion): ROSflight's
    mixer makes 1.0 roll/pitch +-0.3536 per motor, i.e. 4 * 0.3536 * thrust_max
    * arm / sqrt 2 = thrust_max * arm [N m] (quad_companion: 9.0 * 0.25 = 2.25,
    ratio 6.364 / 2.25 = ROSFLIGHT_TORQUE_RATIO). A gain in sim_link's unit is
    this times the gain in ROSflight's."""
    from sim_link.physics import VehicleError, load_vehicle

    name = (raw or {}).get("vehicle", "quad_companion")
    try:
        vp = load_vehicle(name)
    except VehicleError as e:
        raise EvalError(str(e)) from None
    return vp.torque_scale_nm[0] / (vp.thrust_max_n * vp.arm_m)


def rosflight_i_gains(raw: dict | None = None) -> dict:
    """PID_{ROLL,PITCH}_ANG_I of the untuned pid_i and pid_ff on the firmware:
    :func:`pid_i_gains` in ROSflight's torque unit (x :func:`rosflight_torque_ratio`)."""
    ratio = rosflight_torque_ratio(raw)
    return {f"PID_{ax.upper()}_ANG_I": round(k * ratio, 6) for ax, k in pid_i_gains(raw).items()}

# The modern attitude loop ``pid_ff`` (issue 22; PX4's and ArduPilot's angle
# mode): pid_i's P, I, D and clamp, plus target-rate feed-forward FF and a
# first-order low-pass on the D term's rate, all independent. Untuned
# defaults: FF = the vehicle's D (so D acts on the rate error, rate_target -
# gyro, as ArduPilot's D on error), and the filter's time constant
# PID_FF_LPF_MOTOR_LAG_FRACTION of the vehicle file's motor lag: the filter
# then adds a quarter of the lag the motors already have (quad_companion:
# 0.03 s -> 7.5 ms, 21.22 Hz, ~5 deg of phase at the loop's ~2 Hz). The
# firmware has neither term (docs/eval.md, "pid_ff"); there pid_ff is P, I and
# D tuned independently. `dnacd tune` tunes them (spaces.py "pid_ff").
PID_FF_LPF_MOTOR_LAG_FRACTION = 0.25

# Base autopilot configurations an adaptive controller flies on (``dnac`` =
# ``dnac+pid``; ``dnac+pid_i``, ``mrac+pid_strong``, ...): the plain PID, the
# PID with integral action, the stronger PID, the modern attitude loop.
BASES = ("pid", "pid_i", "pid_strong", "pid_ff")

# Ablations and the controller whose parameters they share (the same keys):
# with --tuned they fly at its tuned gains unless tuned themselves.
ABLATION_OF = {"dnac_feedback": "dnac", "dnac_outer": "dnac", "dnac2_feedback": "dnac2", "dnac2_outer": "dnac2"}

# Evaluation labels that are not controller names: the bases flown alone.
BUILTIN_VARIANTS: dict[str, dict] = {
    "pid_i": {"controller": "none", "base": "pid_i"},
    "pid_strong": {"controller": "none", "base": "pid_strong"},
    "pid_ff": {"controller": "none", "base": "pid_ff"},
}


def base_overrides(base: str, backend: str = "python", raw: dict | None = None) -> tuple[dict, float | None]:
    """(scenario overrides, pid_scale) that make the autopilot fly ``base`` on ``backend``.

    pid: nothing. pid_i, python: [autopilot] roll_i, pitch_i = :func:`pid_i_gains`
    (PID_I_GAIN on quad_companion), integrator_limit = PID_I_LIMIT. pid_i, rosflight:
    [autopilot] rosflight_params PID_{ROLL,PITCH}_ANG_I = :func:`rosflight_i_gains`
    (the same physical gain; the firmware has no
    integrator clamp to set: controller.cpp builds its PIDs with an infinite
    output limit, so its anti-windup never engages, and it integrates only
    while armed with throttle > 0.1). pid_strong, python: pid_scale =
    PID_STRONG_SCALE (P x s^2, D x s, see :func:`pid_gains`); rosflight: the
    vehicle file's [rosflight] PID_*_ANG_P / _D scaled the same way (``raw``:
    the scenario table, for its vehicle; default quad_companion). pid_ff: see
    :func:`pid_ff_overrides`.
    Raises EvalError on an unknown base or backend.
    """
    if backend not in BACKENDS:
        raise EvalError(f"--autopilot {backend!r}: must be one of {', '.join(BACKENDS)}")
    if base == "pid":
        return {}, None
    if base == "pid_i":
        ki = pid_i_gains(raw)
        if backend == "python":
            return {"autopilot": {"roll_i": ki["roll"], "pitch_i": ki["pitch"],
                                  "integrator_limit": PID_I_LIMIT}}, None
        return {"autopilot": {"rosflight_params": rosflight_i_gains(raw)}}, None
    if base == "pid_strong":
        if backend == "python":
            return {}, PID_STRONG_SCALE
        return {"autopilot": {"rosflight_params": rosflight_pid_gains(raw or {}, PID_STRONG_SCALE)}}, None
    if base == "pid_ff":
        return pid_ff_overrides(raw or {}, backend), None
    raise EvalError(f"base {base!r}: must be one of {', '.join(BASES)}")


def pid_ff_overrides(raw: dict, backend: str) -> dict:
    """pid_ff's untuned scenario overrides on ``backend`` for the scenario
    table ``raw`` (its vehicle; {}: quad_companion). python: [autopilot]
    roll/pitch P and D as the vehicle's (explicit), I = :func:`pid_i_gains`, clamp
    PID_I_LIMIT, ``roll_ff``/``pitch_ff`` = the vehicle's D, and
    ``roll_d_lpf_hz``/``pitch_d_lpf_hz`` = 1 / (2 pi x
    PID_FF_LPF_MOTOR_LAG_FRACTION x motor time constant) [Hz]. rosflight:
    rosflight_params PID_{ROLL,PITCH}_ANG_P/_D the vehicle's [rosflight] and
    _I = :func:`rosflight_i_gains`: the firmware's angle loop has no
    FF, no D-term filter and no clamp, so untuned it flies pid_i's gains."""
    from sim_link.physics import VehicleError, load_vehicle

    if backend == "rosflight":
        fw = rosflight_pid_gains(raw, 1.0)
        fw.update(rosflight_i_gains(raw))
        return {"autopilot": {"rosflight_params": fw}}
    try:
        tau_m = load_vehicle(raw.get("vehicle", "quad_companion")).motor_time_constant_s
    except VehicleError as e:
        raise EvalError(str(e)) from None
    ap = pid_gains(raw, 1.0)
    fc = round(1.0 / (2.0 * math.pi * PID_FF_LPF_MOTOR_LAG_FRACTION * tau_m), 2)
    ki = pid_i_gains(raw)
    ap.update({"roll_i": ki["roll"], "pitch_i": ki["pitch"], "integrator_limit": PID_I_LIMIT,
               "roll_ff": ap["roll_d"], "pitch_ff": ap["pitch_d"], "roll_d_lpf_hz": fc, "pitch_d_lpf_hz": fc})
    return {"autopilot": ap}


def rosflight_pid_gains(raw: dict, scale: float) -> dict:
    """The vehicle file's [rosflight] roll/pitch angle P and D scaled in
    bandwidth (P x scale^2, D x scale), as firmware params."""
    from sim_link.physics import VehicleError, load_vehicle

    try:
        fw = load_vehicle(raw.get("vehicle", "quad_companion")).rosflight or {}
    except VehicleError as e:
        raise EvalError(str(e)) from None
    out = {}
    for ax in ("ROLL", "PITCH"):
        for g, power in (("P", 2), ("D", 1)):
            key = f"PID_{ax}_ANG_{g}"
            if key not in fw:
                raise EvalError(f"vehicle {raw.get('vehicle', 'quad_companion')!r}: [rosflight] has no {key} "
                                "to scale for pid_strong")
            out[key] = round(float(fw[key]) * scale ** power, 6)
    return out


DEFAULT_WARMUP_S = 5.0
STALL_S = 120.0  # wall seconds without a daemon control step before a run is failed


class EvalError(ValueError):
    """A bad evaluation request (names the option and value) or a failed run."""


class VehicleLost(EvalError):
    """The run ended because sim_link lost the vehicle (its summary's
    ``vehicle_lost``): an outcome of the parameters flown, not a broken set-up."""


@dataclass
class Variant:
    """What flies: label (table name), controller name, and overrides.

    params: the ``[controller.<controller>]`` table; daemon: extra daemon config
    sections {section: {key: value}}; scenario: nested overrides merged into the
    scenario's TOML table (``{"autopilot": {"roll_p": 4.0}}``; list items by
    index: ``{"disturbance": {"0": {"outlet_speed_mps": 10}}}``); pid_scale:
    the autopilot's roll/pitch attitude gains scaled (P * s^2, D * s), applied
    before the scenario overrides; base: the autopilot configuration it flies on
    (one of BASES; recorded, its overrides are already in scenario/pid_scale);
    tuned: None, or where its tuned parameters came from ({"label", "file",
    "sha256"}: the tuned file's entry).
    """

    label: str
    controller: str
    params: dict = field(default_factory=dict)
    daemon: dict = field(default_factory=dict)
    scenario: dict = field(default_factory=dict)
    pid_scale: float | None = None
    base: str = "pid"
    tuned: dict | None = None


@dataclass
class RunSpec:
    """One run: scenario (name or path), variant, seed, sim duration [s] (None:
    the scenario's), metric warm-up [s], sim link faults (``--fault`` strings),
    autopilot backend (``python``: sim_link's attitude PID; ``rosflight``: the
    ROSflight firmware in the loop, sim_link --autopilot rosflight), link
    model (sim_link --link-model; None: sim_link's default,
    sim_link.linkmodel.DEFAULT_SPEC; ``ideal`` only as a labelled comparison)."""

    scenario: str
    variant: Variant
    seed: int
    duration_s: float | None = None
    warmup_s: float = DEFAULT_WARMUP_S
    faults: tuple = ()
    backend: str = "python"
    link_model: str | None = None

    @property
    def link_model_spec(self) -> str:
        """The link model flown, as sim_link's --link-model text."""
        from sim_link.linkmodel import DEFAULT_SPEC

        return self.link_model or DEFAULT_SPEC

    def key(self) -> str:
        """Stable hash of everything that determines the run's outcome."""
        d = asdict(self)
        # Fields at their defaults are left out, so keys of runs made before they existed stay
        # valid; base is a name only (its overrides are in scenario / pid_scale), never hashed;
        # tuned is, so a record's "tuned" always names the file its run was flown from.
        del d["variant"]["base"]
        for k, default in (("pid_scale", None), ("tuned", None)):
            if d["variant"][k] == default:
                del d["variant"][k]
        d["faults"] = list(self.faults)
        if self.backend == "python":
            del d["backend"]  # keys of the runs made before backends existed stay valid
        # Runs made before the link model flew the ideal link: their keys stay valid for
        # --link-model ideal, and every other model (the default included) is a new run.
        d["link_model"] = self.link_model_spec
        if d["link_model"] == "ideal":
            del d["link_model"]
        d["eval"] = [EVAL_DAEMON_CONFIG, TRAINER_TIMEOUT_S, LOCKSTEP_TIMEOUT_MS]  # the harness too
        return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()[:16]


# -- --set parsing ---------------------------------------------------------------------------

def parse_value(text: str):
    """A scenario --set value: a TOML value (number, bool, string, array) or a bare string
    (sim_link's scenario loader checks it)."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def parse_set(item: str) -> tuple[str | None, str, object]:
    """``[LABEL:]dotted.key=VALUE`` -> (label or None, dotted key, value).

    Daemon keys (``section.key``, ``controller.<name>.<key>``) are parsed and
    checked by the config schema (dnacd.config.parse_override), so a typo or a
    bad value fails here, naming the key; ``scenario.<...>`` keys go to sim_link.
    """
    from dnacd.config import ConfigError, parse_override

    key, sep, value = item.partition("=")
    if not sep or not key:
        raise EvalError(f"--set {item!r}: expected [LABEL:]section.key=VALUE")
    label = None
    if ":" in key:
        label, key = key.split(":", 1)
    key = key.strip()
    if "." not in key:
        raise EvalError(f"--set {item!r}: key {key!r} must be dotted (controller.dnac.gamma_w, "
                        "scenario.autopilot.roll_p, watchdog.tracking_error_deg)")
    raw = parse_value(value.strip())
    if key.startswith("scenario."):
        return label, key, raw
    try:
        dotted, checked = parse_override(f"{key}={value}")
    except ConfigError as e:
        raise EvalError(f"--set {item!r}: {e}") from None
    # Keep the value as written when the schema's equals it (30 for a float key
    # stays 30): RunSpec.key() hashes it, and finished runs are found by that key.
    return label, dotted, raw if raw == checked else checked


def _put(d: dict, dotted: list[str], value) -> None:
    for k in dotted[:-1]:
        d = d.setdefault(k, {})
        if not isinstance(d, dict):
            raise EvalError(f"--set: {'.'.join(dotted)}: {k!r} is not a table")
    d[dotted[-1]] = value


def apply_set(v: Variant, dotted: str, value) -> None:
    """Apply one override to a variant: controller.<name>.<key> (only the
    variant's own controller), scenario.<...>, else a daemon config key."""
    parts = dotted.split(".")
    if parts[0] == "controller" and len(parts) == 3:
        if parts[1] == v.controller:
            v.params[parts[2]] = value
        return
    if parts[0] == "scenario":
        if len(parts) < 2:
            raise EvalError(f"--set {dotted}: expected scenario.<key>")
        _put(v.scenario, parts[1:], value)
        return
    if len(parts) != 2:
        raise EvalError(f"--set {dotted}: expected section.key, controller.<name>.<key> or scenario.<...>")
    v.daemon.setdefault(parts[0], {})[parts[1]] = value


def parse_label(name: str) -> tuple[str, str]:
    """A --controllers name -> (controller, base).

    ``dnac`` -> (dnac, pid); ``pid_i`` / ``pid_strong`` -> (none, that base);
    ``dnac+pid_i`` -> (dnac, pid_i). EvalError naming the bad part otherwise.
    """
    from dnacd.control import CONTROLLER_NAMES

    allowed = (f"allowed: {', '.join(CONTROLLER_NAMES + tuple(BUILTIN_VARIANTS))}, "
               f"<controller>+<base> with base in {', '.join(BASES)} (or LABEL=NAME)")
    b = BUILTIN_VARIANTS.get(name)
    if b is not None:
        return b["controller"], b["base"]
    ctrl, plus, base = name.partition("+")
    if ctrl not in CONTROLLER_NAMES:
        raise EvalError(f"--controllers: {ctrl!r} is not a controller; {allowed}")
    if plus and base not in BASES:
        raise EvalError(f"--controllers: {name!r}: base {base!r} is not one of {', '.join(BASES)}")
    return ctrl, (base if plus else "pid")


def apply_tuned(v: Variant, tuned: dict, backend: str) -> bool:
    """Give variant ``v`` its entry of a tuned file (:func:`dnacd.tools.tune.tunedfile.load`),
    if the file has its label: the entry's ``controller_params`` over v.params,
    its ``scenario`` overrides merged over v.scenario, its ``pid_scale``, and
    v.tuned = {label, file, sha256} (label: the entry flown). Without an entry
    of its own, an ablation (:data:`ABLATION_OF`) flies the entry of the
    controller it ablates on the same base (``dnac_outer+pid_i`` <- ``dnac+pid_i``),
    and any other controller on a tuned base flies its own defaults on the
    base's tuned gains (``dnac_paper+pid_i`` <- ``pid_i``). Returns whether an entry was used.
    EvalError when the entry is for another controller, base or backend
    (gains in ROSflight's torque unit differ from sim_link's)."""
    labels = tuned.get("labels", {})
    e, source = labels.get(v.label), v.label
    if e is None and v.controller in ABLATION_OF:
        # An ablation flies at the gains of the controller it ablates (DESIGN:
        # "the full controller against its own feedback-only ablation at the same gains").
        full = ABLATION_OF[v.controller]
        source = full if v.base == "pid" else f"{full}+{v.base}"
        e = labels.get(source)
        if e is not None and (e.get("controller") != full or e.get("base") != v.base):
            e = None
    if e is None and v.base != "pid" and v.controller != "none" and labels.get(v.base) is not None:
        # Not tuned itself, but on a tuned base: the base's tuned gains (as dnacd tune does).
        source, e = v.base, {**labels[v.base], "controller": v.controller, "controller_params": {}}
    if e is None:
        return False
    for k, mine in (("controller", v.controller if source == v.label else e.get("controller")),
                    ("base", v.base), ("backend", backend)):
        if e.get(k) != mine:
            raise EvalError(f"--tuned {tuned.get('file')}: label {v.label!r} was tuned with {k} "
                            f"{e.get(k)!r}, here it is {mine!r}")
    v.params.update(e.get("controller_params", {}))
    v.scenario = merge_tables(v.scenario, e.get("scenario", {}), "scenario")
    if "pid_scale" in e:
        v.pid_scale = e["pid_scale"]
    v.tuned = {"label": source, "file": tuned.get("file"), "sha256": tuned.get("sha256")}
    return True


def make_variants(controllers: str | list[str], sets: list[str] = (), *, backend: str = "python",
                  tuned: dict | None = None, scenario: str | None = None) -> list[Variant]:
    """Variants from ``--controllers`` (``NAME``, ``LABEL=NAME``; NAME a controller,
    a base flown alone such as ``pid_i``, or ``<controller>+<base>``) and
    ``--set`` overrides (``LABEL:`` prefix: that label only), for ``backend``
    (the base's overrides differ per autopilot). ``tuned``: a loaded tuned file;
    the labels it has fly its parameters (before ``--set``, which wins).
    ``scenario``: where the vehicle comes from for the bases' untuned gains
    (default quad_companion)."""
    if backend not in BACKENDS:
        raise EvalError(f"--autopilot {backend!r}: must be one of {', '.join(BACKENDS)}")
    # The scenario's vehicle sets the untuned gains (pid_i_gains, pid_ff's FF and filter, rosflight's unit).
    raw = scenario_table(scenario, {})[0] if scenario else None
    items = controllers.split(",") if isinstance(controllers, str) else list(controllers)
    out: list[Variant] = []
    for it in (i.strip() for i in items):
        if not it:
            continue
        label, sep, name = it.partition("=")
        if not sep:
            name = label
        ctrl, base = parse_label(name.strip())
        over, scale = base_overrides(base, backend, raw)
        v = Variant(label.strip(), ctrl, params=backend_params(ctrl, backend, raw), scenario=copy.deepcopy(over),
                    pid_scale=scale, base=base)
        if any(o.label == v.label for o in out):
            raise EvalError(f"--controllers: label {v.label!r} given twice")
        if tuned is not None:
            apply_tuned(v, tuned, backend)
        out.append(v)
    if not out:
        raise EvalError("--controllers: no controller given")
    labels = {v.label for v in out}
    for s in sets:
        label, dotted, value = parse_set(s)
        if label is not None and label not in labels:
            raise EvalError(f"--set {s!r}: label {label!r} is not in --controllers ({', '.join(sorted(labels))})")
        for v in out:
            if label is None or v.label == label:
                apply_set(v, dotted, value)
    return out


# -- generated files -------------------------------------------------------------------------

def to_toml(d: dict) -> str:
    """Serialize a run's scenario or daemon table (tomli_w); EvalError if it cannot."""
    import tomli_w

    try:
        return tomli_w.dumps(d)
    except (TypeError, ValueError) as e:
        raise EvalError(f"cannot write the run's TOML: {e}") from None


def merge_tables(base, over, where: str):
    """Deep-merge scenario overrides; list items addressed by index keys
    (sim_link.scenario.merge_tables, raising EvalError)."""
    from sim_link.scenario import merge_tables as merge

    return merge(base, over, where, EvalError, "scenario override ")


def pid_gains(raw: dict, scale: float) -> dict:
    """Roll/pitch attitude P and D of the scenario's autopilot (vehicle file +
    scenario [autopilot]) scaled in bandwidth: P * scale^2, D * scale."""
    from sim_link.physics import VehicleError, load_vehicle

    try:
        base = {**load_vehicle(raw.get("vehicle", "quad_companion")).autopilot, **raw.get("autopilot", {})}
    except VehicleError as e:
        raise EvalError(str(e)) from None
    return {f"{ax}_{g}": round(float(base[f"{ax}_{g}"]) * scale ** (2 if g == "p" else 1), 6)
            for ax in ("roll", "pitch") for g in ("p", "d")}


def scenario_table(scenario: str, overrides: dict, pid_scale: float | None = None) -> tuple[dict, dict]:
    """(raw scenario table with pid_scale and overrides merged, its trajectory
    table). Validated by sim_link's own parser; raises EvalError with its message."""
    from sim_link.scenario import ScenarioError, load_raw, parse_scenario

    try:
        raw, path = load_raw(scenario)  # its ``base`` (if any) resolved
    except (ScenarioError, OSError, tomllib.TOMLDecodeError) as e:
        raise EvalError(f"--scenario {scenario!r}: {e}") from None
    raw.setdefault("name", path.stem)
    if pid_scale is not None:
        raw = merge_tables(raw, {"autopilot": pid_gains(raw, pid_scale)}, "scenario")
    raw = merge_tables(raw, overrides, "scenario")
    try:
        parse_scenario(copy.deepcopy(raw), str(path))
    except ScenarioError as e:
        raise EvalError(f"scenario {scenario!r} with overrides {overrides}: {e}") from None
    return raw, raw.get("trajectory", {})


def daemon_table(spec: RunSpec, endpoint: str, socket_path: str) -> dict:
    """The daemon's config for one run (see EVAL_DAEMON_CONFIG for the why)."""
    v = spec.variant
    d = copy.deepcopy(EVAL_DAEMON_CONFIG)
    d["link"] = {"endpoint": endpoint}
    if spec.backend == "rosflight":
        # ROSflight: MAVLink 1 + its dialect, component 250, streams at its 400 Hz IMU rate.
        d["link"].update(ROSFLIGHT_LINK)
        d["streams"] = dict(ROSFLIGHT_STREAMS)
    d["control"] = {"socket_path": socket_path, "socket_mode": "0600"}
    # The run's own state directory (signing timestamp, learned weights): runs never share one.
    d["runtime"] = {"state_dir": str(Path(socket_path).parent)}
    d["controller"].update({"name": v.controller, "seed": int(spec.seed)})
    for sec, kv in v.daemon.items():
        d.setdefault(sec, {}).update(kv)
    params = dict(v.params)
    if v.controller in TRAINER_CONTROLLERS:
        params.setdefault("trainer_timeout_s", TRAINER_TIMEOUT_S)
    if params:
        d["controller"][v.controller] = params
    return d


# -- one run ---------------------------------------------------------------------------------

def run_dir(out: str | Path, spec: RunSpec) -> Path:
    name = Path(spec.scenario).stem if spec.scenario.endswith(".toml") else spec.scenario
    if spec.backend != "python":
        name += f"@{spec.backend}"
    return Path(out) / "runs" / name / spec.variant.label / f"seed{spec.seed}"


def load_done(rdir: Path, spec: RunSpec) -> dict | None:
    """The finished record in rdir if it was made by this exact spec, else None.
    The spec names the link model's step-time record, not its content: a run
    that flew a record since re-recorded (its ``link_model.record_sha256``
    differs from the file's now) is not finished. Records from before the
    field existed carry none and are kept."""
    p = rdir / "metrics.json"
    try:
        rec = json.loads(p.read_text())
    except (OSError, ValueError):
        return None
    if rec.get("spec_key") != spec.key() or not rec.get("ok"):
        return None
    flown = (rec.get("link_model") or {}).get("record_sha256")
    if flown is not None and flown != _record_sha256(spec.link_model_spec):
        return None
    return rec


@functools.lru_cache(maxsize=64)
def _record_sha256(spec_text: str) -> str | None:
    from sim_link.linkmodel import record_sha256

    return record_sha256(spec_text)


def _read_ready(proc: subprocess.Popen, timeout_s: float) -> str:
    """Wait for sim_link's READY line; returns the bound endpoint."""
    box: list = []

    def reader() -> None:
        for line in proc.stdout:
            box.append(line)
            if line.startswith("SIM_LINK READY "):
                return

    th = threading.Thread(target=reader, daemon=True)
    th.start()
    th.join(timeout_s)
    for line in box:
        if line.startswith("SIM_LINK READY "):
            return line.split(" ", 2)[2].strip()
    raise EvalError(f"sim_link not READY within {timeout_s} s (rc {proc.poll()})")


def _stop_proc(p: subprocess.Popen | None, timeout_s: float = 10.0) -> None:
    if p is None or p.poll() is not None:
        return
    p.send_signal(signal.SIGTERM)
    try:
        p.wait(timeout_s)
    except subprocess.TimeoutExpired:
        p.kill()
        p.wait()


def _status(sock: str) -> dict | None:
    from dnacd.service.ctlsock import request

    try:
        r = request(sock, {"cmd": "status"}, timeout_s=2.0)
    except Exception:
        return None
    return r.get("status") if r.get("ok") else None


def run_one(spec: RunSpec, out: str | Path, *, wall_timeout_s: float | None = None) -> dict:
    """Fly one run (or return its finished record); returns the record.

    The record holds the spec, every metric of :func:`metrics.compute`, the
    vehicle's summary and the daemon's last status figures. Raises EvalError
    when a process fails (its stderr tail in the message); the run directory
    keeps the logs and no metrics.json.
    """
    rdir = run_dir(out, spec)
    done = load_done(rdir, spec)
    if done is not None:
        done["skipped"] = True
        return done
    if rdir.exists():
        shutil.rmtree(rdir)
    rdir.mkdir(parents=True)
    raw, traj = scenario_table(spec.scenario, spec.variant.scenario, spec.variant.pid_scale)
    duration = float(spec.duration_s if spec.duration_s is not None else raw.get("duration_s", 60.0))
    (rdir / "scenario.toml").write_text(to_toml(raw))
    if wall_timeout_s is None:
        wall_timeout_s = 300.0 + 20.0 * duration
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    tmp = tempfile.mkdtemp(prefix="dnacd-eval-")  # short path: AF_UNIX paths are limited to 108 bytes
    sock = os.path.join(tmp, "d.sock")
    sim = dnacd = None
    t0 = time.monotonic()
    try:
        cmd = [sys.executable, "-m", "sim_link", "--scenario", str(rdir / "scenario.toml"),
               "--link", "udpin:127.0.0.1:0", "--lockstep", "--lockstep-timeout-ms", str(LOCKSTEP_TIMEOUT_MS),
               "--duration", repr(duration), "--seed", str(spec.seed), "--truth", str(rdir / "truth.csv"),
               "--progress-s", "1e9"]
        for f in spec.faults:
            cmd += ["--fault", f]
        cmd += ["--link-model", spec.link_model_spec]
        if spec.backend != "python":
            cmd += ["--autopilot", spec.backend]
        sim_err = open(rdir / "sim_link.stderr", "w")
        sim = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=sim_err, text=True, env=env)
        endpoint = _read_ready(sim, 60.0)
        port = endpoint.rsplit(":", 1)[1]
        cfg = daemon_table(spec, f"udpout:127.0.0.1:{port}", sock)
        (rdir / "dnacd.toml").write_text(to_toml(cfg))
        d_err = open(rdir / "dnacd.stderr", "w")
        dnacd = subprocess.Popen([sys.executable, "-m", "dnacd", "run", "--config", str(rdir / "dnacd.toml")],
                                 stdout=subprocess.DEVNULL, stderr=d_err, env=env)
        status = None
        out_lines: list[str] = []
        th = threading.Thread(target=lambda: out_lines.extend(sim.stdout), daemon=True)
        th.start()
        deadline = t0 + wall_timeout_s
        last_steps, last_change = -1, time.monotonic()
        while sim.poll() is None:
            if dnacd.poll() is not None:
                raise EvalError(f"dnacd exited early (rc {dnacd.returncode}): {_tail(rdir / 'dnacd.stderr')}")
            if time.monotonic() > deadline:
                raise EvalError(f"run exceeded {wall_timeout_s:.0f} s wall time")
            s = _status(sock)
            if s is not None and sim.poll() is None:
                status = s
                steps = s.get("loop", {}).get("steps", 0)
                if steps != last_steps:
                    last_steps, last_change = steps, time.monotonic()
            if time.monotonic() - last_change > STALL_S:
                # The loop is not advancing (e.g. the daemon stopped answering and the
                # vehicle waits a lockstep timeout per tick): fail now, not in an hour.
                raise EvalError(f"no control step for {STALL_S:.0f} s (daemon at {last_steps} steps): "
                                f"{_tail(rdir / 'dnacd.stderr')}")
            time.sleep(0.5)
        th.join(5.0)
        summary = next((json.loads(l[len("SIM_LINK SUMMARY "):]) for l in out_lines
                        if l.startswith("SIM_LINK SUMMARY ")), None)
        lost = (summary or {}).get("vehicle_lost")
        if lost:
            # Kept for the report (no metrics: the flight ended); a rerun flies it again.
            (rdir / "lost.json").write_text(json.dumps({
                "scenario": raw.get("name", spec.scenario), "controller": spec.variant.label,
                "controller_name": spec.variant.controller, "seed": spec.seed, "backend": spec.backend,
                "spec_key": spec.key(), "faults": list(spec.faults), "vehicle_lost": lost,
                "would_have_crashed": summary.get("would_have_crashed"),
                "cuts": (status or {}).get("watchdog", {}).get("cuts", {})}, indent=1, default=str))
            raise VehicleLost(f"vehicle lost at t = {lost.get('t_s')} s (sim): {lost.get('reason')}")
        if sim.returncode != 0:
            raise EvalError(f"sim_link rc {sim.returncode}: {_tail(rdir / 'sim_link.stderr')}")
        if summary is None:
            raise EvalError("sim_link printed no SUMMARY line")
        final = _status(sock) or status
        from dnacd.service.ctlsock import request
        try:
            request(sock, {"cmd": "stop"}, timeout_s=5.0)
            dnacd.wait(15.0)
        except Exception:
            _stop_proc(dnacd)
    finally:
        _stop_proc(sim)
        _stop_proc(dnacd)
        shutil.rmtree(tmp, ignore_errors=True)
    wall = time.monotonic() - t0
    from sim_link.truth import read_truth

    cols = read_truth(rdir / "truth.csv")
    authority = float(spec.variant.daemon.get("controller", {}).get("authority", 0.2))
    lap = traj.get("period_s") if traj.get("type", "hover") != "hover" else None
    m = metrics.compute(cols, warmup_s=spec.warmup_s, authority=authority, lap_s=lap)
    st = status or {}
    fin = final or {}
    rec = {
        "scenario": raw.get("name", spec.scenario), "controller": spec.variant.label,
        "controller_name": spec.variant.controller, "seed": spec.seed, "duration_s": duration,
        "backend": spec.backend,
        "warmup_s": spec.warmup_s, **{k: v for k, v in m.items()},
        "lockstep_timeouts": summary.get("lockstep_timeouts"),
        # A crash limit crossed (sim_link.core.CrashLimits; the flight went on): {t_s, reason} or None.
        "would_have_crashed": summary.get("would_have_crashed"),
        "offsets_accepted": summary.get("offsets_accepted"), "ticks": summary.get("ticks"),
        # The link timing flown (sim_link's summary): sample -> applied delay in ms and control periods.
        "link_model_spec": spec.link_model_spec, "link_model": summary.get("link_model"),
        **link_delay_fields(summary.get("link_model")),
        # Cuts during the flight (flight_daemon_cuts: the final status, without what the
        # silent link after the end adds), with the firmware's own oscillation-guard
        # trips (rosflight backend).
        "cuts": flight_cuts(flight_daemon_cuts(st.get("watchdog", {}).get("cuts", {}),
                                               (final or {}).get("watchdog", {}).get("cuts")), summary),
        # The firmware's account of the offsets (rosflight backend; None on the Python autopilot).
        "fw_offset": fw_offset_fields(summary),
        # How close the flight came to each watchdog rule (docs/watchdog.md), same status.
        "watchdog_peaks": st.get("watchdog", {}).get("peaks", {}),
        "watchdog_latched": st.get("watchdog", {}).get("latched"),
        "trainer_cycles": fin.get("trainer", {}).get("cycles"),
        "daemon_latency_us": fin.get("loop", {}).get("latency_us"),
        "wall_s": round(wall, 2),
        "base": spec.variant.base, "tuned": spec.variant.tuned,
        "params": spec.variant.params, "scenario_overrides": spec.variant.scenario,
        "pid_scale": spec.variant.pid_scale, "autopilot_gains": pid_gains(raw, 1.0),
        "vehicle_sha256": _vehicle_sha(raw),
        "daemon_overrides": spec.variant.daemon, "faults": list(spec.faults),
        "run_dir": str(rdir.relative_to(Path(out))), "spec_key": spec.key(), "ok": True,
    }
    tmp_p = rdir / "metrics.json.tmp"
    tmp_p.write_text(json.dumps(rec, indent=1, default=_jsonable))
    os.replace(tmp_p, rdir / "metrics.json")
    return rec


FW_GUARD_CUT = "fw_osc_guard"  # the cuts key of the firmware's oscillation-guard trips


SILENT_LINK_CUTS = ("attitude_stale", "heartbeat_lost")  # the wall-clock rules: they fire on a link gone quiet


def flight_daemon_cuts(polled: dict, final: dict | None) -> dict:
    """The daemon's cuts {reason: count} in a flight, from the last status
    polled while sim_link ran (every 0.5 s of wall time) and the final one, read
    just after sim_link ended. The final status has every cut of the flight,
    also one after the last poll (in lockstep a short flight may end between
    two polls: the first poll then saw none of its cuts, and two runs of the
    same flight disagreed on them); but after the end the link is silent, and
    the wall-clock rules (SILENT_LINK_CUTS) may cut on that, which is not a
    result. So: the final counts, except that a wall-clock rule keeps its count
    of the last poll (the evaluation's daemon config sets their timeouts to
    10 s and 60 s, far beyond any stall the runner lets a flight have; the
    FCU-time rules are judged per sample and cannot fire on a silent link).
    Without a final status, the polled one."""
    if final is None:
        return dict(polled or {})
    out = {k: v for k, v in final.items() if k not in SILENT_LINK_CUTS}
    for k in SILENT_LINK_CUTS:
        n = (polled or {}).get(k, 0)
        if n:
            out[k] = n
    return out


def flight_cuts(daemon_cuts: dict, summary: dict) -> dict:
    """A flight's cuts {reason: count}: the daemon watchdog's, and on the
    rosflight backend the firmware's oscillation-guard trips (sim_link's
    ``fw_osc_trips``) as FW_GUARD_CUT. The guard latches the offset off for the
    rest of the flight, so a flight it tripped in flew the PID alone from then
    on: every consumer of ``cuts`` (the tuner's judge, what to fly, the delay
    sweep) must see it as the cut it is."""
    cuts = dict(daemon_cuts or {})
    trips = summary.get("fw_osc_trips")
    if trips:
        cuts[FW_GUARD_CUT] = int(trips)
    return cuts


def fw_offset_fields(summary: dict) -> dict | None:
    """The firmware's OFFSET_STATUS account of the flight from sim_link's
    summary (None when the backend has none): the share of armed steps the
    offset was applied, the guard's trips and the gate at the end."""
    if "fw_gated" not in summary:  # the Python autopilot
        return None
    return {k: summary.get(f"fw_{k}") for k in ("applied_share", "osc_trips", "gated", "steps_armed",
                                                "steps_applied", "rejected_stale", "rejected_replay")}


def link_delay_fields(lm: dict | None) -> dict:
    """The record's flat link-delay figures from sim_link's summary ``link_model``
    (None where no offset was applied)."""
    d = (lm or {}).get("delay") or {}
    return {f"link_delay_{k}": d.get(k) for k in ("ms_p50", "ms_p99", "periods_p50", "periods_p99")}


def _vehicle_sha(raw: dict) -> str:
    """sha256 of the vehicle file flown (a report can tell mixed versions apart)."""
    from sim_link.physics import VEHICLES_DIR

    name = raw.get("vehicle", "quad_companion")
    p = Path(name) if name.endswith(".toml") else VEHICLES_DIR / f"{name}.toml"
    try:
        return hashlib.sha256(p.read_bytes()).hexdigest()[:16]
    except OSError:
        return ""


def _jsonable(v):
    if isinstance(v, float) and not math.isfinite(v):
        return str(v)
    return str(v)


def _tail(p: Path, n: int = 800) -> str:
    try:
        return p.read_text()[-n:].strip()
    except OSError:
        return "(no stderr)"


# -- campaigns -------------------------------------------------------------------------------

class Progress:
    """A one-line progress report on stderr (rewritten in place on a TTY)."""

    def __init__(self, total: int, stream=None) -> None:
        self.total = total
        self.done = self.failed = self.skipped = 0
        self.t0 = time.monotonic()
        self.stream = stream or sys.stderr
        self.tty = getattr(self.stream, "isatty", lambda: False)()
        self.lock = threading.Lock()

    def update(self, *, ok: bool, skipped: bool, label: str) -> None:
        with self.lock:
            self.done += 1
            self.failed += 0 if ok else 1
            self.skipped += 1 if skipped else 0
            el = time.monotonic() - self.t0
            ran = self.done - self.skipped
            left = self.total - self.done
            eta = el / ran * left if ran else float("nan")
            width = 24
            fill = int(width * self.done / max(1, self.total))
            line = (f"eval [{'#' * fill}{'.' * (width - fill)}] {self.done}/{self.total} "
                    f"({self.skipped} kept, {self.failed} failed) {el:.0f} s elapsed, eta {eta:.0f} s  {label}")
            self.stream.write(("\r" + line + " " * 8) if self.tty else line + "\n")
            if self.tty and self.done == self.total:
                self.stream.write("\n")
            self.stream.flush()


def run_campaign(specs: list[RunSpec], out: str | Path, *, jobs: int | None = None,
                 progress: bool = True) -> tuple[list[dict], list[tuple[RunSpec, str]]]:
    """Run every spec (finished ones are kept), ``jobs`` at a time (default:
    the number of cores). Returns (records in spec order, [(spec, error)])."""
    jobs = max(1, int(jobs or os.cpu_count() or 1))
    prog = Progress(len(specs)) if progress else None
    results: dict[int, dict] = {}
    errors: list[tuple[RunSpec, str]] = []

    def one(i: int, s: RunSpec):
        try:
            rec = run_one(s, out)
            results[i] = rec
            ok, skipped = True, bool(rec.get("skipped"))
        except Exception as e:  # one failed run does not stop the campaign
            errors.append((s, f"{type(e).__name__}: {e}"))
            ok, skipped = False, False
        if prog:
            prog.update(ok=ok, skipped=skipped, label=f"{Path(s.scenario).stem}/{s.variant.label}/seed{s.seed}")

    with cf.ThreadPoolExecutor(max_workers=jobs) as ex:
        list(ex.map(lambda a: one(*a), enumerate(specs)))
    return [results[i] for i in sorted(results)], errors


def build_specs(scenario: str, variants: list[Variant], seeds: list[int], *, duration_s: float | None = None,
                warmup_s: float = DEFAULT_WARMUP_S, faults: tuple = (), backend: str = "python",
                link_model: str | None = None) -> list[RunSpec]:
    """Every (variant, seed) of one scenario; seeds interleaved so partial
    campaigns already cover every controller. link_model: sim_link's
    --link-model (None: its default); a bad spec raises EvalError naming it."""
    if backend not in BACKENDS:
        raise EvalError(f"--autopilot {backend!r}: must be one of {', '.join(BACKENDS)}")
    if link_model is not None:
        check_link_model(link_model)
    return [RunSpec(scenario, v, s, duration_s, warmup_s, tuple(faults), backend, link_model)
            for s in seeds for v in variants]


def check_link_model(text: str) -> str:
    """A --link-model spec, checked by sim_link's own parser (EvalError with its message)."""
    from sim_link.linkmodel import LinkModel, LinkModelError, parse_spec

    try:
        LinkModel(parse_spec(text), 0, 4000)  # parses and loads its compute record
    except LinkModelError as e:
        raise EvalError(str(e)) from None
    return text
