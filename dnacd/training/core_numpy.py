"""The training cycle in numpy: the same math as :class:`~.core_torch.TorchTrainerCore`.

Contract: identical to the torch core (``train(job) -> TrainResult``,
``get_weights``, ``set_weights``): the same batch plan, the same forward pass
(torch ``Linear`` layout, y = h W_i^T + b_i), the same smooth-L1 loss (mean
over all elements), its gradient by hand (reverse mode, written out below),
and torch's Adam update (betas 0.9/0.999, eps 1e-8, no weight decay, written
in torch's own operation order). ``W`` (the outer weights) is held fixed.

Why it exists: the network is 2-3-4-8 (65 parameters) and a cycle is 25 Adam
steps on batches of 20. torch spends ~0.4 ms of per-operation overhead on
each step (autograd graph, optimizer bookkeeping) to do a few hundred flops;
numpy does the same step in tens of microseconds and the worker process need
not import torch at all (its memory falls from ~340 MB to ~40 MB). The torch
core stays the reference: a test checks that both give the same weights and
losses to within floating-point rounding (they are not bit-identical: the
matrix products sum in a different order).
"""

from __future__ import annotations

import time

import numpy as np

from dnacd.control.features import activate as _forward
from dnacd.training.jobs import TrainConfig, TrainJob, TrainResult, batch_plan

_BETA1, _BETA2, _EPS = 0.9, 0.999, 1e-8  # torch.optim.Adam defaults


def _derivative(name: str, z: np.ndarray, y: np.ndarray) -> np.ndarray:
    """d act(z) / dz, from the pre-activation z and the output y = act(z)."""
    if name == "tanh":
        return 1.0 - y * y
    if name == "logsigmoid":
        return 0.5 * (1.0 - np.tanh(0.5 * z))  # sigmoid(-z), stable for any z
    if name == "sigmoid":
        return y * (1.0 - y)
    if name == "relu":
        return (z > 0.0).astype(float)
    return np.ones_like(z)


class NumpyTrainerCore:
    """The feature net's inner weights and their Adam state, trained in numpy."""

    def __init__(self, cfg: TrainConfig, init_weights: list):
        for a in cfg.activations:
            _forward(a, np.zeros(1))  # an unknown name fails here, not mid-flight
        self.cfg = cfg
        # The parameters, their gradients and Adam's moments each live in one flat
        # array; the per-layer arrays are views into it. Adam's update is elementwise,
        # so one pass over the flat arrays does, element by element, the same float
        # operations as one pass per layer (the same bits), in a fifth of the numpy
        # calls: the update was a third of a cycle, in per-call overhead.
        shapes = [np.shape(a) for a in init_weights]
        self._flat = np.zeros(sum(int(np.prod(s)) for s in shapes))
        self._gflat = np.zeros_like(self._flat)
        self.params = self._views(self._flat, shapes)
        self._grads = self._views(self._gflat, shapes)
        self.set_weights(init_weights)
        self._mflat = np.zeros_like(self._flat)
        self._vflat = np.zeros_like(self._flat)
        self._step = 0

    @staticmethod
    def _views(flat: np.ndarray, shapes: list) -> list:
        out, k = [], 0
        for s in shapes:
            n = int(np.prod(s))
            out.append(flat[k:k + n].reshape(s))
            k += n
        return out

    def set_weights(self, flat: list) -> None:
        if len(flat) != len(self.params) or any(np.shape(a) != p.shape for a, p in zip(flat, self.params)):
            raise ValueError(f"weights of shapes {[np.shape(a) for a in flat]}, the net's are "
                             f"{[p.shape for p in self.params]}")
        for p, a in zip(self.params, flat):
            p[...] = np.asarray(a, dtype=float)

    def get_weights(self) -> list:
        return [p.copy() for p in self.params]

    def _loss_and_grads(self, inp, off, tgt, W) -> tuple[float, list]:
        """The batch's loss and its gradients, per layer (views into the core's
        gradient buffer: valid until the next call)."""
        acts = self.cfg.activations
        ps = self.params
        hs = [inp]
        zs = []
        h = inp
        for i, a in enumerate(acts):
            z = h @ ps[2 * i].T + ps[2 * i + 1]
            h = _forward(a, z)
            zs.append(z)
            hs.append(h)
        d = h @ W + off - tgt
        ad = np.abs(d)
        beta = self.cfg.beta
        small = ad < beta
        n = d.size
        loss = float(np.where(small, 0.5 * d * d / beta, ad - 0.5 * beta).sum() / n)
        g = np.where(small, d / beta, np.sign(d)) / n  # dL/dpred
        dh = g @ W.T
        grads = self._grads  # views into self._gflat, written in place
        for i in range(len(acts) - 1, -1, -1):
            dz = dh * _derivative(acts[i], zs[i], hs[i + 1])
            np.matmul(dz.T, hs[i], out=grads[2 * i])
            np.sum(dz, axis=0, out=grads[2 * i + 1])
            if i:
                dh = dz @ ps[2 * i]
        return loss, grads

    def _adam(self, grads: list) -> None:
        """One Adam step of every parameter from the gradients in self._gflat (``grads`` are its views)."""
        self._step += 1
        t = float(self._step)
        step_size = self.cfg.lr / (1.0 - _BETA1 ** t)
        bc2_sqrt = (1.0 - _BETA2 ** t) ** 0.5
        p, g, m, v = self._flat, self._gflat, self._mflat, self._vflat
        m += (1.0 - _BETA1) * (g - m)           # torch: exp_avg.lerp_(grad, 1 - beta1)
        v *= _BETA2                              # exp_avg_sq.mul_(beta2)
        v += (1.0 - _BETA2) * (g * g)            # .addcmul_(grad, grad, 1 - beta2)
        p -= step_size * (m / (np.sqrt(v) / bc2_sqrt + _EPS))  # addcdiv_

    def train(self, job: TrainJob) -> TrainResult:
        t0 = time.perf_counter()
        cfg = self.cfg
        W, inp, off, tgt = job.arrays()
        losses = []
        for idx in batch_plan(inp.shape[0], cfg.batch_size, cfg.epochs, cfg.seed, job.cycle):
            loss, grads = self._loss_and_grads(inp[idx], off[idx], tgt[idx], W)
            self._adam(grads)
            losses.append(loss)
        return TrainResult(job.cycle, self.get_weights(), losses, len(losses), time.perf_counter() - t0)
