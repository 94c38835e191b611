"""What to fly, on synthetic records (no flights): the recommendation rule, the
delay margin, the CPU cost and the command writing the section into a doc."""

import json

import pytest

from dnacd.tools.eval import whattofly as w
from tests.eval.test_report import campaign

SPEC = {"pid_i": (1.10, "none", "pid_i"), "mrac+pid_i": (1.05, "mrac", "pid_i"),
        "dnac2_feedback+pid_i": (0.60, "dnac2_feedback", "pid_i"), "dnac2+pid_i": (0.40, "dnac2", "pid_i"),
        "dnac+pid_i": (0.55, "dnac", "pid_i")}


def _group(spec, **kw):
    from dnacd.tools.eval import report

    recs = campaign(spec, **kw)
    return recs, report.group(recs)["exp1_circle"]


def test_a_learned_controller_that_beats_the_strongest_baseline_is_recommended():
    _, by = _group(SPEC)
    r = w.recommend(by)
    assert r["recommended"] == "dnac2+pid_i" and r["learned"] and r["beats_baseline"]
    assert r["strongest_baseline"] == "dnac2_feedback+pid_i"  # a feedback-only ablation: a baseline
    m, lo, hi, n = r["margin"]
    assert lo > 0 and n == 10 and m == pytest.approx(100 * (0.60 - 0.40) / 0.60, abs=3.0)
    abl, (s, slo, _, _) = r["learning_share"]
    assert abl == "dnac2_feedback+pid_i" and slo > 0


def test_the_strongest_baseline_is_the_answer_when_no_learned_controller_beats_it():
    """dnac2+pid_i is lower on the mean, but by less than the seeds' noise: its
    interval contains zero, so the baseline is flown and the section says why."""
    spec = dict(SPEC, **{"dnac2+pid_i": (0.595, "dnac2", "pid_i")})
    del spec["dnac+pid_i"]
    recs, by = _group(spec, noise=0.1, shared=0.0)
    r = w.recommend(by)
    assert r["best_learned"] == "dnac2+pid_i" and r["best_learned_margin"][1] < 0 < r["best_learned_margin"][2]
    assert r["recommended"] == "dnac2_feedback+pid_i" and not r["learned"] and not r["beats_baseline"]
    sec = w.section(w.what_to_fly([("x500", recs, [])]))
    assert "| x500 | exp1_circle | python | `dnac2_feedback+pid_i` |" in sec
    assert "no learned controller beats the strongest baseline `dnac2_feedback+pid_i`" in sec
    assert "- (it is the strongest baseline)" in sec and "- (no learned term)" in sec


def test_a_label_with_a_cut_or_a_loss_is_never_recommended():
    recs, by = _group(SPEC)
    for r in recs:
        if r["controller"] == "dnac2+pid_i" and r["seed"] == 3:
            r["cuts"] = {"tracking": 1}
    lost = [{"scenario": "exp1_circle", "controller": "dnac+pid_i", "seed": 10, "backend": "python",
             "link_model_spec": recs[0]["link_model_spec"]}]
    r = w.recommend(by, lost)
    assert r["excluded"] == ["dnac2+pid_i", "dnac+pid_i"] and r["recommended"] == "dnac2_feedback+pid_i"
    # the check can fail: without the cut and the loss it is recommended
    for x in recs:
        x["cuts"] = {}
    assert w.recommend(by)["recommended"] == "dnac2+pid_i"


def _sweep(label, bad_at=None):
    levels = [0.0, 2.5, 5.0, 10.0, 20.0]
    per = {}
    for lv in levels:
        h = {"attitude_l2_deg": 0.5, "beats_none": True, "lost": 0, "would_have_crashed": 0, "cut": 0,
             "tracking_lost": False, "harm_uncut": 0, "flights": 3, "delay_periods_p50": 1.0 + lv / 2.0}
        if bad_at is not None and lv >= bad_at:
            h["cut"] = 1
        per[str(lv)] = h  # JSON's keys: text
    return {"backend": "python", "levels_ms": levels, "rows": [{"controller": label, "levels": per}]}


def test_delay_margin_is_the_largest_added_delay_held_from_zero_up_in_periods():
    d = w.delay_margin(_sweep("dnac2+pid_i", bad_at=10.0), "dnac2+pid_i", 250.0)
    assert d["held_ms"] == 5.0 and d["held_periods"] == pytest.approx(1.25) and not d["all_held"]
    assert d["sample_to_applied_periods_p50"] == pytest.approx(3.5)
    d = w.delay_margin(_sweep("dnac2+pid_i"), "dnac2+pid_i", 400.0)
    assert d["held_ms"] == 20.0 and d["held_periods"] == pytest.approx(8.0) and d["all_held"]
    assert w.delay_margin(_sweep("dnac2+pid_i", bad_at=0.0), "dnac2+pid_i", 250.0)["held_ms"] is None
    assert w.delay_margin(_sweep("x"), "dnac2+pid_i", 250.0) is None


