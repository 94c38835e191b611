"""Controllers behind one contract (see base.py): none, mrac, dmrac, dnac.

Use :func:`make_controller` to build one by name from a parameter table (the
``[controller.<name>]`` section of config.toml); unknown or bad keys raise
``ValueError`` naming the key, the value and what is allowed. The learning
controllers (dmrac, dnac) also need a learner factory (see learner.py): this
package trains nothing itself; :func:`dnacd.training.build.build_controller`
passes the default one.
"""

from __future__ import annotations

from dnacd.control.base import CommonParams, ControllerBase, Health
from dnacd.control.learner import LearnerFactory
from dnacd.control.none import NoneController

__all__ = ["CommonParams", "ControllerBase", "Health", "make_controller", "CONTROLLER_NAMES"]

# dnac_feedback: f_hat fixed at zero (only the -K e - K_s sgn(e) + x_d_dot terms);
# dnac_outer: outer layer adapts, inner layers stay random (no trainer).
CONTROLLER_NAMES = ("none", "mrac", "dmrac", "dnac", "dnac_feedback", "dnac_outer")


def make_controller(name: str, params: dict | None = None, *, authority: float = 0.2,
                    max_dt_s: float = 0.05, seed: int = 0, lockstep: bool = False,
                    learner_factory: LearnerFactory | None = None) -> ControllerBase:
    """Build the controller ``name`` with ``params`` (its own section's keys).

    authority: output clamp [normalized torque]; max_dt_s: adaptation dt bound [s];
    seed: RNG seed for random inner weights; lockstep: True makes background
    training deterministic (the step at the apply deadline waits for the trainer);
    learner_factory: builds the inner-layer training of dnac and dmrac (a
    ValueError without one when the controller trains).
    """
    common = CommonParams(authority=authority, max_dt_s=max_dt_s)
    params = dict(params or {})
    if name == "none":
        if params:
            raise ValueError(f"controller.none: unknown key(s) {sorted(params)}; 'none' takes no parameters")
        return NoneController(common)
    if name in ("dnac", "dnac_feedback", "dnac_outer"):
        from dnacd.control.dnac import DNAC, DNACParams, params_from_dict

        if name == "dnac_feedback":
            params = {**params, "adapt_outer": False, "train_inner": False}
        elif name == "dnac_outer":
            params = {**params, "train_inner": False}
        c = DNAC(params_from_dict(DNACParams, params, "dnac"), common, seed=seed, lockstep=lockstep,
                 learner_factory=learner_factory)
        c.name = name
        return c
    if name == "mrac":
        from dnacd.control.dnac import params_from_dict
        from dnacd.control.mrac import MRAC, MRACParams

        return MRAC(params_from_dict(MRACParams, params, "mrac"), common)
    if name == "dmrac":
        from dnacd.control.dnac import params_from_dict
        from dnacd.control.mrac import DMRAC, DMRACParams

        return DMRAC(params_from_dict(DMRACParams, params, "dmrac"), common, seed=seed, lockstep=lockstep,
                     learner_factory=learner_factory)
    raise ValueError(f"controller name {name!r}: must be one of {', '.join(CONTROLLER_NAMES)}")
