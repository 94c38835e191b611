"""Unit tests of DNAC's equations, one per equation of the paper."""

import numpy as np
import pytest
import torch

from dnacd.control import make_controller
from dnacd.control.base import Health
from dnacd.control.dnac import DNAC, DNACParams
from dnacd.control.features import FeatureNet
from dnacd.training.build import build_controller, make_learner
from dnacd.training.core_torch import TorchTrainerCore
from dnacd.training.jobs import TrainConfig, TrainJob, batch_plan, smooth_l1


def inline(**kw):
    return DNAC(DNACParams(trainer="inline", **kw), seed=3, learner_factory=make_learner)


def test_features_have_the_papers_shapes_and_activations():
    net = FeatureNet(seed=0)
    assert net.sizes == (2, 3, 4, 8)
    assert [w.shape for w, _ in net.layers] == [(3, 2), (4, 3), (8, 4)]
    assert [b.shape for _, b in net.layers] == [(3,), (4,), (8,)]
    x = np.array([0.2, -0.4])
    (w1, b1), (w2, b2), (w3, b3) = net.layers
    h1 = np.tanh(w1 @ x + b1)
    h2 = np.log(1.0 / (1.0 + np.exp(-(w2 @ h1 + b2))))  # log-sigmoid
    h3 = np.tanh(w3 @ h2 + b3)
    np.testing.assert_allclose(net.forward(x), h3, rtol=0, atol=1e-15)
    np.testing.assert_allclose(net.forward_fast(tuple(x)), h3, rtol=0, atol=1e-15)
    assert np.all(h2 < 0)  # log-sigmoid is negative: really that activation, not the logistic one


def test_numpy_forward_equals_torch_forward():
    net = FeatureNet(seed=5)
    core = TorchTrainerCore(TrainConfig(), net.get_weights())
    xs = np.random.default_rng(1).uniform(-1, 1, (50, 2))
    with torch.no_grad():
        ref = core.net(torch.as_tensor(xs)).numpy()
    np.testing.assert_allclose(net.forward_batch(xs), ref, rtol=0, atol=1e-14)


def test_control_law_with_e_equal_x_minus_xd():
    c = inline(K_s=0.5)
    x, x_d, x_d_dot = (0.1, -0.2), (0.05, 0.1), (0.3, -0.1)
    u = c.update(0, x, (0, 0), x_d, x_d_dot, (0, 0))
    e = np.subtract(x, x_d)
    expected = (-10.0 * e - 0.5 * np.sign(e) + np.array(x_d_dot) - 0.0) / 100.0  # W_hat starts at zero
    np.testing.assert_allclose(u, expected, rtol=0, atol=1e-15)


def test_one_outer_layer_step_equals_gamma_phi_e_transpose_dt():
    c = inline(gamma_w=10.0)
    x, x_d = (0.1, -0.2), (0.0, 0.05)
    c.update(1_000_000, x, (0, 0), x_d, (0, 0), (0, 0))          # first step: dt unknown, no update
    assert np.all(c.W == 0.0)
    c.update(1_004_000, x, (0, 0), x_d, (0, 0), (0, 0))          # dt = 4 ms, measured from FCU time
    phi = c.net.forward(np.array(x))
    e = np.subtract(x, x_d)
    np.testing.assert_allclose(c.W, 10.0 * np.outer(phi, e) * 0.004, rtol=1e-14, atol=0)
    W1 = c.W
    c.update(1_014_000, x, (0, 0), x_d, (0, 0), (0, 0))          # dt = 10 ms: the measured dt is used
    np.testing.assert_allclose(c.W - W1, 10.0 * np.outer(phi, e) * 0.010, rtol=1e-12, atol=1e-16)


def test_f_hat_is_w_transpose_phi_and_enters_the_law():
    c = inline()
    W = np.random.default_rng(0).normal(size=(8, 2))
    c.W = W
    x = (0.3, 0.1)
    u = c.update(0, x, (0, 0), x, (0, 0), (0, 0))  # e = 0: u = -f_hat / g_hat
    f_hat = W.T @ c.net.forward(np.array(x))
    np.testing.assert_allclose(c.snapshot()["f_hat_roll"], f_hat[0], atol=1e-14)
    np.testing.assert_allclose(u, np.clip(-f_hat / 100.0, -0.2, 0.2), atol=1e-15)


def test_projection_bounds_w_hat():
    c = inline(w_max=0.5, gamma_w=1e4)
    for k in range(200):
        c.update(k * 4000, (0.5, -0.5), (0, 0), (0, 0), (0, 0), (0, 0))
    assert np.linalg.norm(c.W) <= 0.5 + 1e-12
    assert np.linalg.norm(c.W) > 0.49  # it did reach the ball's surface


def test_smooth_l1_matches_torch_and_the_papers_formula():
    rng = np.random.default_rng(2)
    pred, tgt = rng.normal(size=(20, 2)), rng.normal(size=(20, 2))
    for beta in (0.1, 1.0, 3.0):
        ref = torch.nn.functional.smooth_l1_loss(torch.as_tensor(pred), torch.as_tensor(tgt), beta=beta).item()
        assert smooth_l1(pred, tgt, beta) == pytest.approx(ref, rel=1e-12)


def _job(rng, cycle=0):
    rows = np.hstack([rng.uniform(-0.5, 0.5, (100, 2)), rng.normal(size=(100, 2)), rng.normal(size=(100, 2))])
    return TrainJob(cycle, rng.normal(size=(8, 2)), rows, inp_cols=(0, 2), offset_cols=(2, 4), target_cols=(4, 6))


