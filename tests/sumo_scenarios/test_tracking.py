"""The plan-following controller (``sumo_scenarios.tracking``): a plan point within the car's
reach is taken as it is; one out of reach is followed along the plan's path within the car's
limits, never jumped to."""

from __future__ import annotations

import math

import pytest

from riskgame.models.scene import TrajectoryPoint
from riskgame.sumo_scenarios.tracking import TrackingLimits, track_step

DT = 0.1
LIMITS = TrackingLimits(accel=2.6, decel=9.0)


def double_integrator(x, y, vx, vy, ax, ay, n=30, t0=0.0):
    """Points of a constant-acceleration motion at DT, as the planner's model steps it."""
    pts = []
    for k in range(n + 1):
        t = k * DT
        px, py = x + vx * t + 0.5 * ax * t * t, y + vy * t + 0.5 * ay * t * t
        wx, wy = vx + ax * t, vy + ay * t
        pts.append(TrajectoryPoint(t=t0 + t, x=px, y=py, speed=math.hypot(wx, wy), heading=math.atan2(wy, wx),
                                   accel=ax))
    return tuple(pts)


@pytest.mark.parametrize("ax, ay", [(0.0, 0.0), (2.5, 0.0), (-8.5, 0.0), (1.0, 1.2), (-3.0, -2.0)])
def test_the_continuation_of_the_car_s_own_motion_is_within_reach_and_taken_as_it_is(ax, ay):
    path = double_integrator(0.0, 0.0, 25.0, 0.4, ax, ay)
    now = path[0]
    out, err = track_step(now.x, now.y, now.speed, now.heading, ax, path[1], path, DT, LIMITS)
    assert out is path[1]
    assert err < 1e-3


def _step_size(now, out):
    return math.hypot(out.x - now.x, out.y - now.y)


def test_a_point_metres_ahead_is_not_jumped_to_the_car_speeds_up_within_its_jerk():
    """A late plan that assumed the car 8 m farther on at 25 m/s; the car is at 18 m/s."""
    path = double_integrator(108.0, 0.0, 25.0, 0.0, 0.0, 0.0)
    out, err = track_step(100.0, 0.0, 18.0, 0.0, 0.0, path[1], path, DT, LIMITS)
    assert err == pytest.approx(110.5 - (100.0 + 0.5 * DT * (18.0 + 25.0)))  # the point's 110.5 m against 102.15 m
    assert out is not path[1]
    assert out.accel == pytest.approx(LIMITS.jerk * DT)  # towards the plan's speed, as fast as the jerk allows
    assert out.speed == pytest.approx(18.0 + LIMITS.jerk * DT * DT)
    assert _step_size(TrajectoryPoint(0, 100.0, 0.0, 18.0), out) == pytest.approx(0.5 * (18.0 + out.speed) * DT)
    assert out.y == pytest.approx(0.0) and out.heading == pytest.approx(0.0)


@pytest.mark.parametrize("a_now, a_expected", [(0.0, -1.0), (2.6, 1.6), (-8.5, -9.0)])
def test_a_plan_that_brakes_harder_than_the_car_can_is_followed_within_its_jerk_and_emergency_braking(a_now, a_expected):
    path = double_integrator(0.0, 0.0, 5.0, 0.0, 0.0, 0.0)  # the plan: 5 m/s here
    out, _ = track_step(0.0, 0.0, 20.0, 0.0, a_now, path[1], path, DT, LIMITS)
    assert out.accel == pytest.approx(a_expected)
    assert out.speed == pytest.approx(20.0 + a_expected * DT)


def test_the_speed_target_is_the_plan_s_speed_where_the_car_will_be_not_at_the_plan_s_time():
    """The plan slows from 25 to 10 m/s along its path at 5 m/s2; the car, 2 s behind on that path
    and braking with it, goes on along the plan's profile at its own place (about 25 m/s there),
    not to the 15 m/s of the plan's time."""
    path = double_integrator(0.0, 0.0, 25.0, 0.0, -5.0, 0.0, n=30)
    late = path[20]  # the plan's point for now + dt, 20 steps on
    out, err = track_step(0.0, 0.0, 25.0, 0.0, -5.0, late, path, DT, LIMITS)
    assert err > 10.0
    assert -6.0 - 1e-9 <= out.accel <= -5.0  # the plan's -5 m/s2 there and a small correction
    assert out.speed > 24.0


def test_a_lateral_offset_from_the_path_closes_at_the_lateral_limit():
    path = double_integrator(0.0, 3.2, 25.0, 0.0, 0.0, 0.0)  # the path: one lane to the left
    out, _ = track_step(0.0, 0.0, 25.0, 0.0, 0.0, path[1], path, DT, LIMITS)
    assert out.y == pytest.approx(LIMITS.lateral_speed * DT)
    assert out.heading == pytest.approx(0.0)
    assert out.x == pytest.approx(25.0 * DT)


def test_beyond_the_end_of_the_path_the_car_goes_on_along_its_last_heading():
    path = double_integrator(0.0, 0.0, 20.0, 0.0, 0.0, 0.0, n=5)
    out, _ = track_step(50.0, 0.0, 20.0, 0.0, 0.0, path[-1], path, DT, LIMITS)
    assert out.x == pytest.approx(50.0 + 20.0 * DT) and out.y == pytest.approx(0.0)
    assert out.speed == pytest.approx(20.0)


def test_a_plan_standing_at_one_point_is_answered_by_braking_along_the_heading():
    still = tuple(TrajectoryPoint(t=k * DT, x=40.0, y=0.0, speed=0.0) for k in range(5))
    out, err = track_step(0.0, 0.0, 10.0, 0.0, -8.0, still[1], still, DT, LIMITS)
    assert err > 30.0
    assert out.accel == pytest.approx(-9.0)
    assert out.x == pytest.approx(0.5 * (10.0 + out.speed) * DT) and out.y == 0.0


@pytest.mark.parametrize("field, value", [("accel", 0.0), ("decel", -1.0), ("tol_m", math.nan),
                                          ("lateral_speed", math.inf), ("accel_slack", -0.1),
                                          ("jerk", 0.0), ("speed_time_s", -0.5)])
def test_limits_must_be_positive_numbers(field, value):
    kwargs = {"accel": 2.6, "decel": 9.0, field: value}
    with pytest.raises(ValueError, match=field):
        TrackingLimits(**kwargs)
