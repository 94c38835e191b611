"""The training cores by name: :func:`make_core` picks the backend of a TrainConfig.

The numpy core is the default: ~6x less CPU per cycle, and a worker that
never imports torch (~300 MB less memory); torch is the reference it is
tested against (the same cycle to within rounding).
"""

from __future__ import annotations

from dnacd.control.learner import TRAIN_BACKENDS
from dnacd.training.core_numpy import NumpyTrainerCore
from dnacd.training.core_torch import TorchTrainerCore
from dnacd.training.jobs import TrainConfig, TrainJob, TrainResult

_CORES = {"numpy": NumpyTrainerCore, "torch": TorchTrainerCore}  # keys: TRAIN_BACKENDS


def make_core(cfg: TrainConfig, init_weights: list):
    """The training core for cfg.backend (raises ValueError naming a bad one)."""
    core = _CORES.get(cfg.backend)
    if core is None:
        raise ValueError(f"train_backend={cfg.backend!r}: must be one of {', '.join(TRAIN_BACKENDS)}")
    return core(cfg, init_weights)


def train_or_report(core, job: TrainJob) -> TrainResult:
    """One cycle; an exception comes back as a result with ``error`` set."""
    try:
        return core.train(job)
    except Exception as exc:  # reported, never raised into the fast path
        return TrainResult.failed(job.cycle, exc)
