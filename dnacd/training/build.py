"""Wiring a controller with its learner: the one place that knows both.

:func:`make_learner` is the default :data:`dnacd.control.learner.LearnerFactory`
(an :class:`~.learner.InnerLayerTraining` on the runner the spec names);
:func:`build_controller` is :func:`dnacd.control.make_controller` with it.
"""

from __future__ import annotations

from dnacd.control import make_controller
from dnacd.control.base import ControllerBase
from dnacd.control.learner import LearnerSpec
from dnacd.training.jobs import TrainConfig
from dnacd.training.learner import InnerLayerTraining


def make_learner(spec: LearnerSpec, weights_fn) -> InnerLayerTraining:
    """weights_fn() -> the controller's current inner weights (start and restarts)."""
    return InnerLayerTraining(spec.runner, TrainConfig.from_spec(spec), weights_fn, spec.apply_delay_us,
                              wait=spec.lockstep, timeout_s=spec.timeout_s)


def build_controller(name: str, params: dict | None = None, *, authority: float = 0.2, max_dt_s: float = 0.05,
                     seed: int = 0, lockstep: bool = False) -> ControllerBase:
    """The controller ``name`` (see :func:`dnacd.control.make_controller` for
    the arguments), its inner-layer training by :func:`make_learner`."""
    return make_controller(name, params, authority=authority, max_dt_s=max_dt_s, seed=seed, lockstep=lockstep,
                           learner_factory=make_learner)
