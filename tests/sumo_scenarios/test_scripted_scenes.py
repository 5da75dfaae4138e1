"""Scripted SUMO scenes against the planner (game, gap choice, RSS shield) in closed loop: a
leader braking at 8 m/s2 to a stop, a human cutting in about 10 m ahead without looking, and a car
standing in the target lane at the end of the acceleration lane. In every one the ego stops or
yields without contact (SUMO's collision check on, each run in a spawned worker)."""

from __future__ import annotations

import numpy as np
import pytest

import sumo_workers as w


def _contacts_with_ego(r):
    return [c for c in r["collisions"] if "ego" in (c["collider"], c["victim"])]


@pytest.mark.parametrize("seed", [0, 1])
def test_the_leader_brakes_at_8_to_a_stop_and_the_ego_stops_behind_it(sumo, tmp_path, seed):
    r = sumo.run(w.scripted_scene_job, "hard-brake", seed, str(tmp_path), 200)
    assert r["target"] is not None, "no leader found ahead of the ego"
    assert _contacts_with_ego(r) == [], r["collisions"]
    lead, ego = r[r["target"]], r["ego"]
    assert lead["speed"][-1] == pytest.approx(0.0, abs=0.01)  # it stands in the lane
    if abs(ego["y"][-1] - lead["y"][-1]) < 1.0:  # the ego stayed in that lane: it stands behind it
        assert ego["speed"][-1] < 0.5 and ego["x"][-1] < lead["x"][-1]
    else:  # or it went round it in another lane
        assert abs(ego["y"][-1] - lead["y"][-1]) > 2.0


@pytest.mark.parametrize("seed", [0, 1])
def test_a_human_cutting_in_10_m_ahead_is_answered_without_contact(sumo, tmp_path, seed):
    r = sumo.run(w.scripted_scene_job, "cut-in", seed, str(tmp_path), 150)
    assert r["target"] is not None, "no human found 6-14 m ahead in an adjacent lane"
    assert _contacts_with_ego(r) == [], r["collisions"]
    cut = r[r["target"]]
    # the human did change into the lane the ego was in when it cut in
    assert min(abs(y - r["ego_lane_y"]) for y in cut["y"]) < 0.3


def test_a_car_standing_in_the_target_lane_at_the_ramp_end_is_not_merged_into(sumo, tmp_path):
    r = sumo.run(w.scripted_scene_job, "stopped-at-ramp-end", 0, str(tmp_path), 300)
    assert r["target"] is not None, "no human reached the end of the acceleration lane"
    assert _contacts_with_ego(r) == [], r["collisions"]
    ego = r["ego"]
    assert np.all(np.isfinite(ego["x"]))
