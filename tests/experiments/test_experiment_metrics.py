"""The experiments' metrics, statistics and the theta <-> aggressiveness map (no SUMO)."""

import math

import numpy as np
import pytest

from riskgame.experiments import metrics as M
from riskgame.experiments.cells import Cell
from riskgame.experiments.report import DOES_NOT_HOLD, HOLDS, INCONCLUSIVE, NOT_SIGNIFICANT, verdict_from_interval
from riskgame.experiments.truth import aggressiveness_of_theta, theta_of_aggressiveness, true_class
from riskgame.sumo_scenarios.runlog import TrajectoryTable


def table(steps, x, y, vid="v"):
    n = len(steps)
    return TrajectoryTable(step=np.array(steps), time=np.array(steps) * 0.1, id=np.array([vid] * n),
                           role=np.array(["human"] * n), x=np.array(x, float), y=np.array(y, float),
                           speed=np.zeros(n), heading=np.zeros(n), accel=np.zeros(n), edge=np.array(["e"] * n),
                           lane_index=np.zeros(n, np.int64), lane_pos=np.zeros(n), lateral_offset=np.zeros(n),
                           length=np.full(n, 5.0), width=np.full(n, 1.8), aggressiveness=np.full(n, np.nan))


def test_pair_metrics_gap_only_when_overlapping_across_the_road():
    a = table([0, 1, 2], [0, 10, 20], [-4.8, -3.0, -1.6])
    b = table([0, 1, 2], [3, 18, 30], [-1.6, -1.6, -1.6])
    m = M.pair_metrics(a, b)
    # step 0: side by side 3.2 m apart (no overlap across the road); steps 1, 2: gaps 3 and 5 m
    assert m["min_gap_m"] == pytest.approx(3.0)
    assert m["min_box_distance_m"] == pytest.approx(math.hypot(0.0, 3.2 - 1.8))
    assert m["min_centre_distance_m"] == pytest.approx(math.hypot(3, 3.2))
    assert math.isnan(M.pair_metrics(table([0], [0], [0]), table([0], [0], [3.2]))["min_gap_m"])


def test_ahead_at():
    a, b = table([0, 1], [0, 10], [0, 0]), table([0, 1], [5, 8], [0, 0])
    assert M.ahead_at(a, b, 0.0) is True and M.ahead_at(a, b, 0.1) is False and M.ahead_at(a, b, 9.0) is None


def test_lane_changes_count_settled_lanes_only():
    lanes = (-3.2, 0.0, 3.2)
    assert M.lane_changes(np.array([0, 0.5, 1.5, 1.7, 0.3, 0.0]), lanes) == 0  # drift to the boundary and back
    assert M.lane_changes(np.array([0, 1, 2, 3.0, 3.2, 1.0, 0.1]), lanes) == 2
    assert M.lane_changes(np.array([1.6, 1.6]), lanes) == 0


def test_lane_change_gaps_are_the_tighter_gap_in_the_lane_entered():
    """The ego crosses from lane 0 (y 0) into lane 1 (y 3.2) at step 2 with a car 14 m ahead and
    one 9 m behind there (centres; 5 m cars: bumper gaps 9 and 4 m), and back at step 4 into lane
    0, where car c is 31 m ahead (26 m); the cars of the lane it leaves do not count, and an empty
    lane entered gives inf."""
    from dataclasses import fields

    def cat(*ts):
        return TrajectoryTable(**{f.name: np.concatenate([getattr(t, f.name) for t in ts]) for f in fields(TrajectoryTable)})

    ego = table([0, 1, 2, 3, 4, 5], [0, 10, 20, 30, 40, 50], [0.0, 1.0, 2.0, 3.2, 1.0, 0.0], "ego")
    ahead = table([0, 1, 2, 3, 4, 5], [14, 24, 34, 44, 54, 64], [3.2] * 6, "a")
    behind = table([0, 1, 2, 3, 4, 5], [-9, 1, 11, 21, 31, 41], [3.2] * 6, "b")
    beside_old = table([0, 1, 2, 3, 4, 5], [1, 11, 21, 31, 71, 81], [0.0] * 6, "c")  # lane 0, far ahead at step 4
    gaps = M.lane_change_gaps(cat(ego, ahead, behind, beside_old), "ego", (0.0, 3.2))
    assert gaps[0] == pytest.approx(4.0) and gaps[1] == pytest.approx(26.0)
    assert M.lane_change_gaps(cat(ego, ahead), "ego", (0.0, 3.2))[1] == math.inf
    assert M.lane_change_gaps(table([0], [0], [0], "ego"), "ego", (0.0, 3.2)) == []


def test_mean_ci_and_proportions():
    m, lo, hi, n = M.mean_ci([1.0, 2.0, 3.0, None, math.nan])
    assert (m, n) == (2.0, 3) and lo < 2.0 < hi
    assert M.mean_ci([4.0]) == (4.0, 4.0, 4.0, 1)
    assert all(math.isnan(v) for v in M.mean_ci([])[:3])
    p, lo, hi = M.proportion_ci(0, 10)
    assert p == 0 and lo == 0 and 0.2 < hi < 0.35  # Wilson: 0.278
    d = M.proportion_diff_ci(9, 10, 1, 10)
    assert d["diff"] == pytest.approx(0.8) and d["low"] > 0
    w = M.welch([3, 4, 5, 6], [0, 1, 2, 1])
    assert w["diff"] == pytest.approx(3.5) and w["low"] > 0 and w["p"] < 0.01
    assert M.rmse([3.0, -4.0, None]) == (pytest.approx(math.sqrt(12.5)), 2)


def test_verdicts():
    assert verdict_from_interval(1.0, 0.5, 1.5, +1) == HOLDS
    assert verdict_from_interval(1.0, -0.5, 2.5, +1) == NOT_SIGNIFICANT
    assert verdict_from_interval(-1.0, -1.5, -0.5, +1) == DOES_NOT_HOLD
    assert verdict_from_interval(-1.0, -1.5, -0.5, -1) == HOLDS
    assert verdict_from_interval(1.0, math.nan, math.nan, +1) == INCONCLUSIVE


def test_truth_map_round_trip_and_clamp():
    for a in (0.0, 0.3, 0.7, 1.0):
        t = theta_of_aggressiveness(a)
        back, clamped = aggressiveness_of_theta(t)
        assert back == pytest.approx(a) and not clamped
    assert theta_of_aggressiveness(1.0) < theta_of_aggressiveness(0.0)  # aggressive = risk-seeking
    assert aggressiveness_of_theta(-5.0) == (1.0, True) and aggressiveness_of_theta(5.0) == (0.0, True)
    assert true_class(0.0) == "very conservative" and true_class(1.0) == "very aggressive"


def test_cell_key_is_stable_and_rejects_non_json():
    a = Cell("sumo_only", {"seed": 1, "scenario": "highway"})
    b = Cell("sumo_only", {"scenario": "highway", "seed": 1})
    assert a.key == b.key and len(a.key) == 16
    assert Cell("sumo_only", {"seed": 2, "scenario": "highway"}).key != a.key
    with pytest.raises(ValueError):
        Cell("sumo_only", {"x": math.nan})
    with pytest.raises(ValueError):
        Cell("nope", {})


def test_eta_squared():
    assert M.eta_squared([1, 1, 5, 5], ["a", "a", "b", "b"]) == pytest.approx(1.0)
    assert M.eta_squared([1, 5, 1, 5], ["a", "a", "b", "b"]) == pytest.approx(0.0)
    assert math.isnan(M.eta_squared([2, 2], ["a", "b"]))
