"""dnacd.training.core_numpy: the numpy training cycle equals torch's (the reference)."""

import subprocess
import sys

import numpy as np
import pytest

from dnacd.control.features import FeatureNet
from dnacd.training.backends import make_core
from dnacd.training.build import build_controller
from dnacd.training.core_numpy import NumpyTrainerCore
from dnacd.training.core_torch import TorchTrainerCore
from dnacd.training.jobs import TrainConfig, TrainJob

ACT_SETS = [("tanh", "logsigmoid", "tanh"), ("sigmoid", "relu", "linear"), ("tanh", "tanh", "tanh")]


def _job(rng, cycle, scale=1.0):
    rows = np.hstack([rng.uniform(-0.5, 0.5, (100, 2)), rng.normal(size=(100, 2)),
                      scale * rng.normal(size=(100, 2))])
    return TrainJob(cycle, rng.normal(size=(8, 2)), rows, inp_cols=(0, 2), offset_cols=(2, 4), target_cols=(4, 6))


@pytest.mark.slow
@pytest.mark.parametrize("acts", ACT_SETS)
def test_twenty_cycles_give_torchs_weights_and_losses(acts):
    """Same batches, same loss, same Adam state carried across cycles: equal to rounding."""
    cfg = TrainConfig(activations=acts, lr=1e-2, beta=0.5, seed=4)
    w0 = FeatureNet(activations=acts, seed=1).get_weights()
    ref, new = TorchTrainerCore(cfg, w0), NumpyTrainerCore(cfg, w0)
    rng = np.random.default_rng(7)
    for cycle in range(20):
        job = _job(rng, cycle, scale=3.0)  # beyond beta: both branches of smooth-L1 are used
        a, b = ref.train(job), new.train(job)
        np.testing.assert_allclose(b.losses, a.losses, rtol=1e-11, atol=1e-13)
    for wa, wb, w_init in zip(a.weights, b.weights, w0):
        np.testing.assert_allclose(wb, wa, rtol=0, atol=1e-11)
        assert np.max(np.abs(wa - w_init)) > 1e-2  # the weights really moved


def test_gradient_matches_finite_differences():
    """The hand-written reverse pass, checked without torch."""
    cfg = TrainConfig(beta=0.3)
    core = NumpyTrainerCore(cfg, FeatureNet(seed=2).get_weights())
    job = _job(np.random.default_rng(1), 0)
    W, inp, off, tgt = job.arrays()
    loss, grads = core._loss_and_grads(inp[:20], off[:20], tgt[:20], W)
    grads = [g.copy() for g in grads]  # views into the core's gradient buffer, which the next call overwrites
    h = 1e-6
    for k, p in enumerate(core.params):
        for idx in list(np.ndindex(p.shape))[:6]:
            old = p[idx]
            p[idx] = old + h
            up = core._loss_and_grads(inp[:20], off[:20], tgt[:20], W)[0]
            p[idx] = old - h
            down = core._loss_and_grads(inp[:20], off[:20], tgt[:20], W)[0]
            p[idx] = old
            assert grads[k][idx] == pytest.approx((up - down) / (2 * h), rel=1e-5, abs=1e-9), (k, idx)


def test_the_flat_adam_step_is_the_per_layer_one_bit_for_bit():
    """Adam runs once over one flat array of all parameters (fewer numpy calls); it must do,
    element by element, what torch's per-parameter update (the loop below) does: the same bits."""
    core = NumpyTrainerCore(TrainConfig(), FeatureNet(seed=4).get_weights())
    rng = np.random.default_rng(3)
    ps = [p.copy() for p in core.params]
    ms = [np.zeros_like(p) for p in ps]
    vs = [np.zeros_like(p) for p in ps]
    lr, b1, b2, eps = core.cfg.lr, 0.9, 0.999, 1e-8
    for t in range(1, 40):
        for g in core._grads:  # hostile gradients too: huge, tiny, zero
            g[...] = rng.normal(size=g.shape) * rng.choice([1e-300, 1e-8, 1.0, 1e150, 0.0])
        step_size = lr / (1.0 - b1 ** t)
        bc2_sqrt = (1.0 - b2 ** t) ** 0.5
        for p, g, m, v in zip(ps, core._grads, ms, vs):  # the reference: one parameter at a time
            m += (1.0 - b1) * (g - m)
            v *= b2
            v += (1.0 - b2) * (g * g)
            p -= step_size * (m / (np.sqrt(v) / bc2_sqrt + eps))
        core._adam(core._grads)
        assert [p.tobytes() for p in core.params] == [p.tobytes() for p in ps], t


def test_set_weights_names_a_wrong_shape():
    core = NumpyTrainerCore(TrainConfig(), FeatureNet(seed=0).get_weights())
    w = FeatureNet(seed=0).get_weights()
    w[0] = np.zeros((4, 2))
    with pytest.raises(ValueError, match=r"\(4, 2\)"):
        core.set_weights(w)


def test_outer_weights_are_held_fixed_and_one_cycle_is_25_steps():
    core = NumpyTrainerCore(TrainConfig(), FeatureNet(seed=0).get_weights())
    job = _job(np.random.default_rng(2), 0)
    W_before = np.array(job.W, copy=True)
    res = core.train(job)
    assert res.steps == 25 == len(res.losses) and core._step == 25
    np.testing.assert_array_equal(job.W, W_before)


def test_the_backend_is_chosen_by_name_and_a_bad_name_is_named():
    assert isinstance(make_core(TrainConfig(backend="numpy"), FeatureNet().get_weights()), NumpyTrainerCore)
    assert isinstance(make_core(TrainConfig(backend="torch"), FeatureNet().get_weights()), TorchTrainerCore)
    with pytest.raises(ValueError, match="train_backend='jax'"):
        build_controller("dnac", {"train_backend": "jax", "trainer": "inline"})
    with pytest.raises(ValueError, match="train_backend='jax'"):
        build_controller("dmrac", {"train_backend": "jax", "trainer": "inline"})


def test_dnac_closed_loop_is_the_same_with_either_backend():
    """The controller's outputs over 3 training cycles agree to rounding."""
    outs = {}
    for backend in ("numpy", "torch"):
        c = build_controller("dnac", {"trainer": "inline", "train_backend": backend}, seed=5, lockstep=True)
        x = np.array([0.05, -0.03])
        xd = np.zeros(2)
        us = []
        for k in range(400):
            t = k * 4000
            u = c.update(t, tuple(x), tuple(xd), (0.0, 0.0), (0.0, 0.0), (0.0, 0.0))
            xd = -2.0 * x + 0.5 * np.sin(x) + 100.0 * np.asarray(u)
            x = x + 0.004 * xd
            us.append(u)
        assert c.snapshot()["trainer_cycles"] >= 3
        c.close()
        outs[backend] = np.array(us)
    np.testing.assert_allclose(outs["numpy"], outs["torch"], rtol=0, atol=1e-9)


def test_the_numpy_backend_never_imports_torch():
    code = ("import sys, numpy as np\n"
            "from dnacd.training.backends import make_core\n"
            "from dnacd.training.jobs import TrainConfig, TrainJob\n"
            "from dnacd.control.features import FeatureNet\n"
            "core = make_core(TrainConfig(), FeatureNet().get_weights())\n"
            "rows = np.random.default_rng(0).normal(size=(100, 6))\n"
            "core.train(TrainJob(0, np.ones((8, 2)), rows, (0, 2), (2, 4), (4, 6)))\n"
            "print('torch' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"
