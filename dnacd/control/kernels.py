"""Which per-step kernels run: the C extension or the pure-Python reference.

The DNAC law, its outer-layer update and the feature network's forward pass
exist twice: in Python (dnacd/control/features.py, dnacd/control/dnac.py), the
reference, and in C (dnacd/control/_dnac_native.c, built by setup.py when a
compiler is there), which does the same float operations in the same order.
The C path runs only when

- the module imports (it was built for this Python and platform),
- the pure path is not forced (``DNACD_PURE_PYTHON=1`` in the environment),
- it sums the forward pass as this Python's pure path does (``SUM``: plain
  left-to-right addition up to 3.11; from 3.12 on the pure path uses ``sum()``,
  which is Neumaier's compensated sum there, and so does a module built for it), and
- its start-up self-test gives the Python code's outputs bit for bit on fixed
  inputs, NaN, infinities, huge values and the projection's bound among them
  (a NaN matches any NaN: see _bits).

Otherwise the pure path runs. The choice is made once, at the first use, and
logged once with its reason; :func:`status` reports it (the daemon's status
document, ``dnacd status``).
"""

from __future__ import annotations

import logging
import os
import struct
import sys
from dataclasses import dataclass

__all__ = ["ENV_PURE", "Choice", "choice", "load", "native", "self_test", "status"]

ENV_PURE = "DNACD_PURE_PYTHON"  # "1": the pure-Python path, whatever is built

_log = logging.getLogger("dnacd.control.kernels")


@dataclass(frozen=True)
class Choice:
    module: object | None  # the C module, or None for the pure path
    reason: str

    @property
    def path(self) -> str:
        return "native" if self.module is not None else "pure"


_choice: Choice | None = None


def load():
    """The C module (raises ImportError when it was not built here)."""
    from dnacd.control import _dnac_native
    return _dnac_native


_NAN = b"nan"


def _bits(values) -> list:
    """Each float's 8 bytes (signed zeros, infinities, subnormals distinct), a NaN as
    one class: where two NaNs meet, IEEE 754 leaves open whose sign and payload
    the result keeps, and CPython's own ``a + b`` gives either, depending on
    whether its specialized or generic float add ran."""
    return [_NAN if v != v else struct.pack("<d", float(v)) for v in values]


# Fixed inputs of the self-test: ordinary angles, the signs of zero, a subnormal,
# huge and non-finite values (each layer's tanh / log-sigmoid saturates, NaN propagates).
_XS = [(0.1, -0.2), (0.0, -0.0), (1e-310, -3.0), (1e308, -1e308), (float("inf"), 0.5),
       (float("-inf"), float("nan")), (2.5, 40.0), (-700.0, 710.0)]


def self_test(mod) -> str | None:
    """None when the C kernels give the pure path's outputs bit for bit on the
    fixed inputs; else what differed."""
    from dnacd.control.features import ACTIVATIONS, FeatureNet

    nets = [FeatureNet(seed=3, native=False)]
    nets += [FeatureNet((2, 3, 5, 8), (a, b, c), seed=i, native=False)
             for i, (a, b, c) in enumerate(zip(ACTIVATIONS, ACTIVATIONS[1:] + ACTIVATIONS[:1],
                                               ACTIVATIONS[2:] + ACTIVATIONS[:2]))]
    for k, net in enumerate(nets):
        cnet = mod.Net(net.native_spec())
        for x in _XS:
            want = net.forward_pure(x)
            got = cnet.forward(x)
            if _bits(got) != _bits(want):
                return f"forward of net {k} at x={x}: {got} != {want}"
    from dnacd.control.dnac import law_pure, outer_step_pure  # the reference laws

    net = nets[0]
    cnet = mod.Net(net.native_spec())
    W0 = [[0.3 * (i - 3.5), -0.1 * i] for i in range(net.n_out)]
    for x in _XS:
        for xd, xdd in (((0.0, 0.0), (0.0, 0.0)), ((0.05, float("nan")), (1e300, -2.0)), (x, (0.0, -0.0))):
            for gains in ((1.0, 4.0, 0.1), (0.5, 0.0, 0.0), (3.0, float("inf"), 1e-300)):
                want = law_pure(net, W0, x, xd, xdd, *gains)
                got = cnet.law(W0, x, xd, xdd, *gains)
                if _bits(got[1:]) != _bits(want[1:]) or _bits(got[0]) != _bits(want[0]):
                    return f"law at x={x}, x_d={xd}, x_d_dot={xdd}, gains={gains}: {got} != {want}"
                phi = want[0]
                for ke, w_max in (((1e-3, -2e-3), 10.0), ((50.0, 50.0), 1.0), ((float("nan"), 1.0), 1.0),
                                  ((1e200, -1e200), 1e10), ((0.0, 0.0), 0.0)):
                    Wp = [w[:] for w in W0]
                    Wc = [w[:] for w in W0]
                    outer_step_pure(phi, Wp, ke[0], ke[1], w_max)
                    mod.outer_step(phi, Wc, ke[0], ke[1], w_max)
                    if [_bits(w) for w in Wc] != [_bits(w) for w in Wp]:
                        return f"outer_step at phi={phi}, ke={ke}, w_max={w_max}: {Wc} != {Wp}"
    return None


def _choose() -> Choice:
    if os.environ.get(ENV_PURE, "") == "1":
        return Choice(None, f"pure path forced ({ENV_PURE}=1)")
    try:
        mod = load()
    except ImportError as exc:
        return Choice(None, f"native module not available ({exc})")
    want = "plain" if sys.version_info < (3, 12) else "neumaier"
    if getattr(mod, "SUM", None) != want:
        return Choice(None, f"the native kernels' sum is {getattr(mod, 'SUM', None)!r}, this Python's pure path's "
                            f"{want!r} (a module built for another Python)")
    try:
        problem = self_test(mod)
    except Exception as exc:  # a kernel that raises where Python does not is a failed self-test too
        problem = f"{type(exc).__name__}: {exc}"
    if problem is not None:
        return Choice(None, f"native self-test failed: {problem}")
    return Choice(mod, "native module built and bit-identical to the pure path on its self-test")


def choice() -> Choice:
    """The run-time choice (made and logged once)."""
    global _choice
    if _choice is None:
        c = _choose()
        _choice = c
        quiet = c.module is not None or os.environ.get(ENV_PURE, "") == "1"  # a fallback nobody asked for warns
        (_log.info if quiet else _log.warning)("step kernels: %s (%s)", c.path, c.reason)
    return _choice


def native():
    """The C module when the native path was chosen, else None."""
    return choice().module


def status() -> dict:
    """{"path": "native" | "pure", "reason": why} for the status document."""
    c = choice()
    return {"path": c.path, "reason": c.reason}
