"""The inner-layer feature network Phi_hat, forward pass in numpy (fast path).

Phi_hat(x) = phi_3(phi_2(phi_1(x))), phi_l(z) = sigma_l(W_l z + b_l).
The paper's DNAC network: 2 -> 3 (tanh) -> 4 (log-sigmoid) -> 8 (tanh).

"log-sigmoid": the paper trains with PyTorch, whose activation of that name is
``LogSigmoid(z) = log(1 / (1 + exp(-z)))``; that is the default here.
``"sigmoid"`` (the logistic function, MATLAB's ``logsig``) is offered as the
other reading. Both are smooth and bounded on the side that matters.

Weights are stored in the torch.nn.Linear layout (W: out x in, b: out) so that
the torch trainer and this forward pass share them without transposes, and a
numpy forward equals the torch forward to float64 precision (tested).

The per-step forward pass (forward_fast) runs in C when dnacd.control.kernels
chose the native path: the same operations in the same order, so the same bits
as forward_pure, the reference.
"""

from __future__ import annotations

import math
import sys
from operator import mul

import numpy as np

from dnacd.control import kernels

ACTIVATIONS = ("tanh", "logsigmoid", "sigmoid", "relu", "linear")


def _logsigmoid_f(z: float) -> float:
    # log(sigmoid(z)), stable for large |z|.
    if z >= 0.0:
        return -math.log1p(math.exp(-z))
    return z - math.log1p(math.exp(z))


def _sigmoid_f(z: float) -> float:
    return 0.5 * (1.0 + math.tanh(0.5 * z))


_ACT_F = {"tanh": math.tanh, "logsigmoid": _logsigmoid_f, "sigmoid": _sigmoid_f,
          "relu": lambda z: z if z > 0.0 else 0.0, "linear": lambda z: z}


# One layer of forward_fast, act(W z + b) on Python floats: ``dense(rows, act, z)``
# with rows one (w_0, ..., w_{n-1}, b) tuple per output. The unrolled kernels add
# in the order b + w_0 z_0 + w_1 z_1 + ..., which is what the generic
# sum(map(mul, w, z), b) does up to Python 3.11 (plain left-to-right addition),
# so the bits are the same there; they skip the map object, the sum call and one
# mul call per weight, which cost more than the arithmetic. From Python 3.12 on,
# sum() of floats is compensated (Neumaier), so there every width keeps the
# generic kernel and the bits the code had before.
def _dense2(rows, act, z):
    z0, z1 = z
    return [act(b + w0 * z0 + w1 * z1) for w0, w1, b in rows]


def _dense3(rows, act, z):
    z0, z1, z2 = z
    return [act(b + w0 * z0 + w1 * z1 + w2 * z2) for w0, w1, w2, b in rows]


def _dense4(rows, act, z):
    z0, z1, z2, z3 = z
    return [act(b + w0 * z0 + w1 * z1 + w2 * z2 + w3 * z3) for w0, w1, w2, w3, b in rows]


def _dense_any(rows, act, z):  # rows: (w, b) pairs here
    return [act(sum(map(mul, row, z), bi)) for row, bi in rows]


_DENSE = {2: _dense2, 3: _dense3, 4: _dense4} if sys.version_info < (3, 12) else {}


def _fast_layer(w: list, b: list, act) -> tuple:
    """(dense kernel, rows, act) of one layer: w (n_out lists of n_in floats), b (n_out floats)."""
    dense = _DENSE.get(len(w[0]) if w else 0)
    if dense is None:
        return _dense_any, list(zip(w, b)), act
    return dense, [(*row, bi) for row, bi in zip(w, b)], act


def activate(name: str, z: np.ndarray) -> np.ndarray:
    """The named activation applied elementwise to z (raises ValueError for an unknown name)."""
    if name == "tanh":
        return np.tanh(z)
    if name == "logsigmoid":
        # log(sigmoid(z)) = -softplus(-z), computed stably for large |z|.
        return -np.logaddexp(0.0, -z)
    if name == "sigmoid":
        return 0.5 * (1.0 + np.tanh(0.5 * z))
    if name == "relu":
        return np.maximum(z, 0.0)
    if name == "linear":
        return z
    raise ValueError(f"activation {name!r}: must be one of {', '.join(ACTIVATIONS)}")


