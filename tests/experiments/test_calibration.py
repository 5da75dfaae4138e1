"""The calibration pipeline (experiments/calibration.py, riskgame calibrate): end to end on a tiny grid,
the cache, the fit and its warnings."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from riskgame.models.risk_map import load_risk_map
from riskgame.experiments.calibration import GRIDS, Cell, CellSettings, fit_calibration, run_grid
from riskgame.experiments.sweep import load_cached
from riskgame.service.cli import main

# two thetas x one traffic condition (2 lanes, 25 veh/km/lane, seed 3), 30 s simulated: their zetas differ
TINY = ["--grid", "small", "--thetas=-5,5", "--conditions", "2:25:3", "--test-seeds", "none", "--duration", "30",
        "--jobs", "2", "--no-progress"]


def _record(theta, zeta, seed, lanes=3, density=20.0):
    return {"cell": {"theta": theta, "lanes": lanes, "density": density, "seed": seed}, "zeta": zeta,
            "driving": {"lane_changes": 0, "speed_mean": 30.0, "leader_distance_median": 20.0},
            "bridge": {"collisions": 0}}


def test_end_to_end_tiny_grid_and_resume(tmp_path, capsys):
    out, cache = tmp_path / "map.json", tmp_path / "cells"
    args = ["calibrate", *TINY, "--out", str(out), "--cache", str(cache)]
    assert main(args) == 0
    text = capsys.readouterr().out
    assert "2 runs (2 computed, 0 cached)" in text
    assert "theta = " in text and "R^2" in text and "class boundaries (zeta)" in text
    m = load_risk_map(out)
    assert m.provenance["source"] == "calibration" and m.provenance["n_points"] == 2
    assert "riskgame calibrate" in m.provenance["command"] and "--conditions 2:25:3" in m.provenance["command"]
    assert m.provenance["seeds"]["train_seeds"] == [3]
    theta, _ = m.theta(3.5)
    assert math.isfinite(theta) and m.classify(3.5) in m.classes
    assert out.with_suffix(".png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    pts = json.loads(out.with_suffix(".points.json").read_text())
    assert len(pts["runs"]) == 2 and all(r["zeta"] is not None for r in pts["runs"])
    assert all(r["bridge"]["plans_applied"] > 250 for r in pts["runs"])
    assert len(list(cache.glob("*.json"))) == 2
    # a second run computes nothing and refits the same map
    assert main(args) == 0
    assert "2 runs (0 computed, 2 cached)" in capsys.readouterr().out
    again = load_risk_map(out)
    assert (again.beta1, again.beta0) == (m.beta1, m.beta0)


def test_cache_is_keyed_by_settings(tmp_path):
    """One sweep cell per run, keyed by the run and the shared settings; a cached record is
    returned without starting a cluster; an unreadable entry is not used."""
    from riskgame.experiments.calibration import sweep_cell
    from riskgame.experiments.sweep import _cache_path, _store

    cell, settings = Cell(1.0, 3, 20.0, 4), CellSettings(duration_s=10.0)
    job = sweep_cell(cell, settings)
    rec = {"schema": "riskgame.calibration_cell/1", "key": cell.key, "settings_digest": settings.digest, "zeta": 3.2,
           "cell": cell.to_json(), "wall_s": 1.0}
    _store(tmp_path, job, rec)
    assert load_cached(tmp_path, job) == rec
    other = CellSettings(duration_s=20.0)
    assert sweep_cell(cell, other).key != job.key and load_cached(tmp_path, sweep_cell(cell, other)) is None
    # every cell cached: run_grid starts no cluster (the scheduler address would fail to connect)
    run = run_grid([cell], settings, tmp_path, workers=2, scheduler="tcp://127.0.0.1:1")
    assert (run.computed, run.cached, run.records) == (0, 1, [rec])
    _cache_path(tmp_path, job).write_text("{not json")
    assert load_cached(tmp_path, job) is None


def test_fit_on_synthetic_records_with_held_out_seeds(rng):
    recs = []
    for seed in range(4):
        for theta in np.linspace(-5, 5, 11):
            recs.append(_record(float(theta), float((3.65 - theta) / 0.76 + rng.normal(0, 0.1)), seed))
    cal = fit_calibration(recs, test_seeds=(3,), command="riskgame calibrate --test")
    m = cal.risk_map
    assert m.beta1 == pytest.approx(-0.76, abs=0.05) and m.r2 > 0.95
    assert len(cal.train) == 33 and len(cal.test) == 11
    assert cal.summary["test"]["r2"] > 0.9 and cal.summary["warnings"] == []
    assert m.provenance["seeds"]["test_seeds"] == [3] and m.provenance["command"] == "riskgame calibrate --test"
    assert len(m.thresholds) == 3 and m.classes[0] == "very conservative"
    assert cal.summary["test"]["class_accuracy"] >= 0.8 and cal.summary["test"]["classes_n"] == 4


def test_class_accuracy_is_near_chance_when_zeta_ignores_theta(rng):
    """Held-out runs whose zeta has nothing to do with their theta are classified at about chance
    (1/4); the same runs with the line's zeta nearly all correctly."""
    recs = [_record(float(t), float(rng.uniform(3.0, 4.0)), seed) for seed in range(8) for t in np.linspace(-5, 5, 11)]
    acc = fit_calibration(recs, test_seeds=(6, 7)).summary["test"]["class_accuracy"]
    assert acc < 0.5


