"""One trial's flights and its verdict (docs/eval.md, "Tuning").

Contract: :func:`trial_specs` lists the flights of one trial (the tuning
seeds on the scenario, one step test, and one delay-margin flight: the first
tuning seed at twice the link's nominal sample -> applied delay,
:func:`margin_fault`); :func:`fly` flies one of them
through :func:`dnacd.tools.eval.runner.run_one` (sim_link lockstep + the real
daemon, exactly as ``dnacd eval``) and returns a small picklable summary;
:func:`judge` turns a trial's summaries into (objective, feasible, reasons)
with the one robustness rule every controller gets. ``judge`` and
:func:`overshoot` are pure.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field
from pathlib import Path

from dnacd.tools.eval import runner

# The robustness rule (the same for every controller):
OVERSHOOT_MAX = 0.10      # step test: roll error overshoot past zero / initial error
SATURATION_MAX_PCT = 5.0  # share of flight time the added torque sits at its authority limit [%]
STEP_RAD = 0.2            # step test: initial roll [rad], hover, no disturbance
STEP_DURATION_S = 3.0     # step test length [s sim]
STEP_SCENARIO = "hover"
# Backends the step test is flown on: both. (On rosflight it needs sim_link's jig
# to calibrate the accelerometer level and then hold the vehicle at the tilted
# pose until the firmware's estimate is there: sim_link/backend_rosflight.py.
# Before that the test was skipped there, and the firmware's tuned pid_ff
# overshot 52 % from the 0.2 rad upset.)
STEP_BACKENDS = ("python", "rosflight")
PENALTY_DEG = 90.0        # objective told to the sampler for a trial whose flight failed [deg]
# The delay margin: the first tuning seed flown again with the link's nominal
# sample -> applied delay doubled (an rx latency fault of the nominal delay on
# top of the link model); infeasible when that flight is cut, loses the vehicle,
# or its attitude L2 exceeds MARGIN_ERROR_RATIO x the same seed's nominal one.
MARGIN_DELAY_FACTOR = 2.0
MARGIN_ERROR_RATIO = 1.5
MARGIN_SUFFIX = "@delay2x"

# Tuning seeds start here; evaluation flies seeds 0..N-1 (dnacd eval --seeds N),
# so seeds below this are refused for tuning.
FIRST_TUNING_SEED = 100
DEFAULT_TUNING_SEEDS = (100, 101)


def check_seeds(seeds: list[int]) -> None:
    """ValueError naming the seeds that are reserved for evaluation (< FIRST_TUNING_SEED)."""
    bad = [s for s in seeds if s < FIRST_TUNING_SEED]
    if bad:
        raise ValueError(f"--seeds {','.join(map(str, seeds))}: {', '.join(map(str, bad))} overlap the "
                         f"evaluation seeds (dnacd eval flies 0..N-1); tuning seeds must be >= "
                         f"{FIRST_TUNING_SEED}")
    if len(set(seeds)) != len(seeds) or not seeds:
        raise ValueError(f"--seeds {','.join(map(str, seeds))}: give distinct seeds")


def step_variant(v: runner.Variant, vehicle: str = "quad_companion") -> runner.Variant:
    """The step test's variant: ``v`` (same controller, parameters and autopilot
    gains) started at STEP_RAD roll, on ``vehicle`` (the tuned scenario's: the
    hover scenario is quad_companion's, and another airframe's gains flown on it
    judge the wrong vehicle; quad_companion adds no key, so its studies stay the same)."""
    s = copy.deepcopy(v)
    s.label = v.label + "@step"
    over = {"initial": {"rpy_rad": [STEP_RAD, 0.0, 0.0]}}
    if vehicle != "quad_companion":
        over["vehicle"] = vehicle
    s.scenario = runner.merge_tables(s.scenario, over, "scenario")
    return s


def nominal_delay_ms(backend: str, link_model: str | None) -> float:
    """The link model's nominal sample -> applied delay on ``backend`` [ms]: the
    p50 of its chain flown alone (sim_link.linkmodel.chain_figures, the
    backend's frame sizes; deterministic, the same for every trial)."""
    from sim_link import linkmodel

    pre = linkmodel.PRESETS["rosflight" if backend == "rosflight" else "python"]
    f = linkmodel.chain_figures(link_model or linkmodel.DEFAULT_SPEC, samples=2000, seed=0, **pre)
    return f["periods_p50"] * 1000.0 / pre["rate_hz"]


def margin_fault(backend: str, link_model: str | None) -> str | None:
    """The delay-margin flight's extra fault: every companion frame delayed by
    (MARGIN_DELAY_FACTOR - 1) x the nominal delay on its way to the FCU, so
    sample -> applied is about MARGIN_DELAY_FACTOR x nominal. None when the
    nominal delay is 0 (the ideal link on sim_link's autopilot): no margin to fly."""
    d = (MARGIN_DELAY_FACTOR - 1.0) * nominal_delay_ms(backend, link_model)
    return None if d <= 0 else f"latency:0:1e9:delay_ms={d:g},direction=rx"


def margin_variant(v: runner.Variant) -> runner.Variant:
    s = copy.deepcopy(v)
    s.label = v.label + MARGIN_SUFFIX
    return s


def trial_specs(scenario: str, v: runner.Variant, seeds: list[int], duration_s: float | None,
                backend: str, link_model: str | None = None, margin: bool = True) -> list[runner.RunSpec]:
    """The flights of one trial: ``v`` on ``scenario`` for every seed, then its
    step test (hover on the scenario's vehicle, STEP_DURATION_S, seed seeds[0],
    no warm-up) on the backends in STEP_BACKENDS, then (``margin``) the delay-margin flight
    (seed seeds[0] with :func:`margin_fault`); every flight on ``link_model``
    (None: sim_link's default)."""
    specs = runner.build_specs(scenario, [v], list(seeds), duration_s=duration_s, backend=backend,
                               link_model=link_model)
    if backend in STEP_BACKENDS:
        vehicle = runner.scenario_table(scenario, {})[0].get("vehicle", "quad_companion")
        specs.append(runner.RunSpec(STEP_SCENARIO, step_variant(v, vehicle), seeds[0], STEP_DURATION_S,
                                    warmup_s=0.0, backend=backend, link_model=link_model))
    mf = margin_fault(backend, link_model) if margin else None
    if mf is not None:
        specs.append(runner.RunSpec(scenario, margin_variant(v), seeds[0], duration_s, faults=(mf,),
                                    backend=backend, link_model=link_model))
    return specs


def overshoot(roll_target, roll, step_rad: float = STEP_RAD) -> float:
    """max(0, max(roll_target - roll)) / step_rad: how far the roll error goes
    past zero, as a share of the initial error (which is -step_rad). On the
    error, not the angle: the position loop tilts the target while the vehicle
    recovers."""
    m = max((t - r for t, r in zip(roll_target, roll)), default=0.0)
    return max(0.0, float(m)) / step_rad


@dataclass
class Flight:
    """A flight's summary: what :func:`judge` needs (and a trial report shows)."""

    seed: int
    step: bool
    l2_deg: float = math.nan
    margin: bool = False  # the delay-margin flight (twice the nominal link delay)
    saturation_pct: float = 0.0
    cuts: int = 0
    overshoot: float | None = None
    wall_s: float = 0.0
    error: str | None = None  # the flight could not be flown (set-up, crash)
    lost: str | None = None  # sim_link lost the vehicle: an outcome of the parameters
    crashed: str | None = None  # a crash limit crossed (the flight went on): infeasible too
    extra: dict = field(default_factory=dict)


def fly(spec: runner.RunSpec, out: str, keep_truth: bool = False) -> Flight:
    """Fly ``spec`` under ``out`` (runner.run_one, resumable by its spec); the
    step test's overshoot from its truth.csv. truth.csv is removed afterwards
    unless keep_truth (thousands of flights would fill a disk); metrics.json
    stays. Never raises: a failed flight comes back with ``error`` set."""
    is_step = spec.scenario == STEP_SCENARIO and spec.variant.label.endswith("@step")
    f = Flight(seed=spec.seed, step=is_step, margin=spec.variant.label.endswith(MARGIN_SUFFIX))
    try:
        rec = runner.run_one(spec, out)
        f.l2_deg = float(rec["attitude_l2_deg"])
        f.saturation_pct = float(rec["saturation_pct"])
        f.cuts = int(sum((rec.get("cuts") or {}).values()))
        f.wall_s = float(rec.get("wall_s", 0.0))
        c = rec.get("would_have_crashed")
        if c:
            f.crashed = f"would have crashed at t = {c.get('t_s')} s (sim): {c.get('reason')}"
        f.extra = {"position_l2_cm": rec.get("position_l2_cm"), "lockstep_timeouts": rec.get("lockstep_timeouts")}
        truth = Path(out) / rec["run_dir"] / "truth.csv"
        if is_step:
            if "step_overshoot" in rec:
                f.overshoot = float(rec["step_overshoot"])
            else:
                from sim_link.truth import read_truth

                c = read_truth(truth)
                f.overshoot = overshoot(c["roll_target"], c["roll"])
                # Kept in the record: a rerun finds the run done after truth.csv is gone.
                _add_to_record(Path(out) / rec["run_dir"] / "metrics.json", {"step_overshoot": f.overshoot})
        if not keep_truth:
            truth.unlink(missing_ok=True)
    except runner.VehicleLost as e:  # the parameters lost the vehicle: infeasible, not a broken set-up
        f.lost = str(e)[:500]
    except Exception as e:  # a failed flight is a result of the trial, not a crash of the campaign
        f.error = f"{type(e).__name__}: {e}"[:500]
    return f


def _add_to_record(p: Path, extra: dict) -> None:
    import json
    import os

    rec = json.loads(p.read_text())
    rec.update(extra)
    tmp = p.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(rec, indent=1, default=str))
    os.replace(tmp, p)


