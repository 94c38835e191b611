"""Smoke test of ``dnacd bench split``: the real command, the real echo and
daemon (wrapped by their counting child entry) against the bench vehicle,
1 s at 200 Hz. Checks that the split adds up and names the parts, never an
absolute time (figures belong to the benchmark); and the two-rate fit on
made-up points, where the answer is known."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from dnacd.tools.bench.split import fit_two_rates

REPO = Path(__file__).resolve().parents[2]


def test_fit_two_rates_recovers_a_line():
    # 2 M instructions per second plus 300 k per answer, at 25 and 50 answers/s
    a = {"answered": 500, "window_s": 20.0, "instructions_per_s": 2e6 + 300e3 * 25}
    b = {"answered": 1000, "window_s": 20.0, "instructions_per_s": 2e6 + 300e3 * 50}
    assert fit_two_rates(a, b) == {"per_answer_k": 300.0, "per_second_M": 2.0}
    with pytest.raises(ValueError, match="same answer rate"):
        fit_two_rates(a, dict(a))


@pytest.mark.e2e
@pytest.mark.slow
def test_split_smoke_fields(tmp_path):
    out = tmp_path / "s.json"
    p = subprocess.run([sys.executable, "-m", "dnacd", "bench", "split", "--rate", "200", "--duration", "1",
                        "--rounds", "1", "--controllers", "none", "--segments", "--framings", "native,pure",
                        "--json", str(out)],
                       cwd=str(REPO), capture_output=True, text=True, timeout=240)
    assert p.returncode == 0, p.stderr[-3000:]
    runs = {r["companion"]: r for r in json.loads(out.read_text())["runs"]}
    assert set(runs) == {"echo", "dnacd-none", "dnacd-none-pyframe"}  # the daemon once per framing
    for name, r in runs.items():
        assert 0 < r["answered"] <= 200, name
        # the main thread's time is the callback's plus the rest, all positive
        assert r["callback_us_per_answer"] > 0 and r["outside_us_per_answer"] > 0, r
        assert r["thread_cpu_us_per_answer"] == pytest.approx(
            r["callback_us_per_answer"] + r["outside_us_per_answer"], abs=0.2), r
        assert r["process_cpu_us_per_answer"] > 0 and r["callbacks_per_answer"] >= 1.0, r
    seg = runs["dnacd-none"]["segments_us_per_answer"]
    assert {"decode", "core:Attitude", "core:AttitudeTarget", "core:Torque", "send", "end_step"} <= set(seg), seg
    assert {"decode > codec", "core:Attitude > state", "core:Attitude > controller",
            "core:Attitude > watchdog.output"} <= set(seg), seg
    # the top-level segments are parts of the callback, each nested one a part of its parent
    top = {k: v for k, v in seg.items() if " > " not in k and not k.startswith("watchdog.")}
    assert sum(top.values()) < runs["dnacd-none"]["callback_us_per_answer"], runs["dnacd-none"]
    for k, v in seg.items():
        if " > " in k:
            assert v <= seg[k.split(" > ")[0]], (k, seg)
    assert "vs echo: process x" in p.stdout, p.stdout


def test_split_refuses_bad_arguments():
    for args, needle in ((["--controllers", "nope"], "--controllers"), (["--callgrind", "25"], "--callgrind"),
                         (["--framings", "native,C"], "--framings"),
                         (["--rounds", "0"], "--rounds")):
        p = subprocess.run([sys.executable, "-m", "dnacd", "bench", "split"] + args, cwd=str(REPO),
                           capture_output=True, text=True, timeout=60)
        assert p.returncode != 0 and needle in p.stderr, (args, p.stderr[-500:])
