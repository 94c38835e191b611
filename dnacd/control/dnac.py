"""DNAC: the paper's Deep Nonlinear Adaptive Controller (Section II, V-A).

Model (per axis [roll, pitch]): x_dot = f(x) + g u, f unknown, g taken as g_hat.
f_hat(x) = W_hat^T Phi_hat(x), Phi_hat: R^2 -> R^8 (2->3 tanh, 3->4 log-sigmoid,
4->8 tanh), W_hat (8 x 2) from zero.

Control law (fast path, every step)::

    e = x - x_d
    u = g_hat^-1 ( -K e - K_s sgn(e) + x_d_dot - f_hat(x) )

Outer-layer law (fast path, every step, explicit Euler over the measured dt)::

    W_hat <- Proj( W_hat + Gamma_W Phi_hat(x) e^T dt )

Why e = x - x_d (the paper writes e = x_d - x, but its laws are consistent
only with this sign). Let f = W^T Phi + eps and W~ = W - W_hat. Then
e_dot = x_dot - x_d_dot = f + g u - x_d_dot, and with the law above (g = g_hat)::

    e_dot = W~^T Phi - K e - K_s sgn(e) + eps.

Take V = 1/2 e^T e + 1/2 tr(W~^T Gamma^-1 W~). With W~_dot = -W_hat_dot::

    V_dot = e^T W~^T Phi - K |e|^2 - K_s |e|_1 + e^T eps - tr(W~^T Gamma^-1 W_hat_dot)

and W_hat_dot = Gamma Phi e^T makes the last term -tr(W~^T Phi e^T) =
-e^T W~^T Phi, which cancels the first: V_dot = -K|e|^2 - K_s|e|_1 + e^T eps,
negative outside a ball set by eps. With e = x_d - x the same law would make
the cross term +2 e^T W~^T Phi (it adds instead of cancelling): the adaptation
then drives W_hat away (the closed-loop test flips the sign to show it).

Projection: the paper's law has no robustness term, so under noise and an
approximation error eps W_hat can drift without bound. After each Euler step
W_hat is projected onto the Frobenius ball ||W_hat||_F <= w_max. Euclidean
projection onto a convex set containing the ideal W is non-expansive, so it
never increases ||W~||_F: the Lyapunov argument above still holds for every
ideal W inside the ball, and W_hat stays bounded (a discrete-time form of the
projection operator of Ioannou & Sun / Lavretsky & Wise).

Inner layers (slow timescale): a replay buffer collects M samples
B_k = [x_dot_k, x_k, g_hat u_k] with u_k the TOTAL torque the autopilot
applied. When full, it is handed to the trainer (M/S_b shuffled batches, N_e
epochs, one Adam step per batch on the smooth-L1 loss between
W_hat^T Phi(x_k) + g_hat u_k and x_dot_k, W_hat held fixed). The new inner
weights take effect per the apply rule (see :mod:`dnacd.control.learner`); then the
next buffer starts filling (the paper's t_{j-1}: "the time the last update to
the inner-layer features completed").
"""

from __future__ import annotations

import math

import numpy as np

from dnacd.control.base import IDLE, CommonParams, ControllerBase, Health
from dnacd.control.features import FeatureNet
from dnacd.control.params import DNACParams
from dnacd.control.learner import (Learner, LearnerFactory, Replay, learner_spec, need_factory,
                                   swap_when_due)

__all__ = ["DNAC", "DNACParams"]


def _sgn(v: float) -> float:
    return 1.0 if v > 0.0 else (-1.0 if v < 0.0 else 0.0)