def judge(flights: list[Flight], *, overshoot_max: float = OVERSHOOT_MAX,
          saturation_max_pct: float = SATURATION_MAX_PCT,
          margin_error_ratio: float = MARGIN_ERROR_RATIO) -> tuple[float, bool, list[str]]:
    """(objective [deg], feasible, reasons) of one trial.

    objective = mean attitude L2 over the tracking flights (not the step test,
    not the delay-margin flight; PENALTY_DEG if a flight failed or a tracking
    flight lost the vehicle or would have crashed). Infeasible, with a reason
    each, when: a flight failed, lost the vehicle or would have crashed; any
    flight had a cut (the daemon's watchdog, or the firmware's oscillation
    guard on the rosflight backend: runner.flight_cuts); any tracking or step
    flight's saturation_pct > saturation_max_pct; the step test's overshoot > overshoot_max; the
    delay-margin flight's attitude L2 > margin_error_ratio x the nominal L2 of
    its seed.
    """
    reasons = []
    track = [f for f in flights if not (f.step or f.margin)]
    for f in flights:
        what = "step test" if f.step else ("delay margin" if f.margin else f"seed {f.seed}")
        if f.error:
            reasons.append(f"{what}: flight failed ({f.error})")
            continue
        if f.lost:
            reasons.append(f"{what}: {f.lost}")
            continue
        if f.crashed:
            reasons.append(f"{what}: {f.crashed}")
        if f.cuts:
            reasons.append(f"{what}: {f.cuts} cut(s) (the daemon's watchdog or the firmware's guard)")
        if f.margin:
            nom = [t.l2_deg for t in track if t.seed == f.seed and not (t.error or t.lost)]
            if nom and not f.l2_deg <= margin_error_ratio * nom[0]:
                reasons.append(f"delay margin: attitude L2 {f.l2_deg:.3f} deg > {margin_error_ratio:g} x "
                               f"{nom[0]:.3f} deg (seed {f.seed} at the nominal delay)")
            continue  # at twice the delay, saturation alone is not the rule's
        if f.saturation_pct > saturation_max_pct:
            reasons.append(f"{what}: at the authority limit {f.saturation_pct:.1f} % > {saturation_max_pct:g} %")
        if f.step and f.overshoot is not None and f.overshoot > overshoot_max:
            reasons.append(f"step test: overshoot {100 * f.overshoot:.1f} % > {100 * overshoot_max:g} %")
    if any(f.error for f in flights) or any(f.lost or f.crashed for f in track) or not track:
        return PENALTY_DEG, False, reasons or ["no tracking flight"]
    value = sum(f.l2_deg for f in track) / len(track)
    return value, not reasons, reasons
