"""Pure figures of the latency bench (dnacd.tools.bench.stats)."""

import numpy as np

from dnacd.tools.bench.stats import in_windows, latency_figures, merge_windows, ratio, split_training


def test_latency_figures_ignore_unanswered_and_count_them():
    lat_ns = np.array([1000, 2000, -1, 3000, 4000, -1], dtype=np.int64)
    f = latency_figures(lat_ns)
    assert f["sent"] == 6 and f["answered"] == 4
    assert f["p50_us"] == 2.5
    assert f["max_us"] == 4.0
    assert f["p50_us"] <= f["p99_us"] <= f["p999_us"] <= f["max_us"]


def test_latency_figures_none_answered():
    f = latency_figures(np.array([-1, -1]))
    assert f["answered"] == 0 and f["p99_us"] is None and f["max_us"] is None


def test_windows_inclusive_and_open_end():
    t = np.array([1000, 2000, 3000, 4000, 5000, 6000])
    m = in_windows(t, [[2000, 3000], [5000, None]])
    assert m.tolist() == [False, True, True, False, True, True]


def test_merge_windows_keeps_closed_end_and_old_cycles():
    seen = {}
    merge_windows(seen, [[1000, 2000], [5000, None]])
    merge_windows(seen, [[5000, 6000], [9000, None], "junk", [1, 2, 3]])
    assert seen == {1000: 2000, 5000: 6000, 9000: None}
    merge_windows(seen, [[5000, None]])  # a stale poll never reopens a closed window
    assert seen[5000] == 6000


def test_split_training_partitions_the_samples():
    t = np.arange(1, 11) * 1000
    lat = np.array([100, 100, 9000, 9000, 100, 100, 100, -1, 100, 100]) * 1000
    s = split_training(t, lat, [[3000, 4000], [20000, 30000]])
    assert s["training"]["sent"] == 2 and s["training"]["p50_us"] == 9000.0
    assert s["outside"]["sent"] == 8 and s["outside"]["answered"] == 7
    assert s["training_windows"] == 1  # the second window lies after the run


def test_ratio():
    assert ratio(3.0, 2.0) == 1.5
    assert ratio(None, 2.0) is None and ratio(1.0, 0) is None
