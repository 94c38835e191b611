"""The callgrind driver (dnacd/tools/bench/ticks.py) marks its measured window
with exactly two os.getppid() calls, the edges --dump-before='os_getppid*' cuts at."""

from __future__ import annotations

import pytest

from dnacd.tools.bench import ticks


@pytest.mark.parametrize("target", ["none", "echo"])
def test_the_window_has_one_mark_at_each_end(target, monkeypatch):
    calls = []
    monkeypatch.setattr(ticks.os, "getppid", lambda: calls.append(1) or 1)
    assert ticks.main(["5", target]) == 0
    assert len(calls) == 2


def test_set_reaches_the_controller():
    pl = ticks.pipeline("dnac", ["controller.dnac.train_inner=false", "controller.dnac.K=3.5"])
    try:
        assert pl.core.controller.learner is None and pl.core.controller.p.K == 3.5
    finally:
        pl.core.controller.close()
