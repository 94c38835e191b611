"""Smoke test of ``dnacd bench latency``: the real command, the real daemon,
both references, 1.5 s at 200 Hz. Checks the output's fields and their
consistency, never an absolute time (figures belong to the benchmark)."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = [pytest.mark.e2e, pytest.mark.slow]

REPO = Path(__file__).resolve().parents[2]
FIELDS = ("rate_hz", "sent", "answered", "p50_us", "p99_us", "p999_us", "max_us", "cpu_percent", "rss_mb")


def _ordered(f: dict) -> bool:
    return f["p50_us"] <= f["p99_us"] <= f["p999_us"] <= f["max_us"]


def test_latency_smoke_fields(tmp_path):
    out = tmp_path / "b.json"
    cmd = [sys.executable, "-m", "dnacd", "bench", "latency", "--rate", "200", "--duration", "1.5",
           "--reference", "echo,naive", "--warmup", "0.2", "--json", str(out), "--keep", str(tmp_path / "k"),
           "--record", str(tmp_path / "rec.json"), "--variant", "py:framing=pure"]
    p = subprocess.run(cmd, cwd=str(REPO), capture_output=True, text=True, timeout=240)
    assert p.returncode == 0, p.stderr[-3000:]
    doc = json.loads(out.read_text())
    runs = {r["target"]: r for r in doc["runs"] if not r.get("variant")}
    assert set(runs) == {"echo", "dnacd", "naive"}
    # The variant flew the same daemon with the Python framing; the plain run with the run-time choice.
    from dnacd.link import native
    (py,) = [r for r in doc["runs"] if r.get("variant") == "py"]
    assert py["env"] == {native.ENV_PURE_FRAMING: "1"} and py["daemon"]["framing"]["path"] == "pure"
    assert runs["dnacd"]["daemon"]["framing"]["path"] == native.status()["path"]
    for name, r in runs.items():
        for k in FIELDS:
            assert r[k] is not None, (name, k)
        assert r["rate_hz"] == 200.0
        assert r["sent"] == 300  # 1.5 s at 200 Hz, every tick of the window accounted for
        assert 0 < r["answered"] <= r["sent"], name
        assert _ordered(r), (name, r)
        assert r["cpu_percent"] > 0 and r["rss_mb"] > 1, name
        assert r["achieved_rate_hz"] > 0
    d = runs["dnacd"]
    assert d["controller"] == "dnac" and d["telemetry"] == "off"
    # The split partitions the window; each side has its own figures.
    assert d["training"]["sent"] + d["outside"]["sent"] == d["sent"]
    assert d["training"]["answered"] + d["outside"]["answered"] == d["answered"]
    for part in (d["training"], d["outside"]):
        assert part["answered"] == 0 or _ordered(part)
    # A buffer fills every 100 samples (0.5 s at 200 Hz): the 1.5 s window saw a training cycle.
    assert d["training_windows"] >= 1 and d["training"]["sent"] > 0
    assert "watchdog_cuts" in d["daemon"] and isinstance(d["daemon"]["trainer_cycles"], int)
    # The daemon (with its trainer worker) uses more memory than the torch-free echo.
    assert d["rss_mb"] > runs["echo"]["rss_mb"]
    # Printed: the table, the ratios, the targets that apply at 200 Hz.
    text = p.stdout
    assert "p99_us" in text and "dnacd/dnac/tel=off" in text and "vs echo: p50 x" in text
    assert "naive/dnacd: p50 x" in text
    assert any(c["target"].startswith("200 Hz dnac/tel=off: naive p99 / dnacd p99") for c in doc["checks"])
    assert any("CPU" in c["target"] for c in doc["checks"])
    # --record: the daemon's distribution, what sim_link's link model draws its compute time from
    rec = json.loads((tmp_path / "rec.json").read_text())
    q = rec["quantiles_us"]
    assert len(q) == 1001 and q == sorted(q) and q[0] > 0 and rec["samples"] == d["answered"]
    assert rec["unanswered"] == d["sent"] - d["answered"] and rec["p50_us"] == pytest.approx(d["p50_us"], abs=0.2)
    assert rec["command"].startswith("dnacd bench latency") and rec["controller"] == "dnac"
    assert rec["framing"]["path"] == native.status()["path"] and rec["kernels"]["path"] in ("native", "pure")
    import numpy as np

    from sim_link.linkmodel import RecordedCompute, load_record

    loaded = load_record(str(tmp_path / "rec.json"))  # the model reads it as it reads sim_link/linkdata/
    draws = [RecordedCompute(loaded["quantiles_us"], 1.0, np.random.default_rng(0)).draw_s() * 1e6 for _ in range(3)]
    assert all(q[0] <= x <= q[-1] for x in draws)


@pytest.mark.parametrize("argv, needle", [
    (["latency", "--rate", "0"], "--rate 0"),
    (["latency", "--reference", "fast"], "'fast'"),
    (["latency", "--controller", "pid9"], "'pid9'"),
    (["latency", "--variant", "py:framing=C"], "framing='C'"),
    (["sweep", "--rates", "200,x"], "200,x"),
])
def test_bad_arguments_are_named(argv, needle):
    p = subprocess.run([sys.executable, "-m", "dnacd", "bench", *argv], cwd=str(REPO),
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2
    assert needle in p.stderr


def test_hotpath_runs_the_real_daemon_path():
    p = subprocess.run([sys.executable, "-m", "dnacd", "bench", "hotpath", "--ticks", "1000",
                        "--controller", "dnac_outer"], cwd=str(REPO), capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr[-3000:]
    assert "echo reference path" in p.stdout and "daemon, controller dnac_outer" in p.stdout
    assert "(1000 offsets sent)" in p.stdout  # every fed ATTITUDE produced an offset (watchdog engaged)
    from dnacd.tools.bench.hotpath import GROUPS
    labels = tuple(label for _, label in GROUPS) + ("other (Python builtins, numpy, math)",)
    shares = [float(line.split("%")[0]) for line in p.stdout.splitlines() if line.strip().endswith(labels)]
    assert len(shares) == len(labels) and abs(sum(shares) - 100.0) < 1.0
