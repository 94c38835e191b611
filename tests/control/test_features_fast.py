"""FeatureNet.forward_fast's per-width dense kernels give the bits of the generic
sum(map(mul, w, z), b) layer they replace (dnacd/control/features.py), for the
widths they unroll and the ones they do not, on random weights and inputs."""

from __future__ import annotations

import math
import random
import sys
from operator import mul

import pytest

from dnacd.control import features
from dnacd.control.features import ACTIVATIONS, FeatureNet


def _generic(net: FeatureNet, x) -> list:
    """The forward pass as it was written before the kernels (one sum per row)."""
    z = x
    for (w, b), a in zip(net.layers, net.activations):
        act = features._ACT_F[a]
        z = [act(sum(map(mul, row, z), bi)) for row, bi in zip(w.tolist(), b.tolist())]
    return z


@pytest.mark.parametrize("sizes", [(2, 3, 4, 8), (4, 3, 4, 8), (2, 5, 1, 3), (3, 2, 6)])
def test_forward_fast_is_the_generic_sum_bit_for_bit(sizes):
    rng = random.Random(sum(sizes))
    for seed in range(5):
        acts = tuple(rng.choice(ACTIVATIONS) for _ in sizes[1:])
        net = FeatureNet(sizes, acts, seed=seed)
        for _ in range(200):
            x = tuple(rng.uniform(-3.0, 3.0) for _ in range(sizes[0]))
            got, want = net.forward_fast(x), _generic(net, x)
            assert [v.hex() for v in got] == [v.hex() for v in want], (sizes, acts, x)


def test_the_comparison_can_fail():
    # A kernel that adds in another order must be caught by the comparison above.
    net = FeatureNet((2, 3, 4, 8), seed=1, native=False)  # it patches the pure kernels
    net._fast = [(lambda rows, act, z: [act(w1 * z[1] + w0 * z[0] + b) for w0, w1, b in rows], r, a)
                 if d is features._dense2 else (d, r, a) for d, r, a in net._fast]
    rng = random.Random(7)
    xs = [(rng.uniform(-3, 3), rng.uniform(-3, 3)) for _ in range(200)]
    assert any(net.forward_fast(x) != _generic(net, x) for x in xs)


def test_kernels_only_where_sum_is_plain_addition():
    # From Python 3.12 on, sum() of floats is compensated: there the generic kernel stays.
    net = FeatureNet((2, 3, 4, 8), seed=0)
    used = {d for d, _, _ in net._fast}
    if sys.version_info < (3, 12):
        assert used == {features._dense2, features._dense3, features._dense4}
    else:
        assert used == {features._dense_any}
    assert all(math.isfinite(v) for v in net.forward_fast((0.1, -0.2)))
