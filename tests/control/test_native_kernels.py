"""The C step kernels (dnacd/control/_dnac_native.c) against the pure-Python
reference, bit for bit (a NaN for a NaN), and the run-time choice between them
(dnacd/control/kernels.py).

- property tests on random, hostile inputs (NaN of any payload, infinities,
  huge and subnormal values, signed zeros): the forward pass of random nets, the
  law, the outer-layer step with its projection bound, and whole controllers
  through update_pair (outputs clamped at the authority bound, W_hat after);
- the golden fixture on the pure path (tests/control/test_golden_outputs.py runs
  it on the path the run-time choice takes, the C one where it is built);
- the fallback: module absent, self-test failed, pure path forced, a module
  that sums otherwise than this Python; the reason logged once.

The comparisons skip, with the reason, only where the module could not be
built; in CI (CI=true, where .ci/setup builds it) a missing module fails.
"""

from __future__ import annotations

import logging
import math
import os
import random
import sys
import types

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dnacd.control import kernels
from dnacd.control.dnac import law_pure, outer_step_pure
from dnacd.control.features import ACTIVATIONS, FeatureNet

try:
    NATIVE = kernels.load()
    WHY_NOT = ""
except ImportError as exc:  # not built here (no compiler, or not set up)
    NATIVE = None
    WHY_NOT = f"native kernels not built here ({exc}); `bash .ci/setup` builds them"

needs_native = pytest.mark.skipif(NATIVE is None, reason=WHY_NOT or "built")
# Derandomized like the codec's property tests: the same examples in every run, no flaky CI.
PROPS = settings(max_examples=150, deadline=None, derandomize=True, database=None,
                 suppress_health_check=[HealthCheck.too_slow])


def bits(values) -> list:
    """Each float's 8 bytes (so -0.0 != 0.0), a NaN as one class: its sign and payload are
    not defined where two NaNs meet, not even within CPython (kernels._bits)."""
    return kernels._bits(values)


def test_bits_tells_signed_zeros_apart_and_nans_alike():
    assert bits([0.0]) != bits([-0.0]) and bits([5e-324]) != bits([0.0]) and bits([math.inf]) != bits([-math.inf])
    assert bits([math.nan]) == bits([-math.nan]) == bits([0.0 * math.inf]) != bits([math.inf])


def test_ci_builds_the_native_kernels():
    if os.environ.get("CI") != "true":
        pytest.skip("only CI must have them built (.ci/setup)")
    assert NATIVE is not None, WHY_NOT
    assert kernels.choice().path == "native", kernels.choice().reason


HOSTILE = [0.0, -0.0, math.nan, -math.nan, math.inf, -math.inf, 1e308, -1e308, 5e-324, -2.2e-308,
           709.8, -745.2, 36.0, -20.0, 1.0, -1.0]
ORDINARY = st.floats(-3.0, 3.0)  # where the last bit is all that can differ: rounding, the operations' order
HOSTILE_ONE = st.one_of(st.floats(width=64), st.sampled_from(HOSTILE), ORDINARY)  # floats(): NaNs, infs too


@st.composite
def values(draw, n: int) -> list:
    """n floats of one regime per example: all ordinary, ordinary with one hostile value
    among them, or all hostile (with only hostile values nearly every result is NaN or inf,
    and a changed rounding would not show)."""
    regime = draw(st.sampled_from(("ordinary", "one", "hostile")))
    v = draw(st.lists(HOSTILE_ONE if regime == "hostile" else ORDINARY, min_size=n, max_size=n))
    if regime == "one":
        v[draw(st.integers(0, n - 1))] = draw(HOSTILE_ONE)
    return v


def pairs(v: list) -> list:
    return [list(v[i:i + 2]) for i in range(0, len(v), 2)]


@st.composite
def nets(draw):
    """A random net (2 or 4 inputs, 1 to 3 layers up to 9 wide, any activations), its weights
    of one regime, as (native, pure)."""
    sizes = [draw(st.sampled_from((2, 4)))] + draw(st.lists(st.integers(1, 9), min_size=1, max_size=3))
    acts = tuple(draw(st.sampled_from(ACTIVATIONS)) for _ in sizes[1:])
    shapes = [(n_out, n_in) for n_in, n_out in zip(sizes[:-1], sizes[1:])]
    v = draw(values(sum(o * i + o for o, i in shapes)))
    flat, k = [], 0
    for o, i in shapes:
        flat += [np.array(v[k:k + o * i]).reshape(o, i), np.array(v[k + o * i:k + o * i + o])]
        k += o * i + o
    pure, nat = FeatureNet(sizes, acts, native=False), FeatureNet(sizes, acts, native=True)
    pure.set_weights(flat)
    nat.set_weights(flat)
    return nat, pure