class FeatureNet:
    """Phi_hat: R^n_in -> R^n_out with fixed activations and swappable weights.

    sizes: layer widths including the input, e.g. (2, 3, 4, 8).
    activations: one name per layer, e.g. ("tanh", "logsigmoid", "tanh").
    seed: RNG seed for the initial weights (torch.nn.Linear's default init:
    uniform(-1/sqrt(fan_in), 1/sqrt(fan_in)) for W and b, drawn from numpy so
    the daemon's fast path never needs torch).
    native: None for the run-time choice (dnacd.control.kernels), False for the
    pure-Python path, True for the C path (ImportError when it is not built).
    """

    def __init__(self, sizes=(2, 3, 4, 8), activations=("tanh", "logsigmoid", "tanh"), seed: int = 0,
                 native: bool | None = None):
        sizes = tuple(int(s) for s in sizes)
        activations = tuple(activations)
        if len(sizes) < 2 or any(s < 1 for s in sizes):
            raise ValueError(f"sizes={sizes!r}: need at least an input and one layer, all >= 1")
        if len(activations) != len(sizes) - 1:
            raise ValueError(f"activations={activations!r}: need {len(sizes) - 1} names, one per layer")
        for a in activations:
            if a not in ACTIVATIONS:
                raise ValueError(f"activation {a!r}: must be one of {', '.join(ACTIVATIONS)}")
        self.sizes = sizes
        self.activations = activations
        self._want_native = native
        rng = np.random.default_rng(seed)
        self.layers: list[tuple[np.ndarray, np.ndarray]] = []
        for n_in, n_out in zip(sizes[:-1], sizes[1:]):
            bound = 1.0 / math.sqrt(n_in)
            w = rng.uniform(-bound, bound, size=(n_out, n_in))
            b = rng.uniform(-bound, bound, size=n_out)
            self.layers.append((w, b))
        self._cache_lists()

    def _cache_lists(self) -> None:
        # The per-step forward runs on Python floats: for a 2-3-4-8 net, numpy's
        # per-call overhead (~1 us a call) would dominate the arithmetic.
        self._fast = [_fast_layer(w.tolist(), b.tolist(), _ACT_F[a])
                      for (w, b), a in zip(self.layers, self.activations)]
        want = self._want_native
        # native: the C module (its outer_step too), cnet: these weights in it; None on the pure path.
        self.native = kernels.native() if want is None else (kernels.load() if want else None)
        self.cnet = self.native.Net(self.native_spec()) if self.native is not None else None

    def native_spec(self) -> list:
        """The weights as the C Net takes them: [(w rows, b, activation name), ...]."""
        return [(w.tolist(), b.tolist(), a) for (w, b), a in zip(self.layers, self.activations)]

    def forward_fast(self, x) -> list:
        """Phi_hat(x) on floats: x a sequence of n_in floats -> list of n_out floats,
        the bits of forward_pure(x) on either path; same numbers as forward() to rounding (tested)."""
        c = self.cnet
        if c is not None:
            return c.forward(x)
        z = x  # forward_pure inlined: a call more per step would slow the pure path
        for dense, rows, act in self._fast:
            z = dense(rows, act, z)
        return z

    def forward_pure(self, x) -> list:
        """Phi_hat(x) on Python floats (the reference of the C forward pass)."""
        z = x
        for dense, rows, act in self._fast:
            z = dense(rows, act, z)
        return z

    @property
    def n_out(self) -> int:
        return self.sizes[-1]

    def forward(self, x: np.ndarray) -> np.ndarray:
        """Phi_hat(x) for one input vector x (n_in,) -> (n_out,)."""
        z = x
        for (w, b), a in zip(self.layers, self.activations):
            z = activate(a, w @ z + b)
        return z

    def forward_batch(self, xs: np.ndarray) -> np.ndarray:
        """Phi_hat for a batch (N, n_in) -> (N, n_out)."""
        z = xs
        for (w, b), a in zip(self.layers, self.activations):
            z = activate(a, z @ w.T + b)
        return z

    def get_weights(self) -> list[np.ndarray]:
        """Copies of [W1, b1, W2, b2, ...] (torch Linear layout)."""
        out = []
        for w, b in self.layers:
            out += [w.copy(), b.copy()]
        return out

    def set_weights(self, flat: list[np.ndarray]) -> None:
        """Swap in new weights (same shapes as get_weights)."""
        if len(flat) != 2 * len(self.layers):
            raise ValueError(f"expected {2 * len(self.layers)} arrays, got {len(flat)}")
        new = []
        for i, (w, b) in enumerate(self.layers):
            nw = np.array(flat[2 * i], dtype=float)
            nb = np.array(flat[2 * i + 1], dtype=float)
            if nw.shape != w.shape or nb.shape != b.shape:
                raise ValueError(f"layer {i}: shapes {nw.shape}/{nb.shape} != {w.shape}/{b.shape}")
            new.append((nw, nb))
        self.layers = new
        self._cache_lists()

    def finite(self) -> bool:
        return all(np.isfinite(w).all() and np.isfinite(b).all() for w, b in self.layers)
