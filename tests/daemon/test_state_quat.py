"""euler_to_quat is the inverse of quat_to_euler (used for the telemetry pose)."""

import math

import numpy as np

from dnacd.core.attitude import euler_to_quat, quat_to_euler


def test_euler_quat_round_trip():
    rng = np.random.default_rng(0)
    for _ in range(200):
        r, p, y = rng.uniform(-3.0, 3.0), rng.uniform(-1.5, 1.5), rng.uniform(-3.1, 3.1)
        q = euler_to_quat(r, p, y)
        assert math.isclose(sum(c * c for c in q), 1.0, rel_tol=1e-12)
        np.testing.assert_allclose(quat_to_euler(*q), (r, p, y), atol=1e-9)
