"""The estimate's share of the attitude error (dnacd.tools.eval.estimate), on synthetic truth columns."""

import math

import numpy as np
import pytest

from dnacd.tools.eval import estimate, metrics


def _cols(n=1000, bias_deg=1.0, track_deg=0.2):
    t = np.linspace(0.0, 10.0, n)
    target = 0.1 * np.sin(t)
    est = target + math.radians(track_deg) * np.sin(7 * t)          # what the loop tracks
    truth = est + math.radians(bias_deg)                               # the estimate is off by a bias
    return {"t_s": t, "roll_target": target, "pitch_target": np.zeros(n), "roll": truth, "pitch": np.zeros(n),
            "roll_est": est, "pitch_est": np.zeros(n)}


def test_split_separates_the_estimates_error_from_tracking():
    s = estimate.split(_cols(), warmup_s=0.0)
    assert s["estimate_l2_deg"] == pytest.approx(1.0, rel=1e-6)
    assert s["tracking_est_l2_deg"] == pytest.approx(0.2 / math.sqrt(2), rel=0.02)  # RMS of a sine
    # truth error = tracking + bias: their squares add (uncorrelated here)
    assert s["attitude_l2_deg"] == pytest.approx(math.hypot(1.0, 0.2 / math.sqrt(2)), rel=0.02)


def test_split_names_a_missing_column_and_an_empty_window():
    c = _cols()
    del c["roll_est"]
    with pytest.raises(metrics.MetricsError, match="roll_est"):
        estimate.split(c, 0.0)
    with pytest.raises(metrics.MetricsError, match="window"):
        estimate.split(_cols(), 99.0)


def test_command_on_a_directory_without_runs(tmp_path, capsys):
    assert estimate.main([str(tmp_path)]) == 2
    assert "no finished runs" in capsys.readouterr().err