def test_cpu_cost_is_the_step_times_the_rate_plus_a_training_cycle_per_buffer():
    step = {"controllers": {"dnac2": {"p50_us": 20.0}, "dnac2_feedback": {"p50_us": 10.0}},
            "training_ms": {"dnac2": {"numpy": 3.0, "torch": 30.0}}}
    c = w.cpu_cost(step, "dnac2", {}, 250.0)
    assert c["train_ms"] == 3.0 and c["core_pct"] == pytest.approx(0.5 + 0.75)  # 20 us x 250 Hz; 3 ms x 2.5 /s
    assert w.cpu_cost(step, "dnac2", {"train_backend": "torch", "memory": 200}, 250.0)["core_pct"] \
        == pytest.approx(0.5 + 3.75)
    assert w.cpu_cost(step, "dnac2_feedback", {}, 250.0) == {"step_p50_us": 10.0, "train_ms": None,
                                                              "core_pct": pytest.approx(0.25)}
    assert w.cpu_cost(step, "mrac", {}, 250.0) is None


def _write_runs(root, recs):
    for r in recs:
        d = root / "runs" / r["scenario"] / r["controller"] / f"seed{r['seed']}"
        d.mkdir(parents=True, exist_ok=True)
        (d / "metrics.json").write_text(json.dumps(dict(r, ok=True)))


def test_command_writes_the_section_per_airframe_between_the_markers(tmp_path, capsys):
    recs, _ = _group(SPEC)
    ideal = campaign({"pid_i": (1.0, "none", "pid_i")}, link="ideal")
    _write_runs(tmp_path / "a", recs + ideal)
    _write_runs(tmp_path / "b", campaign({"pid_i": (2.0, "none", "pid_i"), "dnac2+pid_i": (1.99, "dnac2", "pid_i")},
                                         noise=0.2, shared=0.0))
    sweep = tmp_path / "sweep"
    _write_runs(sweep, campaign({"none": (1.5, "none", "pid")}, seeds=1))
    (sweep / "delay.json").write_text(json.dumps(_sweep("dnac2+pid_i", bad_at=20.0)))
    step = tmp_path / "step.json"
    step.write_text(json.dumps({"controllers": {"dnac2": {"p50_us": 20.0}}, "training_ms": {"dnac2": {"numpy": 3.0}}}))
    doc = tmp_path / "doc.md"
    doc.write_text(f"# head\n\n{w.BEGIN}\nold\n{w.END}\n\ntail\n")
    rc = w.main([f"x500={tmp_path / 'a'}", f"racer={tmp_path / 'b'}", "--delay", f"x500={sweep}",
                 "--cpu", str(step), "--into", str(doc)])
    assert rc == 0
    text = doc.read_text()
    assert text.startswith("# head\n\n" + w.BEGIN) and text.endswith(w.END + "\n\ntail\n") and "old" not in text
    rows = [line for line in text.splitlines() if line.startswith("| x500") or line.startswith("| racer")]
    assert len(rows) == 2  # the ideal-link group is not an answer
    assert rows[1].startswith("| x500 | exp1_circle | python | `dnac2+pid_i` |")
    assert "2.5 periods (+10 ms; p50 sample -> applied 6.00 periods)" in rows[1]  # the cut at +20 ms
    assert "1.2 % (20 us/step, 3 ms/cycle)" in rows[1]
    assert rows[0].startswith("| racer | exp1_circle | python | `pid_i` |") and "no sweep given" in rows[0]
    assert "racer, exp1_circle, python: no learned controller beats the strongest baseline `pid_i`" in text
    assert w.main([str(tmp_path / "nothing")]) == 2
    (tmp_path / "empty").mkdir()
    assert w.main([str(tmp_path / "empty")]) == 1
    capsys.readouterr()


def test_a_sweep_of_another_tuning_of_the_label_gives_no_delay_margin(tmp_path, capsys):
    """Labels are names: a sweep flown from another tuned file's entry of the same
    label says nothing of this one's delay margin (it is named, not used)."""
    recs, _ = _group(SPEC)
    for r in recs:
        r["params"] = {"K": 5.0} if r["controller"] == "dnac2+pid_i" else {}
    _write_runs(tmp_path / "a", recs)
    for k, gain in (("same", 5.0), ("other", 9.0)):
        sweep = tmp_path / k
        swept = campaign({"dnac2+pid_i@delay0ms": (0.4, "dnac2", "pid_i")}, seeds=1)
        for r in swept:
            r["params"] = {"K": gain}
        _write_runs(sweep, swept)
        (sweep / "delay.json").write_text(json.dumps(_sweep("dnac2+pid_i")))
    out = {}
    for k in ("same", "other"):
        assert w.main([f"x500={tmp_path / 'a'}", "--delay", f"x500={tmp_path / k}"]) == 0
        out[k] = next(line for line in capsys.readouterr().out.splitlines() if line.startswith("| x500"))
    assert "periods (+20 ms" in out["same"]
    assert "the sweep flew another tuning of it" in out["other"] and "periods (+" not in out["other"]


