"""Relevant opponents: the car the ego is about to rear-end (or that is about to rear-end it) is
always in the game, ahead of nearer cars one lane over."""

from riskgame.models.road import RoadModel
from riskgame.models.scene import VehicleState, WorldState
from riskgame.planner.game_builder import select_humans

ROAD = RoadModel(lane_y=(-3.2, 0.0, 3.2), lane_width=3.2, speed_limit=30.0)
MERGE = RoadModel(lane_y=(-1.6, 1.6), lane_width=3.2, ramp_y=-4.8, ramp_end_x=250.0)


def world(*cars):
    vs = [VehicleState(vid, "ego" if vid == "ego" else "human", x, y, 25.0, 0.0) for vid, x, y in cars]
    return WorldState("w", 0, 0.0, 0.1, tuple(vs))


def pick(ws, k=3, road=ROAD, target=None):
    ego = ws.by_id()["ego"]
    return [v.id for v in select_humans(ws, ego, 150.0, k, road, target)]


def test_the_leader_40_m_ahead_beats_a_crowd_alongside():
    ws = world(("ego", 0, 0.0), ("lead", 40, 0.0), ("l1", 3, 3.2), ("l2", -4, 3.2), ("r1", 2, -3.2),
               ("r2", -6, -3.2), ("r3", 8, -3.2))
    chosen = pick(ws)
    assert chosen[0] == "lead" and len(chosen) == 3
    assert pick(ws, k=1) == ["lead"]


def test_leader_and_follower_first_then_adjacent_lanes():
    ws = world(("ego", 0, 0.0), ("lead", 60, 0.0), ("far_lead", 90, 0.0), ("tail", -50, 0.0),
               ("l1", 5, 3.2), ("r1", 1, -3.2))
    chosen = pick(ws, k=4)
    assert chosen[:2] == ["lead", "tail"] and set(chosen[2:]) == {"l1", "r1"}
    assert "far_lead" not in chosen


def test_a_car_cutting_in_counts_as_in_the_lane():
    """Halfway between lanes (0.6 m lateral clearance to the ego): it is the ego's leader, not
    the car 50 m ahead in the lane."""
    ws = world(("ego", 0, 0.0), ("cut", 12, 2.4), ("lead", 50, 0.0), ("l1", 2, 3.2))
    assert pick(ws, k=1) == ["cut"]


def test_merge_target_lane_leader_and_follower():
    ws = world(("ego", 100, -4.8), ("lead0", 140, -1.6), ("tail0", 80, -1.6), ("near1", 101, 1.6),
               ("near2", 96, 1.6))
    assert set(pick(ws, k=2, road=MERGE, target=0)) == {"lead0", "tail0"}


def test_without_a_road_the_k_nearest():
    ws = world(("ego", 0, 0.0), ("a", 40, 0.0), ("b", 3, 3.2))
    assert [v.id for v in select_humans(ws, ws.by_id()["ego"], 150.0, 1)] == ["b"]
