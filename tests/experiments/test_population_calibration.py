"""The population calibration (experiments/population_calibration.py, riskgame calibrate --source
population): the fit on drivers of known aggressiveness, its held-out scoring, and end to end on SUMO."""

from __future__ import annotations

import json

import numpy as np
import pytest

from riskgame.experiments.population_calibration import (fit_population, held_out_seeds, plan_population_runs,
                                                         population_points)
from riskgame.experiments.truth import theta_of_aggressiveness, truth_map
from riskgame.models.risk_map import load_risk_map
from riskgame.service.cli import main


def _records(rng, seeds, noise=0.0, n=40, confidence=1.0, source="sumo-highway"):
    out = []
    for seed in seeds:
        a = rng.uniform(0, 1, n)
        z = 3.0 + 5.0 * a + noise * rng.standard_normal(n)
        out.append({"run": {"source": source, "seed": seed}, "condition": f"{source} lanes 3 density 15",
                    "humans": [{"zeta": float(zz), "confidence": confidence, "aggressiveness": float(aa)}
                               for zz, aa in zip(z, a)]})
    return out


def test_a_perfect_cmetric_recovers_the_truth_line():
    """zeta = 3 + 5 a exactly: the fitted line is the truth's (the paper's) line, R^2 = 1."""
    recs = _records(np.random.default_rng(0), range(300, 304))
    cal = fit_population(recs, frozenset({("sumo-highway", 303)}), command="test")
    t = truth_map()
    assert cal.risk_map.beta1 == pytest.approx(t.beta1, abs=1e-9)
    assert cal.risk_map.beta0 == pytest.approx(t.beta0, abs=1e-9)
    assert cal.summary["train"]["r2"] == pytest.approx(1.0) and cal.summary["test"]["r2"] == pytest.approx(1.0)
    assert cal.summary["train"]["n"] == 120 and cal.summary["test"]["n"] == 40
    assert cal.risk_map.provenance["source"] == "population calibration"
    assert cal.risk_map.cmetric_definition == "driver"
    assert cal.risk_map.provenance["seeds"]["test_seeds"] == [303]
    # classes ordered by zeta, the centres' theta falling with it
    centres = np.array(cal.risk_map.centers)
    assert np.all(np.diff(centres[:, 0]) > 0) and np.all(np.diff(centres[:, 1]) < 0)


def test_a_noisy_cmetric_scores_worse_out_of_sample_and_the_other_simulator_is_never_fitted():
    rng = np.random.default_rng(1)
    recs = _records(rng, range(300, 306), noise=1.0)
    other = _records(rng, range(2000, 2002), noise=3.0, source="highway-env")
    test = frozenset({("sumo-highway", 305)})
    cal = fit_population(recs, test, extra=other, command="test")
    alone = fit_population(recs, test, command="test")
    assert (cal.risk_map.beta1, cal.risk_map.beta0) == (alone.risk_map.beta1, alone.risk_map.beta0)
    s = cal.summary
    assert 0.3 < s["test"]["r2"] < 0.95 and s["other_simulator"]["r2"] < s["test"]["r2"]
    assert s["by_source"]["highway-env"]["train"] == {"n": 0}
    assert s["by_source"]["highway-env"]["test"]["n"] == 80
    assert 0.25 < s["test"]["class_accuracy"] <= 1.0 and s["test"]["side_accuracy"] > 0.5


def test_humans_below_the_planner_s_confidence_are_not_fitted():
    rng = np.random.default_rng(2)
    good = _records(rng, range(300, 303))
    bad = _records(rng, range(303, 305), confidence=0.1)
    for h in bad[0]["humans"]:
        h["zeta"] = 8.0  # would drag the line if it were fitted
    pts = population_points(good + bad, 0.5)
    assert len(pts) == 120 and all(p.confidence >= 0.5 for p in pts)
    cal = fit_population(good + bad, frozenset(), command="test")
    assert cal.risk_map.beta1 == pytest.approx(truth_map().beta1, abs=1e-9)
    assert cal.summary["humans_below_confidence"] == 80
    assert pts[0].theta_true == theta_of_aggressiveness(pts[0].aggressiveness)


def test_too_few_humans_is_an_error():
    with pytest.raises(ValueError, match="at least 8"):
        fit_population(_records(np.random.default_rng(3), [300], n=5), frozenset(), command="test")


def test_the_last_repetition_is_held_out_and_the_seeds_are_the_calibration_s_own():
    runs = plan_population_runs(3)
    assert len(runs) == 3 * 8 and min(r.seed for r in runs) == 300
    held = held_out_seeds(runs, 3)
    assert held == {(r.source, r.seed) for r in runs[16:]}
    assert {r.condition for r in runs[16:]} == {r.condition for r in runs}
    with pytest.raises(ValueError):
        plan_population_runs(1)


def test_end_to_end_on_sumo_and_resume(tmp_path, capsys):
    """Two seeds per condition of 20 s SUMO runs: a map on the driver definition with the paper's sign,
    its figure and points; a second call computes nothing."""
    out, cache = tmp_path / "map.json", tmp_path / "cells"
    args = ["calibrate", "--source", "population", "--seeds-per-condition", "2", "--duration", "20", "--jobs", "2",
            "--out", str(out), "--cache", str(cache), "--no-progress"]
    assert main(args) == 0
    text = capsys.readouterr().out
    assert "16 runs (16 computed, 0 cached)" in text and "held-out SUMO humans" in text
    m = load_risk_map(out)
    assert m.cmetric_definition == "driver" and m.beta1 < 0 and m.provenance["source"] == "population calibration"
    assert "--source population" in m.provenance["command"]
    assert out.with_suffix(".png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    pts = json.loads(out.with_suffix(".points.json").read_text())
    assert len(pts["runs"]) == 16 and pts["summary"]["train"]["n"] > 50
    assert main(args) == 0
    assert "16 runs (0 computed, 16 cached)" in capsys.readouterr().out
    assert (load_risk_map(out).beta1, load_risk_map(out).beta0) == (m.beta1, m.beta0)


def test_one_seed_per_condition_is_a_one_line_error(tmp_path, capsys):
    assert main(["calibrate", "--source", "population", "--seeds-per-condition", "1",
                 "--out", str(tmp_path / "m.json")]) != 0
    err = capsys.readouterr().err
    assert "--seeds-per-condition must be at least 2" in err and "Traceback" not in err