@needs_native
@PROPS
@given(nets(), st.data())
def test_forward_is_the_pure_forward_bit_for_bit(pair_of_nets, data):
    nat, pure = pair_of_nets
    x = data.draw(values(pure.sizes[0]))
    assert bits(nat.forward_fast(x)) == bits(pure.forward_pure(x)), (pure.sizes, pure.activations, x)


@needs_native
@PROPS
@given(st.integers(0, 50), values(16 + 6 + 3))
def test_law_is_the_pure_law_bit_for_bit(seed, v):
    pure, nat = FeatureNet(seed=seed, native=False), FeatureNet(seed=seed, native=True)
    W, (x, x_d, x_d_dot), gains = pairs(v[:16]), pairs(v[16:22]), v[22:]
    if gains[0] == 0.0:  # g_hat = 0: both raise (test_law_divides_by_zero_as_python_does)
        gains[0] = 0.5
    want = law_pure(pure, W, x, x_d, x_d_dot, *gains)
    got = nat.cnet.law(W, x, x_d, x_d_dot, *gains)
    assert bits(got[0]) == bits(want[0])
    assert bits(got[1:]) == bits(want[1:]), (W, x, x_d, x_d_dot, gains)


@needs_native
def test_law_divides_by_zero_as_python_does():
    W = [[0.0, 0.0] for _ in range(8)]
    for g in (0.0, -0.0):
        with pytest.raises(ZeroDivisionError):
            law_pure(FeatureNet(native=False), W, (0.1, 0.2), (0.0, 0.0), (0.0, 0.0), g, 1.0, 1.0)
        with pytest.raises(ZeroDivisionError):
            FeatureNet(native=True).cnet.law(W, (0.1, 0.2), (0.0, 0.0), (0.0, 0.0), g, 1.0, 1.0)


@needs_native
@PROPS
@given(values(8 + 16 + 2), st.one_of(HOSTILE_ONE, st.sampled_from((0.05, 0.5, 1.0, 10.0))))
def test_outer_step_is_the_pure_step_bit_for_bit(v, w_max):
    phi, W, (ke0, ke1) = v[:8], pairs(v[8:24]), v[24:]
    Wp = [list(w) for w in W]
    Wc = [list(w) for w in W]
    outer_step_pure(phi, Wp, ke0, ke1, w_max)
    NATIVE.outer_step(phi, Wc, ke0, ke1, w_max)
    assert [bits(w) for w in Wc] == [bits(w) for w in Wp], (phi, W, ke0, ke1, w_max)


@needs_native
def test_outer_step_projects_onto_the_bound():
    # Ordinary inputs that push ||W_hat||_F past w_max: both land on the ball's surface, the same bits.
    phi = [0.9, -0.8, 0.7, -0.6, 0.5, -0.4, 0.3, -0.2]
    Wp = [[0.0, 0.0] for _ in phi]
    Wc = [[0.0, 0.0] for _ in phi]
    for _ in range(50):
        outer_step_pure(phi, Wp, 0.3, -0.2, 1.0)
        NATIVE.outer_step(phi, Wc, 0.3, -0.2, 1.0)
    assert [bits(w) for w in Wc] == [bits(w) for w in Wp]
    assert math.isclose(math.sqrt(sum(a * a + b * b for a, b in Wc)), 1.0, rel_tol=1e-12)


@needs_native
def test_outer_step_on_uneven_and_integer_inputs_as_pure():
    # zip(phi, W) stops at the shorter; the projection scales every row; ints count as their floats.
    for phi, w_max in (([0.5, -0.25], 10.0), ([0.5, -0.25, 4.0, 3.0], 0.5), ([3.0] * 12, 1.0)):
        W = [[1, -2], [0.5, 0.0], [3, 4], [0.0, 1e-3]]
        Wp, Wc = [w[:] for w in W], [w[:] for w in W]
        outer_step_pure(phi, Wp, 0.1, -0.3, w_max)
        NATIVE.outer_step(phi, Wc, 0.1, -0.3, w_max)
        assert [bits(w) for w in Wc] == [bits(w) for w in Wp] and [type(v) for w in Wc for v in w] == \
            [type(v) for w in Wp for v in w], (phi, w_max, Wc, Wp)