def test_training_loss_is_smooth_l1_of_the_papers_prediction():
    """x_dot_hat_k = W_hat^T Phi(x_k) + g_hat u_k against x_dot_k, on the first batch."""
    net = FeatureNet(seed=4)
    cfg = TrainConfig(beta=0.7, seed=9)
    rng = np.random.default_rng(3)
    job = _job(rng)
    res = TorchTrainerCore(cfg, net.get_weights()).train(job)
    first = batch_plan(100, 20, 5, 9, 0)[0]
    W, inp, offset, target = job.arrays()
    pred = net.forward_batch(inp[first]) @ W + offset[first]
    assert res.losses[0] == pytest.approx(smooth_l1(pred, target[first], 0.7), rel=1e-12)


def test_one_cycle_is_25_adam_steps_on_the_inner_layers_only():
    net = FeatureNet(seed=4)
    core = TorchTrainerCore(TrainConfig(), net.get_weights())
    calls = []
    orig = core.opt.step
    core.opt.step = lambda *a, **k: (calls.append(1), orig(*a, **k))[1]
    rng = np.random.default_rng(5)
    job = _job(rng)
    W_before = np.array(job.W, copy=True)
    res = core.train(job)
    assert len(calls) == 25 and res.steps == 25 and len(res.losses) == 25
    # Adam's own step counter, per inner parameter: 25 each.
    params = list(core.net.parameters())
    assert len(params) == 6  # W1, b1, W2, b2, W3, b3: nothing else is optimised
    assert all(int(core.opt.state[p]["step"]) == 25 for p in params)
    np.testing.assert_array_equal(job.W, W_before)  # W_hat held fixed
    assert not all(np.array_equal(a, b) for a, b in zip(res.weights, net.get_weights()))


def test_batch_plan_shuffles_m_over_sb_batches_n_e_times():
    plan = batch_plan(100, 20, 5, 0, 0)
    assert len(plan) == 25 and all(len(b) == 20 for b in plan)
    for ep in range(5):
        assert sorted(np.concatenate(plan[5 * ep:5 * ep + 5])) == list(range(100))  # each sample once per epoch
    assert not np.array_equal(np.concatenate(plan[:5]), np.arange(100))  # shuffled


def test_replay_buffer_holds_total_torque_times_g_hat_and_weights_swap_after_apply_delay():
    c = inline(memory=20, batch_size=10, apply_delay_ms=20.0)
    seen = {}
    orig = c.learner.submit

    def spy(t_us, replay):
        seen["job"] = replay
        seen["W_now"] = c.W
        orig(t_us, replay)

    c.learner.submit = spy
    w0 = c.net.get_weights()
    c.W = np.full((8, 2), 0.1)  # non-zero W_hat so the inner layers get a gradient
    for k in range(20):
        c.update(k * 4000, (0.01 * k, -0.02 * k), (0.3, -0.1 * k), (0, 0), (0, 0), (0.05, -0.01 * k))
    W, inp, offset, target = seen["job"].arrays()
    np.testing.assert_array_equal(W, seen["W_now"])  # the W_hat of the fill step, held fixed for training
    assert not np.array_equal(W, np.full((8, 2), 0.1))  # (the outer law had adapted it meanwhile)
    np.testing.assert_allclose(offset[:, 0], 100.0 * 0.05)  # g_hat * total torque
    np.testing.assert_allclose(offset[:, 1], 100.0 * -0.01 * np.arange(20))
    np.testing.assert_allclose(target[:, 1], -0.1 * np.arange(20))  # x_dot
    np.testing.assert_allclose(inp[:, 0], 0.01 * np.arange(20))  # x
    t_fill = 19 * 4000
    # Not yet at t_fill + 20 ms: old weights.
    for k in range(20, 24):
        c.update(k * 4000, (0, 0), (0, 0), (0, 0), (0, 0), (0, 0))
    assert (k * 4000 - t_fill) < 20_000 and all(np.array_equal(a, b) for a, b in zip(c.net.get_weights(), w0))
    c.update(24 * 4000, (0, 0), (0, 0), (0, 0), (0, 0), (0, 0))  # 20 ms after the fill
    assert c.cycles == 1
    assert not all(np.array_equal(a, b) for a, b in zip(c.net.get_weights(), w0))


def test_make_controller_names_bad_keys_and_values():
    with pytest.raises(ValueError, match="unknown key controller.dnac.gain"):
        build_controller("dnac", {"gain": 3})
    with pytest.raises(ValueError, match="K"):
        build_controller("dnac", {"K": "ten"})
    with pytest.raises(ValueError, match="memory"):
        build_controller("dnac", {"memory": 90, "batch_size": 20, "trainer": "inline"})
    with pytest.raises(ValueError, match="must be one of"):
        build_controller("pid")
    with pytest.raises(ValueError, match="trainer="):
        build_controller("dnac", {"trainer": "gpu"})


def test_paper_defaults():
    p = DNACParams()
    assert (p.K, p.K_s, p.g_hat, p.gamma_w, p.memory, p.batch_size, p.epochs) == (10, 0.001, 100, 10, 100, 20, 5)
    assert p.sizes == (2, 3, 4, 8) and p.activations == ("tanh", "logsigmoid", "tanh")


def test_a_learning_controller_needs_a_learner_and_the_others_report_idle_health():
    """dnacd.control trains nothing itself: dnac and dmrac without a learner
    factory are refused; controllers without inner training report Health()."""
    for name in ("dnac", "dmrac"):
        with pytest.raises(ValueError, match="learner_factory"):
            make_controller(name, {"trainer": "inline"})
    for name in ("none", "mrac", "dnac_outer", "dnac_feedback"):
        c = make_controller(name)
        assert c.health() == Health() and c.health().busy_s == 0.0 and not c.training_in_flight
        c.close()