def test_a_label_without_a_delay_margin_is_neither_recommended_nor_the_strongest_baseline(tmp_path, capsys):
    """The lowest-error baseline is cut at the sweep's first added level (less than one
    control period): it is left out, and the next baseline is the reference."""
    spec = {"pid_i": (1.10, "none", "pid_i"), "mrac+pid_i": (0.70, "mrac", "pid_i"),
            "indi+pid_i": (0.50, "indi", "pid_i"), "dnac2+pid_i": (0.55, "dnac2", "pid_i")}
    recs, by = _group(spec)
    r = w.recommend(by, [], {"indi+pid_i": "held +0 ms"})
    assert r["strongest_baseline"] == "mrac+pid_i" and r["recommended"] == "dnac2+pid_i"
    assert r["no_margin"] == {"indi+pid_i": "held +0 ms"} and "indi+pid_i" not in r["excluded"]
    assert w.recommend(by)["recommended"] == "indi+pid_i"  # without the sweep: the fragile one wins
    # through the command: a sweep where indi is cut from +2.5 ms (less than 1 period at 250 Hz)
    _write_runs(tmp_path / "a", recs)
    sweep = tmp_path / "sweep"
    _write_runs(sweep, campaign({"none": (1.5, "none", "pid")}, seeds=1))
    doc = _sweep("dnac2+pid_i")
    doc["rows"] += _sweep("indi+pid_i", bad_at=2.5)["rows"]
    (sweep / "delay.json").write_text(json.dumps(doc))
    assert w.main([f"x500={tmp_path / 'a'}", "--delay", f"x500={sweep}"]) == 0
    text = capsys.readouterr().out
    row = next(line for line in text.splitlines() if line.startswith("| x500"))
    assert row.startswith("| x500 | exp1_circle | python | `dnac2+pid_i` |") and "vs `mrac+pid_i`" in row
    assert "excluded for no delay margin" in text and "`indi+pid_i` (held +0 ms)" in text


def test_two_tunings_compete_as_tagged_labels_each_judged_by_the_sweep_that_flew_it(tmp_path, capsys):
    """DIR:TAG: a second tuning's evaluation joins the group as LABEL:TAG; each label's
    delay margin comes from the sweep that flew its parameters."""
    def runs(spec, gains, seeds=10):
        recs = campaign(spec, seeds=seeds)
        for r in recs:
            r["params"] = {"g": gains.get(r["controller"], 0.0)}
        return recs

    a = {"pid_ff": (0.28, "none", "pid_ff"), "indi+pid_ff": (0.25, "indi", "pid_ff"),
         "dnac2+pid_ff": (0.235, "dnac2", "pid_ff")}
    b = {"pid_ff": (0.32, "none", "pid_ff"), "indi+pid_ff": (0.234, "indi", "pid_ff")}
    _write_runs(tmp_path / "A", runs(a, {"indi+pid_ff": 1.0, "dnac2+pid_ff": 2.0}))
    _write_runs(tmp_path / "B", runs(b, {"indi+pid_ff": 9.0}))
    for k, gains, bad in (("SA", {"indi+pid_ff": 1.0, "dnac2+pid_ff": 2.0}, None), ("SB", {"indi+pid_ff": 9.0}, 2.5)):
        swept = runs({f"{lab}@delay0ms": (0.3, "x", "pid_ff") for lab in gains}, {f"{lab}@delay0ms": g
                                                                                   for lab, g in gains.items()}, 1)
        _write_runs(tmp_path / k, swept)
        doc = {"backend": "python", "levels_ms": [0.0, 2.5, 5.0, 10.0, 20.0], "rows": []}
        for lab in gains:
            doc["rows"] += _sweep(lab, bad_at=bad if lab == "indi+pid_ff" else None)["rows"]
        (tmp_path / k / "delay.json").write_text(json.dumps(doc))
    assert w.main([f"x500={tmp_path / 'A'}", f"x500={tmp_path / 'B'}:s1", "--delay", f"x500={tmp_path / 'SB'}",
                   "--delay", f"x500={tmp_path / 'SA'}"]) == 0
    text = capsys.readouterr().out
    row = next(line for line in text.splitlines() if line.startswith("| x500"))
    # B's INDI has the lowest error but no delay margin; A's INDI holds and is the reference
    assert row.startswith("| x500 | exp1_circle | python | `dnac2+pid_ff` |") and "vs `indi+pid_ff`" in row
    assert ">= 5 periods (+20 ms" in row
    assert "`indi+pid_ff:s1` (held +0 ms)" in text
    # the tag keeps two tunings' records apart (one label would mix them)
    assert w.tag_labels([{"controller": "x"}], "s1") == [{"controller": "x:s1"}] and w.tag_labels([], None) == []