@needs_native
def test_outer_step_refuses_a_bad_W_and_writes_nothing():
    W = [[0.1, 0.2], (0.3, 0.4)]  # a tuple row cannot be written (the pure step raises too, on its write)
    with pytest.raises(TypeError):
        NATIVE.outer_step([1.0, 1.0], W, 0.1, 0.1, 10.0)
    assert W == [[0.1, 0.2], (0.3, 0.4)]
    with pytest.raises(TypeError):  # the same error from the pure step (which has written row 0 by then)
        outer_step_pure([1.0, 1.0], [[0.1, 0.2], (0.3, 0.4)], 0.1, 0.1, 10.0)
    with pytest.raises(TypeError):
        FeatureNet(native=True).cnet.law("not a list", (0.1, 0.2), (0.0, 0.0), (0.0, 0.0), 1.0, 1.0, 1.0)


def _controller(name: str, path: str, monkeypatch):
    from dnacd.training.build import build_controller
    monkeypatch.setattr(kernels, "_choice", kernels.Choice(NATIVE if path == "native" else None, "test"))
    # no inner-layer training: the outer layer and the law are what the kernels replace
    return build_controller(name, {"train_inner": False}, seed=1, authority=0.2)


def _trajectory(rng: random.Random, n: int) -> list:
    """n samples (t_us, x, x_dot, x_d, x_d_dot, u_total) near a flown attitude, with a hostile
    value (NaN, inf, huge) now and then and the read-back total at and past the limits."""
    t, out = 0, []
    for _ in range(n):
        t += rng.choice((2500, 2500, 2500, 4000, 60_000))  # 400 Hz, a late sample, a gap past max_dt_s
        s = [rng.gauss(0.0, 0.3) for _ in range(10)]
        if rng.random() < 0.05:
            s[rng.randrange(10)] = rng.choice(HOSTILE)
        if rng.random() < 0.2:
            s[8 + rng.randrange(2)] = rng.choice((1.0, -1.0, 0.2, -0.2, 3.0))
        out.append((t, s[0:2], s[2:4], s[4:6], s[6:8], s[8:10]))
    return out


@needs_native
@pytest.mark.parametrize("name", ["dnac", "dnac_aw", "dnac2"])
def test_controllers_step_bit_for_bit_on_both_paths(name, monkeypatch):
    # Whole controllers through update_pair: the outputs clamped at the authority bound,
    # non-finite samples refused by the contract, W_hat after every step.
    rng = random.Random(name)
    for _ in range(4):
        nat, pure = _controller(name, "native", monkeypatch), _controller(name, "pure", monkeypatch)
        assert nat.net.cnet is not None and pure.net.cnet is None
        for t, x, x_dot, x_d, x_d_dot, u_total in _trajectory(rng, 300):
            a = nat.update_pair(t, x, x_dot, x_d, x_d_dot, u_total)
            b = pure.update_pair(t, x, x_dot, x_d, x_d_dot, u_total)
            assert bits(a) == bits(b), (name, t)
            assert all(abs(v) <= 0.2 for v in a if not math.isnan(v))
            assert [bits(w) for w in nat._W] == [bits(w) for w in pure._W], (name, t)
        assert any(any(v != 0.0 for v in w) for w in nat._W), "the outer layer never adapted"


@pytest.fixture(scope="module")
def golden():
    import importlib.util
    from pathlib import Path
    script = Path(__file__).resolve().parents[1] / "data" / "golden" / "make_golden.py"
    spec = importlib.util.spec_from_file_location("make_golden_pure", script)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    with np.load(mod.FIXTURE) as d:
        ref = {k: d[k] for k in d.files}
    return mod, ref


@pytest.mark.parametrize("name", ["mrac", "dmrac", "dnac", "dnac_aw", "dnac2", "dnac_feedback", "dnac_outer"])
def test_golden_outputs_on_the_pure_path(name, golden, monkeypatch):
    mod, ref = golden
    monkeypatch.setattr(kernels, "_choice", kernels.Choice(None, "test: the pure path"))
    got = mod.run_controller(name, mod.trace())
    want = ref[f"ctl/{name}"]
    if str(ref["meta/platform"]) == mod.platform_fingerprint():
        assert got.tobytes() == want.tobytes(), f"{name}: the pure path's outputs differ from the golden fixture"
    else:
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)


# -- the run-time choice ------------------------------------------------------------------------

