"""`riskgame reproduce safety --grid tiny` end to end: real SUMO runs, planner and reference ego
on the same seeds, on a one-worker local Dask cluster (the CI-sized stress test)."""

from __future__ import annotations

import csv
import json

from riskgame.experiments.runner import reproduce


def test_tiny_safety_grid_reports_planner_against_reference(tmp_path):
    from distributed import Client, LocalCluster

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=":0") as cluster:
        with Client(cluster) as client:
            s = reproduce(["safety"], "tiny", tmp_path, client=client, progress=False, command="pytest")["safety"]
    d = tmp_path / "safety"
    runs = list(csv.DictReader(open(d / "runs.csv")))
    assert sorted((r["scene"], r["driver"]) for r in runs) == [("highway", "plan"), ("highway", "sumo"),
                                                              ("merge", "plan"), ("merge", "sumo")]
    for r in runs:
        assert int(r["collisions"]) == int(r["collisions_ego_caused"]) + int(r["collisions_into_ego"]) + int(r["collisions_other"])
        assert float(r["mean_speed_m_s"]) > 5 and r["ax_max"] != "" and r["jerk_p95"] != ""
        assert (int(r["plans"]) > 0) == (r["driver"] == "plan")  # the reference ego runs no planner
    pairs = list(csv.DictReader(open(d / "pairs.csv")))
    assert len(pairs) == 2 and all(float(p["speed_ratio"]) > 0 for p in pairs)
    report = (d / "report.md").read_text()
    assert "0 ego-caused collisions" in report and "SUMO reference" in report and "## What holds" in report
    assert (d / "safety.png").is_file() and json.loads((d / "summary.json").read_text())["experiment"] == "safety"
    assert s["verdict_ego_caused"] in ("holds", "does not hold") and s["planner"]["runs"] == 2