def law_pure(net: FeatureNet, W: list, x, x_d, x_d_dot, g: float, K: float, K_s: float) -> tuple:
    """The control law on Python floats (the reference of the C law, Net.law):
    (Phi_hat(x), e0, e1, u0, u1, f0, f1) with e = x - x_d [rad], u = g^-1(-K e -
    K_s sgn(e) + x_d_dot - f_hat) [normalized torque], f_hat = W_hat^T Phi; W the
    rows [w_roll, w_pitch] of W_hat."""
    e0 = x[0] - x_d[0]
    e1 = x[1] - x_d[1]
    phi = net.forward_pure(x)
    f0 = 0.0
    f1 = 0.0
    for ph, (w0, w1) in zip(phi, W):  # f_hat = W_hat^T Phi
        f0 += w0 * ph
        f1 += w1 * ph
    # sgn(e) written out: this runs every step, a call per axis costs more than the test
    u0 = (-K * e0 - K_s * (1.0 if e0 > 0.0 else (-1.0 if e0 < 0.0 else 0.0)) + x_d_dot[0] - f0) / g
    u1 = (-K * e1 - K_s * (1.0 if e1 > 0.0 else (-1.0 if e1 < 0.0 else 0.0)) + x_d_dot[1] - f1) / g
    return phi, e0, e1, u0, u1, f0, f1


def outer_step_pure(phi, W: list, ke0: float, ke1: float, w_max: float) -> None:
    """W_hat <- Proj(W_hat + Phi [ke0, ke1]) in place on the rows W (the reference
    of the C outer_step): column i scaled by ke_i; Proj onto ||W_hat||_F <= w_max."""
    nn = 0.0
    for ph, w in zip(phi, W):  # W_hat += Gamma_W Phi e^T dt
        a, b = w
        w0 = a + ph * ke0
        w1 = b + ph * ke1
        w[0] = w0
        w[1] = w1
        nn += w0 * w0 + w1 * w1
    if nn > w_max * w_max:  # projection onto ||W_hat||_F <= w_max
        scale = w_max / math.sqrt(nn)
        for w in W:
            w[0] *= scale
            w[1] *= scale