def _fresh(monkeypatch, module=None, absent=False, env=None):
    """kernels._choose() with the C module replaced (or absent) and the environment set."""
    monkeypatch.setattr(kernels, "_choice", None)
    if env is None:
        monkeypatch.delenv(kernels.ENV_PURE, raising=False)
    else:
        monkeypatch.setenv(kernels.ENV_PURE, env)
    if absent:
        def no_module():
            raise ImportError("No module named 'dnacd.control._dnac_native'")
        monkeypatch.setattr(kernels, "load", no_module)
    elif module is not None:
        monkeypatch.setattr(kernels, "load", lambda: module)
    return kernels.choice()


_SUM = "plain" if sys.version_info < (3, 12) else "neumaier"  # how this Python's pure forward pass sums


class _OffByOneUlpNet:
    """A C Net stand-in whose forward pass is off by one ulp in its first feature."""

    def __init__(self, spec):
        sizes = [len(spec[0][0][0])] + [len(b) for _, b, _ in spec]
        self._net = FeatureNet(sizes, [a for _, _, a in spec], native=False)
        self._net.set_weights([np.array(v) for w, b, _ in spec for v in (w, b)])

    def forward(self, x):
        z = self._net.forward_pure(x)
        z[0] = math.nextafter(z[0], math.inf)
        return z


def test_fallback_when_the_module_is_absent(monkeypatch, caplog):
    with caplog.at_level(logging.INFO, logger="dnacd.control.kernels"):
        c = _fresh(monkeypatch, absent=True)
        kernels.choice()  # a second ask: no second log line
    assert c.path == "pure" and "not available" in c.reason
    assert kernels.native() is None and FeatureNet().cnet is None
    lines = [r for r in caplog.records if r.name == "dnacd.control.kernels"]
    assert len(lines) == 1 and lines[0].levelno == logging.WARNING and "not available" in lines[0].getMessage()
    assert kernels.status() == {"path": "pure", "reason": c.reason}


def test_fallback_when_the_self_test_fails(monkeypatch):
    fake = types.SimpleNamespace(SUM=_SUM, Net=_OffByOneUlpNet, outer_step=outer_step_pure)
    c = _fresh(monkeypatch, module=fake)
    assert c.path == "pure" and c.reason.startswith("native self-test failed: forward of net 0")


def test_fallback_when_the_self_test_raises(monkeypatch):
    def broken(spec):
        raise RuntimeError("no")
    c = _fresh(monkeypatch, module=types.SimpleNamespace(SUM=_SUM, Net=broken))
    assert c.path == "pure" and c.reason == "native self-test failed: RuntimeError: no"


def test_fallback_where_the_module_sums_otherwise_than_this_python(monkeypatch):
    other = "neumaier" if _SUM == "plain" else "plain"
    fake = types.SimpleNamespace(SUM=other, Net=_OffByOneUlpNet, outer_step=outer_step_pure)
    c = _fresh(monkeypatch, module=fake)
    assert c.path == "pure" and f"sum is {other!r}" in c.reason and f"pure path's {_SUM!r}" in c.reason


@needs_native
def test_the_module_sums_as_this_python():
    assert NATIVE.SUM == _SUM


def test_pure_path_forced_by_the_environment(monkeypatch, caplog):
    with caplog.at_level(logging.INFO, logger="dnacd.control.kernels"):
        c = _fresh(monkeypatch, env="1")
    assert c.path == "pure" and c.reason == f"pure path forced ({kernels.ENV_PURE}=1)"
    assert [r.levelno for r in caplog.records if r.name == "dnacd.control.kernels"] == [logging.INFO]


@needs_native
def test_native_path_taken_when_built_and_self_tested(monkeypatch):
    assert kernels.self_test(NATIVE) is None
    c = _fresh(monkeypatch)
    assert c.path == "native" and c.module is NATIVE
    assert FeatureNet().cnet is not None


def test_the_self_test_catches_one_ulp():
    fake = types.SimpleNamespace(SUM=_SUM, Net=_OffByOneUlpNet, outer_step=outer_step_pure)
    assert kernels.self_test(fake) is not None


def test_dnacd_status_says_which_path_runs():
    from dnacd.service.cli import format_status
    txt = format_status({"kernels": {"path": "pure", "reason": "pure path forced (DNACD_PURE_PYTHON=1)"}})
    assert "kernels:     pure (pure path forced (DNACD_PURE_PYTHON=1))" in txt.splitlines(), txt
