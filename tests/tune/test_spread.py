"""Tuning spread on small synthetic tuned files and eval records (no optuna, no flights)."""

import json

import pytest

from dnacd.tools.tune import spread
from tests.eval.test_report import campaign


def _entry(best, gamma_w, sampler=None, **kw):
    cmd = "dnacd tune --scenario exp1_circle --trials 30" + (f" --sampler-seed {sampler}" if sampler is not None else "")
    e = {"controller": "dnac2", "base": "pid_i", "backend": "python", "scenario_name": "exp1_circle",
         "seeds": [100, 101], "duration_s": 30.0, "trials": 30, "controller_params": {}, "scenario": {},
         "params": {"gamma_w": gamma_w}, "best_l2_deg": best, "command": cmd}
    e.update(kw)
    return e


def _write(tmp_path, name, labels):
    p = tmp_path / name
    p.write_text(json.dumps({"format": 1, "labels": labels}))
    return p


def test_spread_of_two_sampler_seeds_with_their_evaluations(tmp_path, capsys):
    a = _write(tmp_path, "a.json", {"dnac2+pid_i": _entry(0.50, 3.0), "pid_i": _entry(1.00, 1.0),
                                    "mrac": _entry(2.0, 1.0)})
    b = _write(tmp_path, "b.json", {"dnac2+pid_i": _entry(0.55, 9.0, sampler=1), "pid_i": _entry(1.00, 1.0, 1,
                                                                                                  seeds=[100])})
    from dnacd.tools.tune import tunedfile

    ea = campaign({"dnac2+pid_i": (0.50, "dnac2", "pid_i"), "pid_i": (1.0, "none", "pid_i")}, seeds=6, rng_seed=1)
    eb = campaign({"dnac2+pid_i": (0.60, "dnac2", "pid_i"), "pid_i": (1.0, "none", "pid_i")}, seeds=6, rng_seed=1)
    s = spread.spread(tunedfile.load(a), tunedfile.load(b), ea, eb)
    rows = {r["label"]: r for r in s["rows"]}
    assert list(rows) == ["dnac2+pid_i", "pid_i"] and s["only_a"] == ["mrac"] and s["only_b"] == []
    r = rows["dnac2+pid_i"]
    assert r["sampler_seed"] == [0, 1] and r["best_l2_deg"] == [0.50, 0.55]
    assert r["diff_deg"] == pytest.approx(0.05) and r["diff_pct"] == pytest.approx(10.0)
    assert r["setup_differs"] == [] and r["params"] == {"gamma_w": [3.0, 9.0]}
    assert rows["pid_i"]["setup_differs"] == ["seeds"]  # not a sampler-only spread: said so
    (e,) = r["eval"]
    # the same seeds' shared offsets: B is 0.1 deg higher on every seed -> about -20 %, interval below zero
    assert e["seeds_paired"] == 6 and e["reduction_b_vs_a_pct"][0] == pytest.approx(-20.0, abs=3.0)
    assert e["reduction_b_vs_a_pct"][2] < 0 and e["l2_a"][0] < e["l2_b"][0]
    md = spread.markdown(s)
    assert "| dnac2+pid_i | 0, 1 | 0.5 | 0.55 | 0.05 | 10 | no |" in md
    assert "| pid_i | 0, 1 | 1 | 1 | 0 | 0 | seeds |" in md and "Tuned in A only: `mrac`" in md
    # the command: objectives only without --eval; JSON written
    out = tmp_path / "s.json"
    assert spread.main([str(a), str(b), "--json", str(out)]) == 0
    assert "dnac2+pid_i" in capsys.readouterr().out and json.loads(out.read_text())["rows"][0]["eval"] == []
    assert spread.main([str(a), str(tmp_path / "missing.json")]) == 2


def test_sampler_seed_from_the_command():
    assert spread.sampler_seed({"command": "dnacd tune --sampler-seed 7 --trials 3"}) == 7
    assert spread.sampler_seed({"command": "dnacd tune --sampler-seed=12"}) == 12
    assert spread.sampler_seed({}) == 0


def test_best_of_two_tunings_keeps_each_labels_lower_objective(tmp_path, capsys):
    a = _write(tmp_path, "a.json", {"indi+pid_ff": _entry(0.25, 1.0), "pid_ff": _entry(0.28, 2.0),
                                    "mrac+pid_ff": _entry(0.30, 3.0)})
    b = _write(tmp_path, "b.json", {"indi+pid_ff": _entry(0.23, 7.0, sampler=1), "pid_ff": _entry(0.36, 8.0, 1),
                                    "l1+pid_ff": _entry(0.4, 5.0, 1)})
    out = tmp_path / "best.json"
    assert spread.main([str(a), str(b), "--best", str(out)]) == 0
    assert "best of two: indi+pid_ff B, pid_ff A" in capsys.readouterr().out
    from dnacd.tools.tune import tunedfile

    doc = tunedfile.load(out)  # a tuned file dnacd eval --tuned reads
    labs = doc["labels"]
    assert labs["indi+pid_ff"]["params"] == {"gamma_w": 7.0} and labs["indi+pid_ff"]["best_of"]["chosen"] == "b"
    assert labs["indi+pid_ff"]["best_of"]["sampler_seeds"] == [0, 1]
    assert labs["pid_ff"]["params"] == {"gamma_w": 2.0} and labs["pid_ff"]["best_of"]["chosen"] == "a"
    assert "best_of" not in labs["mrac+pid_ff"] and "best_of" not in labs["l1+pid_ff"]  # one file only: as is
    # other settings: the objectives are not comparable, and it says which label and field
    c = _write(tmp_path, "c.json", {"pid_ff": _entry(0.1, 1.0, 1, duration_s=10.0)})
    assert spread.main([str(a), str(c), "--best", str(tmp_path / "x.json")]) == 2
    assert "'pid_ff'" in capsys.readouterr().err and not (tmp_path / "x.json").exists()
