"""Search spaces of ``dnacd tune``: declared once per controller (docs/eval.md, "Tuning").

Contract: :data:`SPACES` maps a space name (a controller name, or ``pid_i``
for the autopilot's own gains) to a tuple of :class:`Dim`; adding a
controller's space is one entry. :func:`space_for` gives the dims a label
tunes on a backend; :func:`flight_variant` turns a label and the values of
its dims into the eval Variant that flies them (controller keys into
``[controller.<name>]``, autopilot gains into scenario overrides). Pure: no
optuna, no ray, no processes.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, replace

from dnacd.tools.eval import runner


@dataclass(frozen=True)
class Dim:
    """One tuned parameter: name (the controller's key for kind "controller"),
    initial bounds [lo, hi] in ``unit``, log (sampled uniformly in log10) or
    linear, hard limits the bracket rule never widens past (None: none; log
    dims also stay > 0), the backends it exists on, and what it is."""

    name: str
    lo: float
    hi: float
    log: bool
    unit: str
    doc: str
    kind: str = "controller"  # "controller": a [controller.<name>] key; "pid": an autopilot gain
    hard: tuple = (None, None)
    backends: tuple = runner.BACKENDS
    # How the bounds move with the airframe (:func:`vehicle_factors`): "g" x the
    # vehicle's control effectiveness over quad_companion's, "inv_g" x its inverse
    # (a gain in normalized torque), "tau_m" x its motor lag ratio, None fixed.
    per_vehicle: str | None = None


# The shared DNAC outer/feedback/learning dims (dnac and its variants).
DNAC_DIMS = (
    Dim("gamma_w", 1.0, 1000.0, True, "1/s^2", "outer-layer learning gain Gamma_W (paper 10)"),
    Dim("K", 1.0, 100.0, True, "1/s", "feedback gain K of -K e (paper 10)"),
    Dim("g_hat", 10.0, 1000.0, True, "(rad/s) per normalized torque", "control effectiveness g_hat (paper 100)",
        per_vehicle="g"),
    Dim("lr", 1e-4, 1e-1, True, "1", "inner-layer Adam learning rate (default 1e-3)", hard=(None, 1.0)),
)

SPACES: dict[str, tuple[Dim, ...]] = {
    # The autopilot's roll/pitch attitude PID (controller none): integral gain,
    # integrator clamp, and a bandwidth scale s on the vehicle file's P and D
    # (P x s^2, D x s: the damping ratio kept; the overshoot rule checks it).
    # Gains in sim_link's unit; the rosflight backend gets them x 2.828 in
    # ROSflight's (runner.rosflight_torque_ratio: from the vehicle file) and has no clamp to tune.
    "pid_i": (
        Dim("ki", 0.1, 10.0, True, "normalized torque per (rad s)", "roll/pitch attitude integral gain I", kind="pid"),
        Dim("i_limit", 0.03, 0.3, False, "normalized torque", "|I contribution| clamp", kind="pid",
            hard=(0.0, 1.0), backends=("python",)),
        Dim("scale", 0.75, 2.5, False, "1", "bandwidth scale of P (x s^2) and D (x s)", kind="pid", hard=(0.1, None)),
    ),
    # The modern attitude loop pid_ff (controller none, runner.pid_ff_overrides): P, I,
    # D, FF, the D-term low-pass and the I clamp, each independent (no bandwidth scale
    # coupling). One value for roll and pitch: quad_companion is symmetric (Ixx = Iyy,
    # the same arm on both axes), so per-axis dims would only double the space; the
    # autopilot keeps per-axis keys. The reach: DNAC-2 tuned flies an equivalent
    # P = K Lambda / g_hat = 3.9 and D = (K + Lambda) / g_hat = 0.45 on top of
    # pid_i's tuned 1.08 / 0.104 (issue 22), so P reaches 8 and D 1.0 (log dims).
    # Gains in sim_link's unit; on the rosflight backend P, I, D are flown x 2.828
    # as PID_{ROLL,PITCH}_ANG_{P,I,D}, and FF, the filter and the clamp do not exist
    # (the firmware's angle loop has none of them: docs/eval.md "pid_ff").
    "pid_ff": (
        Dim("p", 0.2, 8.0, True, "normalized torque per rad", "roll/pitch attitude P", kind="pid",
            per_vehicle="inv_g"),
        Dim("ki", 0.1, 10.0, True, "normalized torque per (rad s)", "roll/pitch attitude integral gain I",
            kind="pid", per_vehicle="inv_g"),
        Dim("d", 0.03, 1.0, True, "normalized torque per (rad/s)", "roll/pitch rate damping D", kind="pid",
            per_vehicle="inv_g"),
        Dim("ff", 0.0, 1.0, False, "normalized torque per (rad/s)", "roll/pitch target-rate feed-forward FF",
            kind="pid", hard=(0.0, None), backends=("python",), per_vehicle="inv_g"),
        # Hard top: 125 Hz, the Nyquist frequency of sim_link's 250 Hz loop (a cutoff above it barely filters).
        Dim("d_lpf_hz", 5.0, 120.0, True, "Hz", "D-term low-pass cutoff", kind="pid", hard=(None, 125.0),
            backends=("python",)),
        Dim("i_limit", 0.03, 0.3, False, "normalized torque", "|I contribution| clamp", kind="pid",
            hard=(0.0, 1.0), backends=("python",)),
    ),
    # Q = I of A^T P + P A = -Q is not a dim: Q = q I scales P, hence the update, by q,
    # which Gamma already covers.
    "mrac": (
        Dim("gamma", 0.2, 200.0, True, "normalized torque per (rad s) per unit feature", "adaptation gain Gamma",
            per_vehicle="inv_g"),
        Dim("omega_rm", 4.0, 30.0, True, "rad/s", "reference-model natural frequency"),
        Dim("zeta_rm", 0.5, 1.5, False, "1", "reference-model damping ratio", hard=(0.05, None)),
    ),
    "dmrac": (
        Dim("gamma", 0.2, 200.0, True, "normalized torque per (rad s) per unit feature", "adaptation gain Gamma",
            per_vehicle="inv_g"),
        Dim("lr", 1e-4, 1e-1, True, "1", "DNN Adam learning rate (default 1e-3)", hard=(None, 1.0)),
    ),
    "dnac": DNAC_DIMS,
    # dnac with outer-layer anti-windup: dnac's keys (aw_mode stays at its default, freeze).
    "dnac_aw": DNAC_DIMS,
    # DNAC-2 (filtered error r = e_dot + Lambda e): its own keys and units, each range
    # two decades around its default (dnacd/control/params.py DNAC2Params).
    "dnac2": (
        Dim("gamma_w", 0.25, 250.0, True, "1/s^2", "outer-layer gain Gamma_W (default 2.5)"),
        Dim("K", 0.5, 50.0, True, "1/s", "feedback gain K of -K r (default 5)"),
        Dim("g_hat", 25.0, 2500.0, True, "(rad/s^2) per normalized torque", "control effectiveness (default 250)",
            per_vehicle="g"),
        Dim("Lambda", 0.5, 50.0, True, "1/s", "Lambda of r = e_dot + Lambda e (default 5)"),
        Dim("lr", 1e-4, 1e-1, True, "1", "inner-layer Adam learning rate (default 1e-3)", hard=(None, 1.0)),
    ),
    # The disturbance observers (dnacd/control/params.py INDIParams, L1Params): each range two
    # decades around its default derived from the vehicle file (share: 0.1 to the full
    # inversion). A g_hat far above the truth stiffens the autopilot's loop by g_hat / G
    # (dnacd/control/indi.py): such trials oscillate and the tuner's rules reject them.
    "indi": (
        Dim("g_hat", 25.46, 2546.0, True, "(rad/s^2) per normalized torque", "control effectiveness G (default 254.6)",
            per_vehicle="g"),
        Dim("cutoff_hz", 1.0, 100.0, True, "Hz", "corner of each stage of the filter H (default 10)"),
        Dim("actuator_tau_s", 0.003, 0.3, True, "s", "actuator model's time constant (default 0.03)",
            hard=(None, 1.0), per_vehicle="tau_m"),
        Dim("share", 0.1, 1.0, False, "1", "share of the estimate cancelled (default 1)", hard=(0.0, 1.0)),
    ),
    "l1": (
        Dim("g_hat", 25.46, 2546.0, True, "(rad/s^2) per normalized torque", "control effectiveness G (default 254.6)",
            per_vehicle="g"),
        Dim("omega_c", 2.0, 200.0, True, "rad/s", "bandwidth of the low-pass C(s) (default 20)"),
        Dim("a_s", 1.0, 100.0, True, "1/s", "predictor pole, A_s = -a_s (default 10)", hard=(None, 100.0)),
    ),
}


class TuneError(ValueError):
    """A bad tuning request (names the option and value)."""


def space_name(controller: str, base: str) -> str:
    """The space a (controller, base) label tunes: the controller's, or ``pid_i``
    / ``pid_ff`` for that base flown alone. TuneError when there is nothing to tune."""
    if controller == "none":
        if base in ("pid_i", "pid_ff"):
            return base
        raise TuneError(f"--controllers: {'none' if base == 'pid' else base!r} has nothing to tune "
                        "(tunable: pid_i, pid_ff and the adaptive controllers)")
    if controller not in SPACES:
        raise TuneError(f"--controllers: controller {controller!r} has no search space in "
                        f"dnacd/tools/tune/spaces.py SPACES (have: {', '.join(SPACES)})")
    return controller


def vehicle_factors(raw: dict | None = None) -> dict:
    """How far the scenario table ``raw``'s vehicle (default quad_companion) moves
    the per-vehicle dims' bounds: {"g": its roll control effectiveness torque
    unit / Ixx [rad/s^2 per normalized torque] over quad_companion's 254.6,
    "inv_g": the inverse, "tau_m": its motor lag over quad_companion's 0.03 s}.
    All 1.0 on quad_companion: the spaces above are written for it. Why: a
    250-class racer has 6.8x the effectiveness, so its gains in normalized
    torque are 6.8x smaller and its g_hat 6.8x larger, outside ranges of two
    decades centred on quad_companion's (the racer's truth, 1732, lies above
    DNAC's g_hat range)."""
    from sim_link.physics import VehicleError, load_vehicle

    try:
        ref = load_vehicle("quad_companion")
        vp = load_vehicle((raw or {}).get("vehicle", "quad_companion"))
    except VehicleError as e:
        raise TuneError(str(e)) from None
    g = (vp.torque_scale_nm[0] / vp.inertia_kgm2[0]) / (ref.torque_scale_nm[0] / ref.inertia_kgm2[0])
    return {"g": g, "inv_g": 1.0 / g, "tau_m": vp.motor_time_constant_s / ref.motor_time_constant_s}


def _moved(d: Dim, factors: dict) -> Dim:
    f = factors.get(d.per_vehicle, 1.0) if d.per_vehicle else 1.0
    if f == 1.0:
        return d  # bit-identical bounds on quad_companion: its studies' configs stay the same
    sig = lambda x: float(f"{x * f:.4g}")  # noqa: E731 (4 figures: bounds a reader can check)
    hard = tuple(h if h in (None, 0.0) or d.per_vehicle == "tau_m" else sig(h) for h in d.hard)
    return replace(d, lo=sig(d.lo), hi=sig(d.hi), hard=hard,
                   doc=f"{d.doc}; bounds x {f:.3g} for the vehicle ({d.per_vehicle})")


def space_for(controller: str, base: str, backend: str, raw: dict | None = None) -> tuple[Dim, ...]:
    """The dims label (controller, base) tunes on ``backend``, their bounds moved
    to the scenario table ``raw``'s vehicle (:func:`vehicle_factors`; None:
    quad_companion, the bounds as written)."""
    dims = tuple(d for d in SPACES[space_name(controller, base)] if backend in d.backends)
    if raw is None:
        return dims
    factors = vehicle_factors(raw)
    return tuple(_moved(d, factors) for d in dims)


def pid_overrides(values: dict, backend: str, raw: dict) -> dict:
    """Scenario overrides for the pid dims' values (``ki``, ``i_limit``,
    ``scale``): python: [autopilot] roll/pitch P, I, D and integrator_limit;
    rosflight: [autopilot] rosflight_params PID_{ROLL,PITCH}_ANG_{P,I,D}
    (I x runner.rosflight_torque_ratio(raw), the vehicle's; P, D scaled from its [rosflight]).
    The pid_ff space's values (``p`` among them): :func:`pid_ff_values_overrides`."""
    if "p" in values:
        return pid_ff_values_overrides(values, backend, raw)
    s = float(values.get("scale", 1.0))
    ki = float(values["ki"])
    if backend == "python":
        ap = runner.pid_gains(raw, s)
        ap.update({"roll_i": ki, "pitch_i": ki})
        if "i_limit" in values:
            ap["integrator_limit"] = float(values["i_limit"])
        return {"autopilot": ap}
    fw = runner.rosflight_pid_gains(raw, s)
    k = round(ki * runner.rosflight_torque_ratio(raw), 6)
    fw.update({"PID_ROLL_ANG_I": k, "PID_PITCH_ANG_I": k})
    return {"autopilot": {"rosflight_params": fw}}


def pid_ff_values_overrides(values: dict, backend: str, raw: dict | None = None) -> dict:
    """Scenario overrides for the pid_ff space's values (``p``, ``ki``, ``d``,
    and on python ``ff``, ``d_lpf_hz``, ``i_limit``), each flown on roll and
    pitch alike. python: [autopilot] roll/pitch _p, _i, _d, _ff, _d_lpf_hz and
    integrator_limit; rosflight: rosflight_params PID_{ROLL,PITCH}_ANG_{P,I,D}
    = the value x runner.rosflight_torque_ratio(raw) (the same physical gain on
    the scenario table ``raw``'s vehicle; None: quad_companion)."""
    if backend == "python":
        keys = {"p": "p", "ki": "i", "d": "d", "ff": "ff", "d_lpf_hz": "d_lpf_hz"}
        ap = {f"{ax}_{k}": float(values[n]) for n, k in keys.items() if n in values for ax in ("roll", "pitch")}
        if "i_limit" in values:
            ap["integrator_limit"] = float(values["i_limit"])
        return {"autopilot": ap}
    ratio = runner.rosflight_torque_ratio(raw)
    fw = {f"PID_{ax}_ANG_{g}": round(float(values[n]) * ratio, 6)
          for n, g in (("p", "P"), ("ki", "I"), ("d", "D")) for ax in ("ROLL", "PITCH")}
    return {"autopilot": {"rosflight_params": fw}}


def base_variant(label: str, backend: str, scenario: str, tuned: dict | None) -> tuple[runner.Variant, bool]:
    """The eval Variant of ``label`` before its own dims: its base's overrides,
    and, when ``tuned`` (a loaded tuned file) has an entry for the base's label
    (``pid_i``), that entry's tuned gains. Returns (variant, base gains tuned)."""
    v = runner.make_variants(label, backend=backend, scenario=scenario)[0]
    entry = (tuned or {}).get("labels", {}).get(v.base) if v.base != "pid" and v.controller != "none" else None
    if entry is None:
        return v, False
    if entry.get("backend") != backend:
        raise TuneError(f"--tuned: base {v.base!r} was tuned on the {entry.get('backend')} backend, "
                        f"here it is {backend}")
    v.scenario = runner.merge_tables(v.scenario, entry.get("scenario", {}), "scenario")
    if "pid_scale" in entry:
        v.pid_scale = entry["pid_scale"]
    return v, True


def flight_variant(base: runner.Variant, dims: tuple[Dim, ...], values: dict, backend: str,
                   raw: dict) -> runner.Variant:
    """``base`` with ``values`` (dim name -> value) applied: controller dims as
    ``[controller.<name>]`` keys, pid dims as scenario overrides. Raises
    TuneError naming a value the dims do not declare."""
    unknown = set(values) - {d.name for d in dims}
    if unknown:
        raise TuneError(f"values {sorted(unknown)} are not dims of {base.label!r}")
    v = copy.deepcopy(base)
    pid = {d.name: values[d.name] for d in dims if d.kind == "pid"}
    for d in dims:
        if d.kind == "controller":
            v.params[d.name] = float(values[d.name])
    if pid:
        v.scenario = runner.merge_tables(v.scenario, pid_overrides(pid, backend, raw), "scenario")
        v.pid_scale = None  # P and D are explicit now
    return v
