"""The merge at the feedback equilibrium (both agents play the game, noise sampled): determinism,
physics sanity, and the experiment's analysis on the tiny grid."""

import math
from dataclasses import astuple, replace

import numpy as np
import pytest

from riskgame.experiments.equilibrium import MergeSetup, simulate_merge
from riskgame.planner.core import PlannerConfig


@pytest.fixture(scope="module")
def road():
    from riskgame.sumo_scenarios.roads import road_for_scenario

    return road_for_scenario("merge")


def test_same_seed_same_run_other_seed_other_noise(road):
    setup = MergeSetup(duration_s=1.5, human_offset_m=5.0)
    a = simulate_merge(1.0, -1.0, 3, road, PlannerConfig(), setup)
    b = simulate_merge(1.0, -1.0, 3, road, PlannerConfig(), setup)
    c = simulate_merge(1.0, -1.0, 4, road, PlannerConfig(), setup)
    np.testing.assert_equal(astuple(a), astuple(b))  # NaN == NaN here (no overlap across the road)
    assert a.min_box_distance_m != c.min_box_distance_m
    assert math.isfinite(a.min_box_distance_m) and a.steps == 15


def test_no_interaction_when_far_apart_and_no_noise(road):
    """Agent 2 far ahead and no noise: agent 1 merges, agent 2 passes the merge point first, and
    agent 1's own prediction of the distance at the start matches the noiseless outcome."""
    cfg = replace(PlannerConfig(), accel_std=1e-6, lat_accel_std=1e-6, human_accel_std=1e-6, human_lat_accel_std=1e-6)
    out = simulate_merge(0.0, 0.0, 0, road, cfg, MergeSetup(duration_s=3.0, human_offset_m=60.0))
    assert out.agent1_yields and not out.contact and out.fallback_steps == 0
    assert out.min_box_distance_m > 50.0
    assert out.expected_min_box_distance_m == pytest.approx(out.min_box_distance_m, rel=0.05)


def test_noise_is_the_games_noise(road):
    """With the game's noise switched off two seeds give the same run; with it on they differ."""
    quiet = replace(PlannerConfig(), accel_std=1e-9, lat_accel_std=1e-9, human_accel_std=1e-9,
                    human_lat_accel_std=1e-9)
    setup = MergeSetup(duration_s=1.0, human_offset_m=150.0)
    q = [simulate_merge(0.0, 0.0, s, road, quiet, setup).min_box_distance_m for s in (0, 1)]
    n = [simulate_merge(0.0, 0.0, s, road, PlannerConfig(), setup).min_box_distance_m for s in (0, 1)]
    assert q[0] == pytest.approx(q[1], abs=1e-6)
    assert abs(n[0] - n[1]) > 1e-3