def test_fit_says_loudly_when_the_relation_is_not_the_papers():
    recs = [_record(t, 3.0 + 0.01 * (t + 5) + 0.02 * (k % 2), k) for k in range(2) for t in (-5.0, 0.0, 5.0)]
    cal = fit_calibration(recs)
    warnings = " ".join(cal.summary["warnings"])
    assert "WRONG SIGN" in warnings and "NARROW ZETA RANGE" in warnings
    assert "WARNING" in cal.risk_map.provenance["notes"]
    with pytest.raises(ValueError, match="all equal"):
        fit_calibration([_record(t, 3.0, 0) for t in (-5.0, 5.0)])


def test_grids_are_what_the_help_says():
    small, full = GRIDS["small"], GRIDS["full"]
    assert len(small.cells()) == 20 and small.settings.duration_s == 40.0
    assert len(full.thetas) == 11 and full.thetas[0] == -5.0 and full.thetas[-1] == 5.0
    assert {l for l, _, _ in full.conditions} == {2, 3, 4} and len({d for _, d, _ in full.conditions}) == 3
    assert set(full.test_seeds) <= set(full.seeds)
    dense = GRIDS["dense"]  # the lane-changes traffic on seeds of its own
    assert len(dense.cells()) == 66 and dense.settings.humans == 20 and set(dense.test_seeds) <= set(dense.seeds)
    assert {(l, d) for l, d, _ in dense.conditions} == {(3, 30.0)}


def test_humans_setting_keys_the_cache_and_leaves_old_keys_alone():
    """The number of humans is part of the key when set; unset, the settings hash as before the
    field existed (cached runs of the small and full grids stay valid)."""
    import hashlib
    import json

    plain = CellSettings()
    old = {k: v for k, v in dataclasses.asdict(plain).items() if k != "humans"}
    assert plain.digest == hashlib.sha256(json.dumps(old, sort_keys=True).encode()).hexdigest()[:10]
    assert CellSettings(humans=20).digest != plain.digest
    assert CellSettings(**CellSettings(humans=20).to_json()) == CellSettings(humans=20)


@pytest.mark.parametrize("extra, message", [
    (["--jobs", "0"], "--jobs"),
    (["--thetas=-9"], "--thetas"),
    (["--conditions", "5:20:0"], "--conditions"),
    (["--conditions", "abc"], "--conditions"),
    (["--test-seeds", "x"], "--test-seeds"),
])
def test_bad_arguments(tmp_path, capsys, extra, message):
    assert main(["calibrate", "--out", str(tmp_path / "m.json"), "--cache", str(tmp_path / "c"), *extra]) == 2
    assert message in capsys.readouterr().err


@pytest.mark.slow
def test_small_grid(tmp_path, capsys):
    out = tmp_path / "map.json"
    assert main(["calibrate", "--grid", "small", "--jobs", "2", "--out", str(out), "--cache", str(tmp_path / "c"),
                 "--no-progress"]) == 0
    m = load_risk_map(out)
    assert m.provenance["n_points"] == 15 and m.provenance["test"]["n"] == 5