class DNAC(ControllerBase):
    """The paper's controller behind the common contract (see base.py).

    learner_factory builds the inner-layer training (see
    :mod:`dnacd.control.learner`); required unless train_inner or adapt_outer
    is off."""

    name = "dnac"

    def __init__(self, params: DNACParams | None = None, common: CommonParams | None = None,
                 seed: int = 0, lockstep: bool = False, learner_factory: LearnerFactory | None = None):
        super().__init__(common)
        self.p = params or DNACParams()
        self.seed = int(seed)
        self.lockstep = bool(lockstep)
        self._learner_factory = learner_factory
        self._init_state()

    # -- state ----------------------------------------------------------------
    def _init_state(self) -> None:
        p = self.p
        self._w_max = p.w_max  # the projection's radius (dnac2 may scale it: w_max_authorities)
        self.net = FeatureNet(p.sizes, p.activations, seed=self.seed)
        # W_hat as rows [w_roll, w_pitch] of Python floats (fast path; see features.py).
        self._W = [[0.0, 0.0] for _ in range(self.net.n_out)]
        self.f_hat = (0.0, 0.0)
        self._buf: list = []  # rows [x_dot(2), x(2), g_hat*u_total(2)]
        self.learner: Learner | None = None
        if p.train_inner and p.adapt_outer:
            factory = need_factory(self.name, self._learner_factory)
            self.learner = factory(learner_spec(p, self.seed, self.lockstep), self.net.get_weights)

    @property
    def cycles(self) -> int:
        return 0 if self.learner is None else self.learner.cycles

    @property
    def last_loss(self) -> float:
        return float("nan") if self.learner is None else self.learner.last_loss

    @property
    def W(self) -> np.ndarray:
        """W_hat (n_features x 2), a copy."""
        return np.array(self._W)

    @W.setter
    def W(self, value) -> None:
        v = np.asarray(value, dtype=float)
        if v.shape != (self.net.n_out, 2):
            raise ValueError(f"W_hat shape {v.shape} != {(self.net.n_out, 2)}")
        self._W = v.tolist()

    def _reset(self) -> None:
        self.close()
        self._init_state()

    def close(self) -> None:
        if self.learner is not None:
            self.learner.close()
            self.learner = None

    # -- fast path --------------------------------------------------------------
    def _law(self, x, x_d, x_d_dot):
        """The control law on floats: (Phi_hat(x), e0, e1, u0, u1) with e = x - x_d
        [rad] and u = g_hat^-1(-K e - K_s sgn(e) + x_d_dot - f_hat) [normalized
        torque]; sets self.f_hat. Shared with the variants (same floats, same order).
        In C when the net is (dnacd.control.kernels), else law_pure."""
        p = self.p
        c = self.net.cnet
        if c is not None:
            phi, e0, e1, u0, u1, f0, f1 = c.law(self._W, x, x_d, x_d_dot, p.g_hat, p.K, p.K_s)
        else:
            phi, e0, e1, u0, u1, f0, f1 = law_pure(self.net, self._W, x, x_d, x_d_dot, p.g_hat, p.K, p.K_s)
        self.f_hat = (f0, f1)
        return phi, e0, e1, u0, u1

    def _step(self, dt_s, adapt, x, x_dot, x_d, x_d_dot, u_total):
        p = self.p
        phi, e0, e1, u0, u1 = self._law(x, x_d, x_d_dot)
        if adapt and p.adapt_outer:
            k = p.outer_sign * p.gamma_w * dt_s
            self._outer_step(phi, k * e0, k * e1)
        if self.learner is not None:
            self._slow_timescale(x, x_dot, u_total)
        return u0, u1

    def _outer_step(self, phi, ke0: float, ke1: float) -> None:
        """W_hat <- Proj(W_hat + Phi [ke0, ke1]), column i scaled by ke_i =
        outer_sign Gamma_W e_i dt (the variants pass their own error and
        scale). Proj: onto ||W_hat||_F <= w_max. In C when the net is, else outer_step_pure."""
        c = self.net.native
        (outer_step_pure if c is None else c.outer_step)(phi, self._W, ke0, ke1, self._w_max)

    def _slow_timescale(self, x, x_dot, u_total) -> None:
        t_us = self._last_t_us
        lr = self.learner
        if swap_when_due(lr, t_us, self.net):
            return  # one buffer in flight; the next fills after it is applied
        g = self.p.g_hat
        buf = self._buf
        buf.append((x_dot[0], x_dot[1], x[0], x[1], g * u_total[0], g * u_total[1]))
        if len(buf) == self.p.memory:
            self._buf = []
            W = self._W
            self._W = [w[:] for w in W]  # the job keeps the W_hat it was given
            lr.submit(t_us, Replay(W, buf, inp_cols=(2, 4), offset_cols=(4, 6), target_cols=(0, 2)))

    # -- contract extras -----------------------------------------------------------
    def _weights_finite(self) -> bool:
        # Called every step, so cheap: the projection bounds W_hat, and new inner
        # weights are checked before they are swapped in, so a non-finite weight
        # shows up as a non-finite f_hat = W_hat^T Phi.
        return math.isfinite(self.f_hat[0] + self.f_hat[1])

    def _recover(self) -> None:
        # A non-finite W_hat cannot be trusted: restart the outer layer from zero.
        self._W = [[0.0, 0.0] for _ in range(self.net.n_out)]

    def _snapshot(self) -> dict:
        return {
            "f_hat_roll": float(self.f_hat[0]),
            "f_hat_pitch": float(self.f_hat[1]),
            "w_norm": math.sqrt(sum(w0 * w0 + w1 * w1 for w0, w1 in self._W)),
            "trainer_cycles": self.cycles,
            "last_loss": self.last_loss,
            "last_train_s": self.learner.last_train_s if self.learner else float("nan"),
            "buffer_fill": len(self._buf),
            "training_pending": self.training_in_flight,
        }

    def _learned(self) -> dict:
        return {"W": [[w[:] for w in self._W]], "inner": [a.tolist() for a in self.net.get_weights()]}

    def _restore(self, state: dict) -> None:
        self.net.set_weights(state["inner"])
        self._W = state["W"][0].tolist()
        self._buf = []  # samples taken with the old weights
        if self.learner is not None:
            self.learner.reseed()

    def health(self) -> Health:
        return IDLE if self.learner is None else self.learner.health()

    @property
    def training_in_flight(self) -> bool:
        return self.learner is not None and self.learner.in_flight

    def debug_trainer(self, action: str) -> None:
        """Fault injection for tests: the next training job makes the worker
        'crash' (exit) or 'hang' (sleep forever). Process trainer only."""
        if self.learner is None:
            raise ValueError("debug_trainer: this controller has no trainer")
        self.learner.inject_fault(action)
