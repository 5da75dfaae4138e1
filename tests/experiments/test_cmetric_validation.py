"""CMetric validation against known aggressiveness (experiments/cmetric_validation.py, riskgame validate-cmetric)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from riskgame.service.cli import main
from riskgame.experiments.cmetric_validation import ValidationRun, evaluate, plan_runs


def _records(rng, n_runs=3, n=11, noise=0.05):
    recs = []
    for k in range(n_runs):
        a = rng.uniform(0, 1, n)
        z = 3.0 + a + rng.normal(0, noise, n)
        recs.append({"run": {"seed": k, "lanes": 3, "density": 20.0}, "key": f"r{k}",
                     "humans": [{"id": f"h{i}", "aggressiveness": float(a[i]), "zeta": float(z[i])} for i in range(n)]
                     + [{"id": "blip", "aggressiveness": 0.5, "zeta": None}]})
    return recs


def test_evaluate_on_synthetic_scores(rng):
    r = evaluate(_records(rng))
    assert r.rho > 0.9 and r.auc > 0.95 and r.n == 33 and r.n_unscored == 3
    assert 0 < r.terciles[0] < r.terciles[1] < 1
    assert set(r.rho_per_run) == {"r0", "r1", "r2"} and r.rho_per_run_mean > 0.9
    noisy = evaluate(_records(rng, noise=2.0))
    assert noisy.rho < r.rho


def test_evaluate_degenerate():
    r = evaluate([{"run": {"seed": 0, "lanes": 2, "density": 10.0}, "key": "x",
                   "humans": [{"id": "h0", "aggressiveness": 0.1, "zeta": 3.0}]}])
    assert r.rho is None and r.auc is None and r.n == 1


def test_plan_runs_cycles_lanes_and_densities():
    runs = plan_runs(range(100, 106), (2, 3, 4), (12.0, 20.0))
    assert runs[0] == ValidationRun(100, 2, 12.0) and runs[3] == ValidationRun(103, 2, 20.0)
    assert {r.lanes for r in runs} == {2, 3, 4}


def test_validate_cmetric_tiny(tmp_path, capsys):
    report = tmp_path / "docs" / "validation.md"
    out = tmp_path / "val"
    assert main(["validate-cmetric", "--seeds", "100,101", "--lanes", "2", "--densities", "30", "--duration", "20",
                 "--jobs", "2", "--out", str(out), "--report", str(report), "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "Spearman rho(a, zeta) =" in text and "tercile AUC =" in text
    data = json.loads((out / "cmetric_validation.json").read_text())
    res = data["result"]
    assert res["n"] == 22 and math.isfinite(res["rho"]) and math.isfinite(res["auc"])
    assert -1 <= res["rho"] <= 1 and 0 <= res["auc"] <= 1
    assert all(np.isfinite(h["zeta"]) for r in data["runs"] for h in r["humans"] if h["zeta"] is not None)
    assert (out / "cmetric_validation.png").read_bytes()[:4] == b"\x89PNG"
    md = report.read_text()
    assert "riskgame validate-cmetric --seeds 100,101" in md and "Spearman rho" in md
    assert "../val/cmetric_validation.png" in md


@pytest.mark.parametrize("extra, message", [
    (["--seeds", "a"], "--seeds"),
    (["--lanes", "5"], "--lanes"),
    (["--densities", "0"], "--densities"),
    (["--jobs", "0"], "--jobs"),
])
def test_bad_arguments(tmp_path, capsys, extra, message):
    assert main(["validate-cmetric", "--out", str(tmp_path), *extra]) == 2
    assert message in capsys.readouterr().err
