"""CMetric validation (experiments/cmetric_validation.py, riskgame validate-cmetric) and the fast-lane scene."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from riskgame.experiments.cmetric_validation import (BASELINES, CELL_KIND, ValidationRun, ValidationSettings, evaluate,
                                                     fastlane_ranking, fastlane_run, plan_runs, scoring_fingerprint,
                                                     validation_cells)
from riskgame.experiments.highwayenv_population import available
from riskgame.models.cmetric import CMetricParams
from riskgame.models.cmetric_driver import INDICATORS
from riskgame.models.trajectory_io import read_log
from riskgame.service.cli import main


def _records(rng, source="sumo-highway", n_runs=3, n=12, noise=0.05):
    recs = []
    for k in range(n_runs):
        a = rng.uniform(0, 1, n)
        humans = []
        for i in range(n):
            z = 3.0 + a[i] + rng.normal(0, noise)
            ind = {name: float(a[i] + rng.normal(0, 0.3)) for name in INDICATORS}
            humans.append({"id": f"h{i}", "aggressiveness": float(a[i]), "zeta": z, "zeta_paper": float(rng.random()),
                           "confidence": 1.0, "indicators": ind,
                           "baselines": {b: float(rng.random()) for b in BASELINES}})
        humans.append({"id": "blip", "aggressiveness": 0.5, "zeta": None, "zeta_paper": None, "confidence": 0.0,
                       "indicators": {}, "baselines": {}})
        run = ValidationRun(source, k, 3, 20.0, n)
        recs.append({"run": {"source": source, "seed": k, "lanes": 3, "density": 20.0, "humans": n}, "key": run.key,
                     "condition": run.condition, "humans": humans})
    return recs


def test_evaluate_on_synthetic_scores(rng):
    recs = _records(rng) + _records(rng, source="highway-env")
    r = evaluate(recs)
    cond = "sumo-highway lanes 3 density 20"
    z = r.conditions[cond]["scores"]["zeta"]
    assert z["rho"] > 0.9 and z["auc"] > 0.95 and r.conditions[cond]["n"] == 36 and r.n_unscored == 6
    assert abs(r.conditions[cond]["scores"]["mean_speed"]["rho"]) < 0.5  # random baselines
    v = r.verdict(cond)
    assert v["rho_target"] and v["auc_target"] and v["beats_baselines"]
    # the learned combination is fitted on SUMO and scores the highway-env humans too
    assert r.conditions["highway-env lanes 3 density 20"]["scores"]["learned"]["rho"] > 0.5
    assert set(r.learned_coefficients) == set(INDICATORS)
    noisy = evaluate(_records(rng, noise=2.0))
    assert noisy.conditions[cond]["scores"]["zeta"]["rho"] < z["rho"]


def test_plan_runs_covers_every_condition():
    runs = plan_runs(2)
    assert len(runs) == 2 * (6 + 2 + 6) and len(set(runs)) == len(runs)
    assert {r.source for r in runs} == {"sumo-highway", "sumo-merge", "highway-env"}
    assert {r.lanes for r in runs if r.source == "sumo-highway"} == {2, 3, 4}
    assert min(r.seed for r in runs if r.source.startswith("sumo")) == 100  # held out from tuning (200-211)
    with pytest.raises(ValueError, match="unknown source"):
        plan_runs(1, sources=("ngsim",))


def test_validate_cmetric_tiny(tmp_path, capsys):
    report = tmp_path / "docs" / "validation.md"
    out = tmp_path / "val"
    sources = "sumo-highway" + (",highway-env" if available() is None else "")
    assert main(["validate-cmetric", "--seeds-per-condition", "1", "--sources", sources, "--lanes", "2",
                 "--densities", "30", "--duration", "15", "--no-fastlane", "--jobs", "2", "--out", str(out),
                 "--report", str(report), "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "sumo-highway lanes 2 density 30" in text
    data = json.loads((out / "cmetric_validation.json").read_text())
    cond = data["result"]["conditions"]["sumo-highway lanes 2 density 30"]
    assert cond["n"] >= 15 and math.isfinite(cond["scores"]["zeta"]["rho"])
    assert all(-1 <= s["rho"] <= 1 for s in cond["scores"].values() if s["rho"] is not None)
    assert all(np.isfinite(h["zeta"]) for r in data["runs"] for h in r["humans"] if h["zeta"] is not None)
    assert (out / "cmetric_validation.png").read_bytes()[:4] == b"\x89PNG"
    md = report.read_text()
    assert "riskgame validate-cmetric --seeds-per-condition 1" in md and "time headway" in md
    assert "../val/cmetric_validation.png" in md
    # the runs were cells of the sweep engine: a rerun takes every one from the cache, same results
    assert len(list((out / "cache").glob("*.json"))) == len(data["runs"])
    assert main(["validate-cmetric", "--seeds-per-condition", "1", "--sources", sources, "--lanes", "2",
                 "--densities", "30", "--duration", "15", "--no-fastlane", "--jobs", "2", "--out", str(out),
                 "--no-progress"]) == 0
    assert f"{len(data['runs'])} of {len(data['runs'])} cells from the cache" in capsys.readouterr().out
    again = json.loads((out / "cmetric_validation.json").read_text())
    assert again["runs"] == data["runs"]


def test_cells_are_keyed_by_run_settings_and_scoring_code():
    runs = plan_runs(1, sources=("sumo-merge",))
    cells = validation_cells(runs, ValidationSettings(), fastlane=True)
    assert [c.kind for c in cells] == [CELL_KIND] * 3 and cells[-1].params["task"] == "fastlane"
    assert len({c.key for c in cells}) == 3
    assert cells[0].params["code"] == scoring_fingerprint() and len(scoring_fingerprint()) == 16
    other = validation_cells(runs, ValidationSettings(duration_s=30.0))
    assert other[0].key != cells[0].key


def test_a_fast_lane_sumo_scene_does_not_rank_its_drivers_aggressive(tmp_path):
    """Dense 3-lane SUMO highway, left lane 36 m/s against 25 m/s, every driver of aggressiveness 0.5."""
    import concurrent.futures as cf
    import multiprocessing as mp

    with cf.ProcessPoolExecutor(1, mp_context=mp.get_context("spawn")) as pool:  # libsumo: own process
        log_dir = pool.submit(fastlane_run, 0, tmp_path / "fastlane", duration_s=30.0).result()
    log = read_log(log_dir / "trajectories.csv")
    driver = fastlane_ranking(log, CMetricParams())
    paper = fastlane_ranking(log, CMetricParams(definition="paper"))
    assert driver["n_fast"] >= 5 and driver["n"] - driver["n_fast"] >= 10
    assert driver["auc_fast_lane"] < 0.7  # 0.5: the lane is not scored
    assert paper["auc_fast_lane"] > driver["auc_fast_lane"] + 0.1  # the paper definition scores the lane


@pytest.mark.parametrize("extra, message", [
    (["--seeds-per-condition", "0"], "--seeds-per-condition"),
    (["--lanes", "5"], "--lanes"),
    (["--densities", "0"], "--densities"),
    (["--sources", "ngsim"], "--sources"),
    (["--jobs", "0"], "--jobs"),
])
def test_bad_arguments(tmp_path, capsys, extra, message):
    assert main(["validate-cmetric", "--out", str(tmp_path), *extra]) == 2
    assert message in capsys.readouterr().err


def test_the_baselines_keep_their_own_radii():
    """The trivial baselines are fixed definitions: lane mates and lane leader within 100 m, whatever
    CMetric's tuned radii (so the baseline columns stay comparable across CMetric changes)."""
    from riskgame.experiments.cmetric_validation import BASELINE_PARAMS

    assert BASELINE_PARAMS.flow_radius == 100.0 and BASELINE_PARAMS.leader_radius == 100.0
