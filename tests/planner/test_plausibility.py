"""Plausibility bounds of a world state (planner/plausibility.py)."""

from __future__ import annotations

import dataclasses
import math

import pytest

from riskgame.models.road import RoadModel
from riskgame.models.scene import VehicleState, WorldState
from riskgame.planner.plausibility import POSITION_BOUND_M, StateLimits, state_problem

MERGE = RoadModel(lane_y=(-1.6, 1.6), lane_width=3.2, ramp_y=-4.8, ramp_end_x=596.0, speed_limit=25.0,
                  ramp_shape=((200.0, -36.8), (360.0, -6.4), (401.48, -4.8)))


def ws(step=120, time=None, dt=0.1, **fields):
    ego = VehicleState("ego", "ego", 412.3, -4.8, 24.1, 0.02, 0.4, "main1", 0, 212.3, 0.1, 5.0, 1.8)
    human = dataclasses.replace(VehicleState("h3", "human", 430.0, 1.6, 27.0, 0.0, -1.2, "main1", 1, 30.0, -0.2,
                                             4.5, 1.7), **fields)
    return WorldState("default", step, step * dt if time is None else time, dt, (ego, human))


def test_the_extent_of_a_road_is_its_lanes_ramp_and_on_ramp_plus_the_margin():
    lim = StateLimits.for_road(MERGE, margin_m=50.0)
    assert lim.y_range == pytest.approx((-36.8 - 1.6 - 50.0, 1.6 + 1.6 + 50.0))
    assert lim.x_range == (-POSITION_BOUND_M, POSITION_BOUND_M)  # the road model has no end along x
    assert StateLimits.for_road(MERGE, x_range=(0, 2000)).x_range == (0.0, 2000.0)
    assert StateLimits.for_road(MERGE, speed_max=70.0).speed_max == 70.0


def test_a_state_as_sumo_reports_it_is_plausible():
    lim = StateLimits.for_road(MERGE)
    assert state_problem(ws(), lim) is None
    assert state_problem(ws(step=7, time=0.7000000000000001), lim) is None  # float rounding of step * dt
    assert state_problem(ws(edge="", lane_index=-1, lane_pos=0.0, lateral_offset=0.0), lim) is None  # off-road
    assert state_problem(WorldState("default", 0, 0.0, 0.1, ()), lim) is None


@pytest.mark.parametrize(("change", "names"), [
    ({"y": 1e308}, "vehicles[1] ('h3').y: 1e+308 outside [-88.4, 53.2]"),
    ({"y": -100.0}, "('h3').y"),
    ({"x": 2e6}, "('h3').x"),
    ({"speed": 1e9}, "('h3').speed"),
    ({"speed": -101.0}, "('h3').speed"),
    ({"accel": 300.0}, "('h3').accel"),
    ({"heading": 1e308}, "('h3').heading"),
    ({"length": 500.0}, "('h3').length"),
    ({"width": 40.0}, "('h3').width"),
    ({"lane_pos": -1e300}, "('h3').lane_pos"),
    ({"lateral_offset": 1e6}, "('h3').lateral_offset"),
    ({"lane_index": 2**62}, "('h3').lane_index"),
    ({"x": math.nan}, "('h3').x: nan"),
])
def test_each_vehicle_value_out_of_bounds_is_named(change, names):
    problem = state_problem(ws(**change), StateLimits.for_road(MERGE))
    assert problem is not None and names in problem and "\n" not in problem


@pytest.mark.parametrize(("state", "names"), [
    (ws(step=120, time=99.0), "time: 99.0 is not step * dt = 120 * 0.1"),
    (ws(step=120, time=12.06), "time: 12.06 is not step * dt"),
    (ws(step=2**62, time=2**62 * 0.1), "time: "),  # consistent, but beyond any simulation
    (ws(step=1, time=1e300), "time: 1e+300 outside"),
    (ws(step=1, dt=1e-300), "dt: 1e-300 outside"),
    (ws(step=1, dt=1e6), "dt: 1000000.0 outside"),
])
def test_times_must_be_step_times_dt_within_bounds(state, names):
    problem = state_problem(state, StateLimits())
    assert problem is not None and names in problem, problem


def test_a_flood_of_vehicles_is_implausible():
    lim = StateLimits(max_vehicles=10)
    vs = tuple(VehicleState(f"v{i}", "human", 10.0 * i, 0.0, 20.0, 0.0) for i in range(11))
    assert "11 vehicles, more than 10" in state_problem(WorldState("w", 1, 0.1, 0.1, vs), lim)
    assert state_problem(WorldState("w", 1, 0.1, 0.1, vs[:10]), lim) is None
    assert StateLimits().max_vehicles == 1000


def test_limits_refuse_nonsense():
    with pytest.raises(ValueError, match="x_range"):
        StateLimits(x_range=(1.0, 0.0))
    with pytest.raises(ValueError, match="speed_max"):
        StateLimits(speed_max=math.inf)
    with pytest.raises(ValueError, match="margin_m"):
        StateLimits.for_road(MERGE, margin_m=-1.0)
