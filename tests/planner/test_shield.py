"""The RSS safety shield (planner/shield.py): formulas against hand-computed RSS cases, the check
and the proper response on hand-made scenes, the vehicle profile's limits, finite plans."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from riskgame.models.road import RoadModel
from riskgame.models.scene import Plan, TrajectoryPoint, VehicleState, WorldState
from riskgame.models.vehicle import RELEASE_MARGIN, VehicleProfile
from riskgame.planner.core import PlannerConfig, fallback_outcome, plan_step
from riskgame.planner.shield import (
    RAMP_END_ID,
    ShieldConfig,
    check_plan,
    dangerous,
    lateral_offset_stated_braking,
    min_gap_under_braking,
    required_braking,
    rss_params,
    safe_lateral_distance,
    safe_longitudinal_distance,
    shield_plan,
)

ROAD = RoadModel(lane_y=(-1.6, 1.6), lane_width=3.2, speed_limit=30.0)
MERGE = RoadModel(lane_y=(-1.6, 1.6), lane_width=3.2, ramp_y=-4.8, ramp_end_x=250.0, speed_limit=30.0)
CAR = VehicleProfile()
DT = 0.1


def car(vid, x, y, speed, heading=0.0, accel=0.0, role="human"):
    return VehicleState(vid, role, x, y, speed, heading, accel=accel)


def world(*vehicles, time=0.0):
    return WorldState("w", 0, time, DT, tuple(vehicles))


def cruise(x, y, v, n=30, vy=0.0, t0=0.0):
    """A plan at constant velocity (v along x, vy across) from (x, y)."""
    return tuple(TrajectoryPoint(t=t0 + (k + 1) * DT, x=x + v * (k + 1) * DT, y=y + vy * (k + 1) * DT,
                                 speed=math.hypot(v, vy), heading=math.atan2(vy, v)) for k in range(n))


def lane_change(x, y0, y1, v, duration=3.0, n=30):
    """A smooth (quintic) lane change from y0 to y1 over ``duration`` at speed v along x."""
    pts = []
    for k in range(1, n + 1):
        s = min(k * DT / duration, 1.0)
        y = y0 + (y1 - y0) * (10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5)
        vy = (y1 - y0) * (30 * s ** 2 - 60 * s ** 3 + 30 * s ** 4) / duration
        pts.append(TrajectoryPoint(t=k * DT, x=x + v * k * DT, y=y, speed=math.hypot(v, vy), heading=math.atan2(vy, v)))
    return tuple(pts)


def plan_of(traj, ego="ego"):
    return Plan(world="w", ego=ego, step=0, time=traj[0].t - DT, dt=DT, trajectory=traj)


def kinematics(state, plan):
    """vx, vy [K] (the state, then each point), a_x [K-1], jerk [K-2] of a plan."""
    ego = state.by_id()[plan.ego]
    sp = np.array([ego.speed] + [p.speed for p in plan.trajectory])
    hd = np.array([ego.heading] + [p.heading for p in plan.trajectory])
    vx, vy = sp * np.cos(hd), sp * np.sin(hd)
    ax, ay = np.diff(vx) / DT, np.diff(vy) / DT
    return vx, vy, ax, ay


# ------------------------------------------------------------------------------------ formulas
def test_longitudinal_distance_same_lane_by_hand():
    # 30 m/s behind 30 m/s, rho 0.5 s, a 2.6, b_min = b_max = 4.5: 15 + 0.325 + 31.3^2/9 - 30^2/9
    assert safe_longitudinal_distance(30.0, 30.0, 0.5, 2.6, 4.5, 4.5) == pytest.approx(
        15.0 + 0.325 + 31.3 ** 2 / 9.0 - 100.0, abs=1e-12)  # 24.179 m
    # ad-rss-lib's suggested values (rho 1 s, a 3.5, b_min 4, b_max 8): the 116 m
    assert safe_longitudinal_distance(30.0, 30.0, 1.0, 3.5, 4.0, 8.0) == pytest.approx(
        30.0 + 1.75 + 33.5 ** 2 / 8.0 - 900.0 / 16.0, abs=1e-12)  # 115.78 m
    # the short end: rho 0.3 s, no acceleration, b_min 6, b_max 8: 9 + 75 - 56.25 = 27.75 m
    assert safe_longitudinal_distance(30.0, 30.0, 0.3, 0.0, 6.0, 8.0) == pytest.approx(27.75, abs=1e-12)
    # a faster front car needs no distance; speeds below 0 count as standing
    assert safe_longitudinal_distance(20.0, 30.0, 0.5, 2.6, 4.5, 4.5) == 0.0
    assert safe_longitudinal_distance(-1.0, 0.0, 0.5, 0.0, 4.5, 4.5) == 0.0


def test_longitudinal_distance_caps_the_speed_during_the_response_time():
    # 29 m/s, a 2.6 for 1 s capped at 30 m/s: reaches 30 after 1/2.6 s, then cruises
    t1 = 1.0 / 2.6
    travel = 29.0 * t1 + 0.5 * 2.6 * t1 ** 2 + 30.0 * (1.0 - t1)
    want = travel + 30.0 ** 2 / 9.0 - 20.0 ** 2 / 9.0
    assert safe_longitudinal_distance(29.0, 20.0, 1.0, 2.6, 4.5, 4.5, v_cap=30.0) == pytest.approx(want, abs=1e-12)
    # a car already above the cap keeps its speed (ad-rss-lib: no acceleration, no slowing down)
    assert safe_longitudinal_distance(32.0, 32.0, 1.0, 2.6, 4.5, 4.5, v_cap=30.0) == pytest.approx(32.0, abs=1e-12)


def test_lateral_distance_cut_in_by_hand():
    # the other car drifts toward the ego at 1 m/s (rho 1 s, a_lat 0.2, b_lat 0.8), the ego holds its lane
    other = 1.0 * 1.0 + 0.5 * 0.2 + 1.2 ** 2 / 1.6  # 2.0 m
    ego = 0.5 * 0.2 * 0.25 + 0.1 ** 2 / 1.6  # 0.03125 m
    d = safe_lateral_distance(0.0, 1.0, 0.5, 1.0, 0.2, 0.8, 0.1)
    assert d == pytest.approx(0.1 + other + ego, abs=1e-12)  # 2.13125 m
    # cars centred in adjacent 3.2 m lanes (1.8 m wide) have 1.4 m: this cut-in is laterally unsafe
    assert d > 3.2 - 1.8


def test_lateral_distance_opposite_drift_by_hand():
    # drifting apart at 0.5 m/s each: only mu remains
    assert safe_lateral_distance(-0.5, -0.5, 0.5, 1.0, 0.2, 0.8, 0.1) == pytest.approx(0.1, abs=1e-12)
    # drifting toward each other at 0.5 m/s each
    ego = 0.5 * 0.5 + 0.5 * 0.2 * 0.25 + 0.6 ** 2 / 1.6  # 0.5 m
    other = 0.5 * 1.0 + 0.5 * 0.2 * 1.0 + 0.7 ** 2 / 1.6  # 0.90625 m
    assert safe_lateral_distance(0.5, 0.5, 0.5, 1.0, 0.2, 0.8, 0.1) == pytest.approx(0.1 + ego + other, abs=1e-12)
    # moving away slowly but accelerating toward within rho: the braking term counts again
    assert lateral_offset_stated_braking(-0.1, 1.0, 0.2, 0.8) == pytest.approx(-0.1 + 0.1 + 0.1 ** 2 / 1.6, abs=1e-12)
    # still moving away after rho: no braking term
    assert lateral_offset_stated_braking(-0.5, 1.0, 0.2, 0.8) == pytest.approx(-0.5 + 0.1, abs=1e-12)


def test_dangerous_needs_both_directions_unsafe():
    gap = np.array([10.0, 10.0, 50.0, 50.0])
    clearance = np.array([0.5, 2.0, 0.5, 2.0])
    assert dangerous(gap, 24.2, clearance, 1.0).tolist() == [True, False, False, False]


def _min_gap_by_simulation(gap, v_r, v_f, b_r, b_f, tau, a_r, dt=1e-4, t_end=20.0):
    """The same worst case by explicit small-step integration (an independent route)."""
    n = int(t_end / dt)
    t = np.arange(1, n + 1) * dt
    acc_f = np.full(n, -b_f)
    acc_r = np.where(t <= tau, max(a_r, 0.0), -b_r)
    vf = np.maximum(v_f + np.cumsum(acc_f) * dt, 0.0)
    vr = np.maximum(v_r + np.cumsum(acc_r) * dt, 0.0)
    return min(gap, float(np.min(gap + np.cumsum(vf) * dt - np.cumsum(vr) * dt)))


@pytest.mark.parametrize("case", [
    (20.0, 30.0, 30.0, 9.0, 8.0, 0.5, 0.0),  # leader brakes harder than the ego's ramp allows
    (15.0, 30.0, 25.0, 4.5, 4.5, 0.3, 1.0),  # closing in, equal braking
    (30.0, 20.0, 30.0, 6.0, 4.5, 0.2, 0.0),  # the ego brakes harder: closest approach mid-way
    (5.0, 10.0, 0.0, 4.5, 4.5, 0.5, 2.0),  # a standing car ahead
    (40.0, 35.0, 10.0, 9.0, 2.0, 0.4, 2.6),
])
def test_min_gap_under_braking_matches_a_fine_simulation(case):
    exact = float(min_gap_under_braking(*case))
    assert exact == pytest.approx(_min_gap_by_simulation(*case), abs=5e-3)


def test_min_gap_under_braking_random_cases(rng):
    for _ in range(20):
        case = (rng.uniform(0, 60), rng.uniform(0, 40), rng.uniform(0, 40), rng.uniform(3, 9), rng.uniform(2, 9),
                rng.uniform(0, 1), rng.uniform(-2, 3))
        assert float(min_gap_under_braking(*case)) == pytest.approx(_min_gap_by_simulation(*case), abs=1e-2)


def test_required_braking_is_the_smallest_sufficient_level():
    # 30 m/s, 15 m behind a car at 30 m/s braking at 8 m/s2
    b, ok = required_braking([15.0], 30.0, [30.0], [8.0], 0.0, 10.0, 4.5, 9.0, 1.0, levels=10)
    assert ok and 4.5 < b <= 9.0
    levels = np.linspace(4.5, 9.0, 10)
    i = int(np.argmin(np.abs(levels - b)))
    def tau(bb):  # half the ramp at 10 m/s3 from 0
        return bb / 20.0

    assert _min_gap_by_simulation(15.0, 30.0, 30.0, b, 8.0, tau(b), 0.0) >= 1.0 - 1e-2
    assert _min_gap_by_simulation(15.0, 30.0, 30.0, levels[i - 1], 8.0, tau(levels[i - 1]), 0.0) < 1.0
    # hopeless: 2 m behind a car that stops at 9 m/s2
    b, ok = required_braking([2.0], 30.0, [30.0], [9.0], 0.0, 10.0, 4.5, 9.0, 1.0)
    assert not ok and b == 9.0


def test_rss_params_take_the_vehicle_profile():
    weak = VehicleProfile(a_max=2.0, b_max=3.0, b_emergency=6.0, b_comfort=2.5)
    p = rss_params(ShieldConfig(others=VehicleProfile(b_max=5.0, b_emergency=8.0)), weak)
    assert (p.a_accel_ego, p.b_min_ego, p.b_max_ego, p.b_emergency_ego) == (2.0, 3.0, 3.0, 6.0)
    assert (p.b_max_other, p.b_min_other, p.b_emergency_other) == (5.0, 5.0, 8.0)
    assert (p.lat_brake_ego, p.lat_brake) == (weak.a_lat_comfort, 0.8)


@pytest.mark.parametrize("bad", [dict(rho_ego_s=0.0), dict(rho_other_s=-1.0), dict(lat_margin_m=float("nan")),
                                 dict(brake_levels=0), dict(check_horizon_s=float("inf"))])
def test_shield_config_rejects_bad_values(bad):
    with pytest.raises(ValueError, match="shield"):
        ShieldConfig(**bad)


# ------------------------------------------------------------------------- check and response
def test_leader_braking_hard_20_m_ahead_at_30_m_s_makes_the_shield_brake():
    ego = car("ego", 100.0, -1.6, 30.0, role="ego")
    state = world(ego, car("h1", 120.0, -1.6, 30.0, accel=-8.0))
    plan = plan_of(cruise(100.0, -1.6, 30.0))
    assert check_plan(state, "ego", plan.trajectory).dangerous[0, 0]
    out = shield_plan(plan, state, ROAD)
    sh = out.shield
    assert sh.intervened and sh.rule == "longitudinal" and sh.against == "h1" and not sh.unresolved
    assert CAR.b_max <= sh.decel <= CAR.b_emergency
    speeds = [p.speed for p in out.trajectory]
    assert all(b < a for a, b in zip(speeds, speeds[1:]))
    assert all(abs(p.y + 1.6) < 1e-12 for p in out.trajectory)  # it holds its lane
    # no contact over the plan if the leader really brakes at 8 m/s2 to a stop
    t = np.array([p.t for p in out.trajectory])
    lead_x = 120.0 + np.where(t < 30 / 8, 30 * t - 4 * t * t, 30 ** 2 / 16)
    assert np.min(lead_x - np.array([p.x for p in out.trajectory]) - 5.0) > 1.0


def test_a_leader_at_the_same_speed_too_close_gets_b_min():
    state = world(car("ego", 100.0, -1.6, 30.0, role="ego"), car("h1", 120.0, -1.6, 30.0))
    out = shield_plan(plan_of(cruise(100.0, -1.6, 30.0)), state, ROAD)
    assert out.shield.intervened and out.shield.decel == pytest.approx(CAR.b_max)  # 15 m < 24.2 m + s0


def test_free_road_no_intervention_and_the_plan_is_unchanged():
    plan = plan_of(cruise(100.0, -1.6, 30.0))
    for state in (world(car("ego", 100.0, -1.6, 30.0, role="ego")),
                  world(car("ego", 100.0, -1.6, 30.0, role="ego"), car("h1", 160.0, -1.6, 30.0),
                        car("h2", 100.0, 1.6, 30.0), car("h3", 70.0, -1.6, 30.0))):
        out = shield_plan(plan, state, ROAD)
        assert not out.shield.intervened and out.trajectory == plan.trajectory
    assert out.shield.min_margin_m > 0


def test_a_car_alongside_aborts_the_lane_change():
    ego = car("ego", 100.0, -1.6, 30.0, role="ego")
    state = world(ego, car("h2", 103.0, 1.6, 30.0))
    plan = plan_of(lane_change(100.0, -1.6, 1.6, 30.0))
    out = shield_plan(plan, state, ROAD)
    sh = out.shield
    assert sh.intervened and sh.rule == "lane_change_abort" and sh.against == "h2" and sh.decel == 0.0
    assert max(abs(p.y + 1.6) for p in out.trajectory) < 0.05  # stays in its lane
    assert sh.min_margin_m >= 0  # the plan sent is safe
    # the same lane change with the target lane free is left alone
    free = shield_plan(plan, world(ego, car("h2", 200.0, 1.6, 30.0)), ROAD)
    assert not free.shield.intervened and free.trajectory == plan.trajectory


def test_an_aborted_lane_change_steers_back_smoothly_within_the_profile():
    # halfway over (y = 0, 1.2 m/s toward lane 1) when a car is alongside in the target lane
    vy = 1.2
    ego = car("ego", 100.0, 0.0, math.hypot(30.0, vy), heading=math.atan2(vy, 30.0), role="ego")
    state = world(ego, car("h2", 98.0, 1.6, 30.0))
    plan = plan_of(lane_change(100.0, 0.0, 1.6, 30.0, duration=1.5))
    out = shield_plan(plan, state, ROAD)
    assert out.shield.intervened and out.shield.rule == "lane_change_abort"
    ys = np.array([p.y for p in out.trajectory])
    assert abs(ys[-1] - (-1.6)) < 0.5 and ys.max() < 0.5  # back toward lane 0, the peak within 0.5 m
    _, _, _, ay = kinematics(state, out)
    assert np.max(np.abs(ay)) <= CAR.a_lat_comfort + 1e-9
    assert np.max(np.abs(np.diff(ay))) / DT <= CAR.jerk_max + 1e-6


def test_a_lane_change_into_a_short_gap_ahead_of_a_follower_is_aborted():
    """The follower (a human, 1 s response) would need ~40 m at 24 m/s: 10 m is a cut-in."""
    state = world(car("ego", 100.0, -1.6, 24.0, role="ego"), car("h1", 85.0, 1.6, 24.0))
    out = shield_plan(plan_of(lane_change(100.0, -1.6, 1.6, 24.0)), state, ROAD)
    assert out.shield.intervened and out.shield.rule == "lane_change_abort" and out.shield.against == "h1"


def test_a_follower_too_close_is_not_the_ego_s_to_answer():
    state = world(car("ego", 100.0, -1.6, 30.0, role="ego"), car("h1", 90.0, -1.6, 30.0))
    plan = plan_of(cruise(100.0, -1.6, 30.0))
    assert check_plan(state, "ego", plan.trajectory).dangerous.any()  # dangerous, but RSS's rear car must act
    out = shield_plan(plan, state, ROAD)
    assert not out.shield.intervened and out.trajectory == plan.trajectory


def test_a_cut_in_ahead_makes_the_ego_brake():
    # a car in the next lane 15 m ahead drifting into the ego's lane at 1 m/s
    vy = -1.0
    state = world(car("ego", 100.0, -1.6, 30.0, role="ego"),
                  car("h1", 115.0, 1.2, math.hypot(28.0, vy), heading=math.atan2(vy, 28.0)))
    out = shield_plan(plan_of(cruise(100.0, -1.6, 30.0)), state, ROAD)
    assert out.shield.intervened and out.shield.rule == "longitudinal" and out.shield.against == "h1"
    assert out.trajectory[-1].speed < 30.0 - 3.0


def test_a_danger_later_in_the_plan_keeps_the_plan_until_then():
    # 90 m behind a car at 20 m/s at 30 m/s: safe now (d_lon + s0 = 80.7 m), dangerous after about 1 s
    state = world(car("ego", 100.0, -1.6, 30.0, role="ego"), car("h1", 195.0, -1.6, 20.0))
    plan = plan_of(cruise(100.0, -1.6, 30.0))
    out = shield_plan(plan, state, ROAD)
    sh = out.shield
    assert sh.intervened and sh.first_danger_s > 0.5
    k = int(round(sh.first_danger_s / DT)) - 1
    assert out.trajectory[:k - 1] == plan.trajectory[:k - 1]  # the plan's own points until the danger


def test_the_end_of_the_acceleration_lane_is_a_stopped_obstacle():
    state = world(car("ego", 180.0, -4.8, 25.0, role="ego"))
    out = shield_plan(plan_of(cruise(180.0, -4.8, 25.0)), state, MERGE)
    assert out.shield.intervened and out.shield.against == RAMP_END_ID
    assert max(p.x for p in out.trajectory) < 250.0
    off = shield_plan(plan_of(cruise(180.0, -4.8, 25.0)), state, MERGE, ShieldConfig(ramp_end_as_obstacle=False))
    assert not off.shield.intervened


def test_the_shield_never_brakes_beyond_the_profile():
    weak = VehicleProfile(a_max=2.0, b_max=3.0, b_emergency=5.0, b_comfort=2.5, jerk_max=4.0)
    state = world(car("ego", 100.0, -1.6, 30.0, accel=1.0, role="ego"), car("h1", 112.0, -1.6, 30.0, accel=-9.0))
    out = shield_plan(plan_of(cruise(100.0, -1.6, 30.0)), state, ROAD, ego_profile=weak)
    assert out.shield.intervened and out.shield.unresolved and out.shield.decel == 5.0
    vx, _, ax, _ = kinematics(state, out)
    assert ax.min() >= -weak.b_emergency - 1e-9 and ax.max() <= weak.a_max + 1e-9
    # the response keeps the brake release's margin inside the jerk bound (room for the along-path
    # part of a lateral motion)
    assert np.all(np.abs(np.diff(np.r_[1.0, ax])) / DT <= RELEASE_MARGIN * weak.jerk_max + 1e-6)


def test_random_scenes_give_finite_plans_within_the_profile(rng):
    for _ in range(60):
        n = int(rng.integers(1, 12))
        ego = car("ego", 0.0, -1.6 + 3.2 * int(rng.integers(0, 2)), rng.uniform(0, 35), accel=rng.uniform(-3, 2),
                  heading=rng.uniform(-0.05, 0.05), role="ego")
        others = [car(f"h{i}", rng.uniform(-60, 80), rng.choice([-1.6, 1.6]) + rng.uniform(-0.5, 0.5),
                      rng.uniform(0, 35), heading=rng.uniform(-0.05, 0.05), accel=rng.uniform(-9, 2))
                  for i in range(n)]
        state = world(ego, *others)
        target = rng.choice([-1.6, 1.6])
        plan = plan_of(lane_change(ego.x, ego.y, target, ego.speed) if rng.random() < 0.5
                       else cruise(ego.x, ego.y, ego.speed))
        out = shield_plan(plan, state, ROAD)
        arr = np.array([[p.t, p.x, p.y, p.speed, p.heading, p.accel] for p in out.trajectory])
        assert np.all(np.isfinite(arr)) and len(out.trajectory) == len(plan.trajectory)
        np.testing.assert_allclose(np.diff(arr[:, 0]), DT)
        if out.shield.intervened:
            vx, _, ax, ay = kinematics(state, out)
            assert vx.min() >= -1e-9 and vx.max() <= CAR.v_max
            assert ax.min() >= -CAR.b_emergency - 1e-9 and ax.max() <= CAR.a_max + 1e-9
            jerk = np.diff(np.r_[min(max(ego.accel, -9.0), 2.6), ax]) / DT
            moving = vx[1:] > 1e-9  # coming to a standstill ends the braking at once (the brake holds)
            assert np.all(np.abs(jerk[moving]) <= CAR.jerk_max + 1e-6)
            # lateral: the plan's own, the comfort band, or what braking with the heading bound asks
            # (|v_y| <= tan(heading_max) v_x: the lateral speed falls with the speed, at most a_lat_max)
            coupled = min(math.tan(CAR.heading_max) * np.max(np.abs(ax)), CAR.a_lat_max)
            assert np.max(np.abs(ay)) <= max(CAR.a_lat_comfort, np.max(np.abs(kinematics(state, plan)[3])),
                                             coupled) + 1e-6


def test_a_disabled_shield_leaves_the_plan_unchecked():
    state = world(car("ego", 100.0, -1.6, 30.0, role="ego"), car("h1", 110.0, -1.6, 30.0))
    plan = plan_of(cruise(100.0, -1.6, 30.0))
    assert shield_plan(plan, state, ROAD, ShieldConfig(enabled=False)) is plan


def test_vehicles_with_non_finite_values_are_skipped():
    state = world(car("ego", 100.0, -1.6, 30.0, role="ego"), car("h1", float("nan"), -1.6, 30.0))
    out = shield_plan(plan_of(cruise(100.0, -1.6, 30.0)), state, ROAD)
    assert not out.shield.intervened and out.shield.min_margin_m is None


# ----------------------------------------------------------------------------- in the planner
def test_plan_step_plans_carry_the_shield_report():
    state = world(car("ego", 100.0, -1.6, 25.0, role="ego"), car("h1", 190.0, -1.6, 25.0))
    out = plan_step(state, "ego", ROAD, PlannerConfig(target_lane=0, v_ref=25.0), {})
    assert out.shield is out.plan.shield and out.shield is not None and not out.shield.intervened


def test_the_fallback_braking_profile_goes_through_the_shield():
    # a leader braking hard 15 m ahead: the fallback's 3 m/s2 is not enough, the shield brakes harder
    state = world(car("ego", 100.0, -1.6, 30.0, role="ego"), car("h1", 115.0, -1.6, 30.0, accel=-6.0))
    fb = fallback_outcome(state, "ego", PlannerConfig(), "test").plan
    out = shield_plan(fb, state, ROAD)
    assert out.shield.intervened and out.shield.decel > PlannerConfig().brake_decel
    assert out.trajectory[-1].speed < fb.trajectory[-1].speed
    assert out.solver.fallback and out.solver.reason == "test"
    # and plan_step's own fallback (a failed solve) carries a report
    bad = world(car("ego", 100.0, -1.6, float("nan"), role="ego"), car("h1", 115.0, -1.6, 30.0))
    p = plan_step(bad, "ego", ROAD, PlannerConfig(), {}).plan
    assert p.solver.fallback and p.shield is not None
    assert all(math.isfinite(q.x) and math.isfinite(q.speed) for q in p.trajectory)


def test_the_response_loop_s_scalar_rear_travel_is_the_formula():
    from riskgame.planner.shield import _rear_term, rear_travel

    p = rss_params(ShieldConfig(), CAR)
    for v in (0.0, 3.0, 29.0, 49.5, 55.0):
        assert _rear_term(v, p) == pytest.approx(
            float(rear_travel(v, p.rho_ego, p.a_accel_ego, p.b_min_ego, p.v_cap_ego)), rel=1e-12, abs=1e-12)


def test_following_the_curved_on_ramp_is_not_a_lateral_drift():
    """On the ramp before the acceleration lane the ego's y grows because the ramp bends toward the
    highway, not because it drifts out of its lane: RSS's lateral speed is relative to the lane."""
    road = RoadModel(lane_y=(-1.6, 1.6), lane_width=3.2, ramp_y=-4.8, ramp_end_x=500.0,
                     ramp_shape=((100.0, -30.0), (300.0, -4.8)))
    slope = 25.2 / 200.0

    def ramp_y(x):
        return -30.0 + slope * (x - 100.0) if x < 300.0 else -4.8

    v, x0 = 20.0, 270.0
    pts = []
    for k in range(1, 31):
        x = x0 + v * k * DT / math.hypot(1.0, slope) if x0 + v * k * DT < 300.0 else x0 + v * k * DT
        h = math.atan(slope) if x < 300.0 else 0.0
        pts.append(TrajectoryPoint(t=k * DT, x=x, y=ramp_y(x), speed=v, heading=h))
    state = world(car("ego", x0, ramp_y(x0), v, heading=math.atan(slope), role="ego"), car("h1", 285.0, -1.6, 18.0))
    out = shield_plan(plan_of(tuple(pts)), state, road)
    assert not out.shield.intervened
    # the same ego drifting at that lateral speed on a straight road would be laterally unsafe
    straight = check_plan(state, "ego", tuple(pts), road=None)
    assert straight.dangerous.any()


def test_a_merge_that_cuts_the_ramp_s_corner_into_a_car_alongside_is_aborted_onto_the_ramp():
    road = RoadModel(lane_y=(-1.6, 1.6), lane_width=3.2, ramp_y=-4.8, ramp_end_x=500.0,
                     ramp_shape=((100.0, -30.0), (260.0, -6.4), (300.0, -4.8)))
    slope = 1.6 / 40.0
    x0, v = 270.0, 20.0
    y0 = -6.4 + slope * (x0 - 260.0)
    # the plan keeps the ramp's lateral speed past its end: on into lane 0, where h1 drives alongside
    pts = tuple(TrajectoryPoint(t=k * DT, x=x0 + v * k * DT, y=y0 + slope * v * k * DT, speed=math.hypot(v, slope * v),
                                heading=math.atan(slope)) for k in range(1, 31))
    state = world(car("ego", x0, y0, math.hypot(v, slope * v), heading=math.atan(slope), role="ego"),
                  car("h1", 273.0, -1.6, 20.0))
    out = shield_plan(plan_of(pts), state, road)
    assert out.shield.intervened and out.shield.rule == "lane_change_abort" and out.shield.against == "h1"
    ys = np.array([p.y for p in out.trajectory])
    # it follows the ramp into the acceleration lane and stays in it (its box below the lane's left
    # edge, -3.2 m; the return aims at the ramp's rounded centre line, whose lateral speed just past
    # the corner is the arc's: it overshoots the lane's centre by 0.33 m)
    assert ys.max() + 0.5 * 1.8 < -4.8 + 0.5 * 3.2 - 0.3
    assert out.shield.min_margin_m >= 0


def test_a_lane_change_behind_a_car_clearly_ahead_brakes_instead_of_aborting():
    """The ego is the rear car: RSS's longitudinal duty (brake) answers it; the change goes on."""
    state = world(car("ego", 100.0, -1.6, 30.0, role="ego"), car("h2", 112.0, 1.6, 30.0))
    plan = plan_of(lane_change(100.0, -1.6, 1.6, 30.0))
    out = shield_plan(plan, state, ROAD)
    assert out.shield.intervened and out.shield.rule == "longitudinal" and out.shield.against == "h2"
    assert out.trajectory[-1].y == pytest.approx(plan.trajectory[-1].y)  # the lateral plan is kept
    assert out.trajectory[-1].speed < 30.0 - 2.0 and out.shield.decel >= CAR.b_max


finite = st.floats(allow_nan=False, allow_infinity=False, min_value=-1e6, max_value=1e6)


@settings(max_examples=150, deadline=None)
@given(ego=st.tuples(finite, finite, finite, finite, finite),
       others=st.lists(st.tuples(finite, finite, finite, finite, finite, st.floats(0.1, 30), st.floats(0.1, 5)),
                       max_size=6),
       vy=st.floats(-5, 5))
def test_any_finite_scene_gives_a_finite_plan_or_the_original(ego, others, vy):
    x, y, v, h, a = ego
    state = world(VehicleState("ego", "ego", x, y, v, h, accel=a),
                  *[VehicleState(f"h{i}", "human", ox, oy, ov, oh, accel=oa, length=ln, width=wd)
                    for i, (ox, oy, ov, oh, oa, ln, wd) in enumerate(others)])
    plan = plan_of(cruise(x, y, min(max(v, 0.0), 50.0), vy=vy))
    out = shield_plan(plan, state, MERGE)
    arr = np.array([[p.t, p.x, p.y, p.speed, p.heading, p.accel] for p in out.trajectory])
    assert np.all(np.isfinite(arr)) and len(out.trajectory) == len(plan.trajectory)
    assert out.shield is not None


def test_closed_loop_leader_brakes_at_8_from_30_m_s_no_contact():
    """The planning core in the loop (the game, then the shield), the ego moved to each plan's
    first point; the leader, 20 m ahead at 30 m/s, brakes at 8 m/s2 to a stop. The shield stops
    the ego about 8 m behind; the game, within the comfort jerk, then closes up at walking pace to
    its standstill gap and stands (14 s)."""
    cfg = PlannerConfig(target_lane=0, v_ref=30.0)
    ego = (100.0, 30.0, 0.0)  # x, v, a
    lead_x, lead_v, gaps, warm = 120.0, 30.0, [], None
    for step in range(140):
        state = WorldState("w", step, step * DT, DT, (
            VehicleState("ego", "ego", ego[0], -1.6, ego[1], 0.0, accel=ego[2]),
            VehicleState("h1", "human", lead_x, -1.6, lead_v, 0.0, accel=-8.0 if lead_v > 0 else 0.0)))
        out = plan_step(state, "ego", ROAD, cfg, {}, warm)
        warm = out.warm
        p = out.plan.trajectory[0]
        ego = (p.x, p.speed, (p.speed - ego[1]) / DT)
        v_next = max(lead_v - 8.0 * DT, 0.0)
        lead_x += 0.5 * (lead_v + v_next) * DT
        lead_v = v_next
        gaps.append(lead_x - ego[0] - 5.0)
    # standing behind it, at least s0 = 2 m away to within the constrained solver's accepted
    # violation (ALSettings.tol: it closes up to the standstill gap within the 14 s since the speed
    # along the path is bounded, 1.93 m measured)
    from riskgame.solvers.constrained import ALSettings
    assert min(gaps) > 2.0 - ALSettings().tol and ego[1] < 0.1
    assert out.shield is not None


def test_steering_back_to_its_lane_centre_is_never_aborted_into_the_next_lane():
    """Regression (safety stress run, 3-lane highway): the ego had drifted 0.17 m left of its
    lane's centre and its plan steered back; a car behind in its lane was dangerous, and the
    "aborted lane change" went to the centre of the lane to the left, into a car alongside there,
    which then hit it. Whatever the shield does here, it must not move the ego toward that lane."""
    ego = car("ego", 100.0, -1.6 + 0.17, 27.0, role="ego")
    behind = car("h1", 90.0, -1.6, 27.0)  # 5 m bumper gap, same speed: inside RSS's distance
    alongside = car("h11", 97.7, 1.6, 26.6)
    state = world(ego, behind, alongside)
    plan = plan_of(lane_change(ego.x, ego.y, -1.6, 27.0, duration=2.0))
    out = shield_plan(plan, state, ROAD)
    ys = np.array([p.y for p in out.trajectory])
    assert ys.max() <= ego.y + 0.05, ys  # never further toward the car alongside
    assert abs(ys[-1] - (-1.6)) < 0.3  # back at its own lane's centre


@pytest.mark.parametrize("v,heading,gap", [(6.0, 0.33, 10.0), (12.0, 0.3, 25.0), (3.0, 0.35, 5.0)])
def test_a_response_while_steering_keeps_the_speed_along_the_path_within_the_profile(v, heading, gap):
    """Braking hard while moving at a heading (the ramp's end, steering into the lane), a stopped
    car ahead on the path: the heading bound makes v_y fall with v_x, so the speed along the path
    (what the car's log shows) changes faster than v_x; the response keeps that speed's change
    within [-b_emergency, a_max], its jerk within jerk_max from the measured acceleration, and
    the car still stops short of the car ahead."""
    vx0, vy0 = v * math.cos(heading), v * math.sin(heading)
    ego = car("ego", 100.0, -4.0, v, heading=heading, accel=0.0, role="ego")
    ahead = car("h1", 100.0 + gap + 5.0, -4.0 + (gap + 5.0) * math.tan(heading), 0.0)
    state = world(ego, ahead)
    out = shield_plan(plan_of(cruise(100.0, -4.0, vx0, vy=vy0)), state, MERGE)
    assert out.shield.intervened
    sp = np.array([v] + [p.speed for p in out.trajectory])
    a = np.diff(sp) / DT
    assert a.min() >= -CAR.b_emergency - 1e-9 and a.max() <= CAR.a_max + 1e-9
    jerk = np.diff(np.r_[0.0, a]) / DT
    assert np.max(np.abs(jerk)) <= CAR.jerk_max + 1e-6
    # no contact of the two boxes (aligned with the road, as experiments.metrics.pair_metrics)
    assert not any(abs(p.x - ahead.x) < CAR.length and abs(p.y - ahead.y) < CAR.width for p in out.trajectory)


def test_the_along_path_limit_bounds_what_the_heading_bound_adds_to_the_speed_change():
    """The response's v_x brakes at 8 m/s3 (RELEASE_MARGIN jerk_max) while its v_y is cut faster
    (a lateral return heading-limited as v_x falls): the speed along the path changes at more
    than jerk_max; limited, its change stays within jerk_max from the measured acceleration,
    within [-b_emergency, a_max], the brake is released before standstill, and the positions
    are those of the new velocities."""
    from riskgame.planner.shield import _along_path_limited

    K = 31
    t = np.arange(K) * DT
    a = np.maximum(-8.0 * t, -9.0)
    vx = np.maximum(6.0 + np.concatenate([[0.0], np.cumsum(a[:-1] * DT)]), 0.0)
    vy = np.minimum(2.0, math.tan(CAR.heading_max) * vx) * np.maximum(1.0 - 0.25 * t, 0.0)
    x = np.concatenate([[0.0], np.cumsum(0.5 * (vx[1:] + vx[:-1]) * DT)])
    y = np.concatenate([[0.0], np.cumsum(0.5 * (vy[1:] + vy[:-1]) * DT)])
    sp = np.hypot(vx, vy)
    assert np.max(np.abs(np.diff(np.r_[0.0, np.diff(sp) / DT]))) / DT > CAR.jerk_max  # unlimited
    xl, yl, vxl, vyl = _along_path_limited(t, x, y, vx, vy, 0.0, CAR, CAR.b_emergency)
    s = np.hypot(vxl, vyl)
    acc = np.diff(s) / DT
    assert np.all(np.abs(np.diff(np.r_[0.0, acc])) <= CAR.jerk_max * DT + 1e-9)
    assert acc.min() >= -CAR.b_emergency - 1e-9 and acc.max() <= CAR.a_max + 1e-9
    assert s[-1] < 1e-9
    np.testing.assert_allclose(np.diff(xl), 0.5 * (vxl[1:] + vxl[:-1]) * DT, atol=1e-12)
    np.testing.assert_allclose(np.diff(yl), 0.5 * (vyl[1:] + vyl[:-1]) * DT, atol=1e-12)


def _replan_abort(a_lat_from_previous: bool, steps: int = 10):
    """An abort replanned every step, the car following each plan's first step (as SUMO does):
    halfway over at 1.2 m/s toward lane 1, a car alongside in it, the same lane change planned
    again each step. Returns the car's y per step and its lateral acceleration per step."""
    from riskgame.planner.core import executed_lat_accel

    vy, ay = 1.2, 0.0
    ego = car("ego", 100.0, 0.0, math.hypot(30.0, vy), heading=math.atan2(vy, 30.0), role="ego")
    ys, ays = [ego.y], []
    for k in range(steps):
        t = k * DT
        state = world(ego, car("h2", 98.0 + 30.0 * t, 1.6, 30.0), time=t)
        pts = tuple(TrajectoryPoint(t=t + p.t, x=ego.x + (p.x - 100.0), y=ego.y + (p.y - 0.0), speed=p.speed,
                                    heading=p.heading) for p in lane_change(100.0, 0.0, 1.6 - ego.y, 30.0, duration=1.5))
        plan = Plan(world="w", ego="ego", step=k, time=t, dt=DT, trajectory=pts)
        out = shield_plan(plan, state, ROAD, a_lat_now=ay if a_lat_from_previous else 0.0)
        assert out.shield.intervened and out.shield.rule == "lane_change_abort", (k, ego.y)
        ay = executed_lat_accel(out, state)
        p0 = out.trajectory[0]
        ego = car("ego", p0.x, p0.y, p0.speed, heading=p0.heading, role="ego")
        ys.append(ego.y)
        ays.append(ay)
    return np.array(ys), np.array(ays)


def test_an_abort_replanned_every_step_keeps_braking_its_lateral_speed():
    """Each replan's abort starts from the lateral acceleration the car has (the step just
    executed), so it brakes the lateral speed at up to a_lat_comfort within the jerk bound; from 0
    at every replan it got only jerk * dt per step (0.8 m/s2) and crept on toward the car alongside."""
    ys, ays = _replan_abort(True)
    assert np.max(np.abs(ays)) <= CAR.a_lat_comfort + 1e-9
    assert np.max(np.abs(np.diff(ays))) / DT <= RELEASE_MARGIN * CAR.jerk_max + 1e-6  # within the jerk bound
    assert np.min(ays) < -0.9 * CAR.a_lat_comfort  # it reaches the comfort braking
    # stopped within the jerk-limited comfort stop of 1.2 m/s: about v^2 / (2 a) + the ramp
    ramp = CAR.a_lat_comfort / (RELEASE_MARGIN * CAR.jerk_max)
    assert ys.max() - ys[0] <= 1.2 ** 2 / (2 * CAR.a_lat_comfort) + 1.2 * ramp + 0.02
    creeping, _ = _replan_abort(False)
    assert creeping.max() - creeping[0] > ys.max() - ys[0] + 0.1  # the old behaviour: farther toward h2


def test_an_abort_from_beyond_the_comfort_limit_is_mirror_symmetric():
    """A lateral acceleration the car has beyond a_lat_comfort (braking at a heading adds to it)
    is clipped into the box first: aborts to the left and to the right mirror each other."""
    from riskgame.planner.shield import _lateral_return, _path

    t = np.arange(31) * DT
    x = 100.0 + 25.0 * t
    out = []
    for sign in (1.0, -1.0):
        path = _path(t, x, sign * (0.5 + 0.9 * t), np.full(31, 25.0), np.full(31, sign * 0.9), ROAD)
        y, vy = _lateral_return(path, np.full(31, 0.0), np.zeros(31), 1.5, CAR.a_lat_comfort,
                                RELEASE_MARGIN * CAR.jerk_max, ay0=sign * 3.3)
        out.append((y, vy))
    np.testing.assert_allclose(out[0][0], -out[1][0], atol=1e-12)
    np.testing.assert_allclose(out[0][1], -out[1][1], atol=1e-12)
    assert np.max(np.abs(np.diff(out[0][1]) / DT)) <= CAR.a_lat_comfort + 1e-9


def test_another_car_s_lane_change_is_predicted_to_end_at_the_next_lane_centre():
    """A car changing lanes (1.3 m/s across, from lane 1 toward lane 0's centre at -1.6) is
    predicted to stop there and keep that lane, not to drift on across the road; a car on a lane
    centre keeping its lane, and one on the on-ramp's curve below the lanes, are left as they are."""
    from riskgame.planner.shield import _others

    vy = 1.3
    ego = car("ego", 100.0, 1.6, 25.0, role="ego")
    changing = car("h1", 90.0, -0.5, math.hypot(25.0, vy), heading=-math.atan2(vy, 25.0))
    keeping = car("h2", 120.0, 1.6, 25.0)
    ramp = car("h3", 60.0, -6.0, 20.0, heading=0.2)
    t = np.arange(31) * DT
    o = _others(world(ego, changing, keeping, ramp), ego, t, rss_params(ShieldConfig(), CAR), ShieldConfig(), MERGE)
    i, k, r = (o.ids.index(v) for v in ("h1", "h2", "h3"))
    assert o.y[:, i].min() == pytest.approx(-1.6) and o.y[-1, i] == pytest.approx(-1.6)
    reached = np.flatnonzero(o.y[:, i] <= -1.6 + 1e-12)[0]
    assert 0.7 < t[reached] < 1.0  # 1.1 m at 1.3 m/s
    assert np.all(o.vy[reached:, i] == 0.0) and np.all(o.vy[:reached, i] < 0)
    np.testing.assert_allclose(o.y[:, k], 1.6)
    np.testing.assert_allclose(o.y[:, r], -6.0 + 20.0 * t * math.sin(0.2))  # the ramp: at its heading


RAMP_ROAD = RoadModel(lane_y=(-1.6, 1.6), lane_width=3.2, ramp_y=-4.8, ramp_end_x=596.0, speed_limit=25.0,
                      ramp_shape=((200.0, -36.8), (360.0, -6.4), (398.48, -4.86), (401.48, -4.8)), ramp_speed_limit=20.0)


def along(xs, ys, x0, v, n=30):
    """A plan at speed v along the polyline (xs, ys) from its point at x0: TrajectoryPoints."""
    s = np.r_[0.0, np.cumsum(np.hypot(np.diff(xs), np.diff(ys)))]
    s0 = float(np.interp(x0, xs, s))
    pts = []
    for k in range(1, n + 1):
        sk = s0 + v * k * DT
        x, y = float(np.interp(sk, s, xs)), float(np.interp(sk, s, ys))
        i = min(int(np.searchsorted(s, sk)) - 1, xs.size - 2)
        pts.append(TrajectoryPoint(t=k * DT, x=x, y=y, speed=v, heading=math.atan2(ys[i + 1] - ys[i], xs[i + 1] - xs[i])))
    return tuple(pts)


def on_ramp(vid, x, v, role="human"):
    xs, ys = np.array(RAMP_ROAD.ramp_shape).T
    i = int(np.searchsorted(xs, x)) - 1
    return car(vid, x, float(np.interp(x, xs, ys)), v, heading=math.atan2(ys[i + 1] - ys[i], xs[i + 1] - xs[i]), role=role)


def test_a_follower_on_the_ramp_s_slope_is_in_the_ego_s_lane():
    """25 m behind on the ramp's 0.19 slope a follower is 4.7 m lower in y, a lane and a half away
    as y goes, but in the ego's lane: across the ramp the two are laterally unsafe."""
    state = world(on_ramp("ego", 340.0, 18.0, role="ego"), on_ramp("h1", 315.0, 20.0))
    xs, ys = np.array(RAMP_ROAD.ramp_shape).T
    plan = along(xs, ys, 340.0, 18.0)
    chk = check_plan(state, "ego", plan, road=RAMP_ROAD)
    assert np.all(chk.lat_margin[:, chk.ids.index("h1")] < 0)
    ego, h1 = state.by_id()["ego"], state.by_id()["h1"]
    assert (ego.y - h1.y) - 0.5 * (ego.width + h1.width) > 2.8  # the clearance as y goes


def test_following_the_ramp_s_bend_ahead_of_a_follower_is_not_a_lane_change_to_abort():
    """The ego drives the ramp's rounded bend (the path the game plans on) with a faster follower
    12 m behind on the ramp: the ego is the front car and changes no lane, so the shield leaves the
    plan as it is. (Measured before the ramp frame: it aborted "the lane change" step after step,
    the car went on straight through the bend, 1.4 m out of its lane, and SUMO put it on the main
    road, where the follower lost it and then rear-ended it: ramp-follower scene, 3 in 210 runs.)"""
    xs, ys = RAMP_ROAD.ramp_path(CAR.a_lat_comfort)
    for x0 in (330.0, 345.0, 355.0, 365.0):
        state = world(on_ramp("ego", x0, 18.0, role="ego"), on_ramp("h1", x0 - 12.0, 20.0))
        plan = plan_of(along(xs, ys, x0, 18.0))
        out = shield_plan(plan, state, RAMP_ROAD)
        assert not out.shield.intervened, (x0, out.shield)


# --------------------------------------------------------------- a two-sided merge into one lane
def continue_across(x, y0, vy0, y1, v, n=30):
    """A plan that goes on across from (y0, lateral speed vy0 > 0) into the lane centre y1 (cubic
    Hermite, the lateral speed brought to 0 there) at speed v along x."""
    d = 2.0 * (y1 - y0) / vy0
    pts = []
    for k in range(1, n + 1):
        s = min(k * DT, d) / d
        y = (2 * s ** 3 - 3 * s ** 2 + 1) * y0 + (s ** 3 - 2 * s ** 2 + s) * d * vy0 + (3 * s ** 2 - 2 * s ** 3) * y1
        vy = 6 * (s - s * s) * (y1 - y0) / d + (3 * s * s - 4 * s + 1) * vy0 if s < 1 else 0.0
        pts.append(TrajectoryPoint(t=k * DT, x=x + v * k * DT, y=y, speed=math.hypot(v, vy), heading=math.atan2(vy, v)))
    return tuple(pts)


MERGE_LONG = RoadModel(lane_y=(-1.6, 1.6), lane_width=3.2, ramp_y=-4.8, ramp_end_x=400.0, speed_limit=30.0)


def test_a_car_cutting_into_the_target_lane_from_the_far_side_aborts_the_merge():
    """The ego is merging from the acceleration lane into lane 0 (y -3.6, 1 m/s across); a faster
    car 8 m behind in lane 1 changes into lane 0 at 1.5 m/s. Neither the plan nor the abort is
    laterally safe against it, but the abort has more room: the ego must brake its lateral motion
    (both must), not go on across and only brake (ramp-leader, dense background, seed 9: that
    contact, with an earlier ramp speed floor for every merge)."""
    vy = 1.0
    ego = car("ego", 100.0, -3.6, math.hypot(15.0, vy), heading=math.atan2(vy, 15.0), role="ego")
    h2 = car("h2", 92.0, 1.6, math.hypot(22.0, 1.5), heading=-math.atan2(1.5, 22.0))
    plan = plan_of(continue_across(100.0, -3.6, vy, -1.6, 15.0))
    out = shield_plan(plan, world(ego, h2), MERGE_LONG)
    assert out.shield.intervened and out.shield.rule == "lane_change_abort" and out.shield.against == "h2"
    ys = np.array([p.y for p in out.trajectory])
    assert ys.max() < -3.6 + 0.4 and ys[-1] < -4.3  # braked across within 0.4 m, then back onto the lane
    # the same car keeping lane 1 is no reason to abort
    keeping = shield_plan(plan, world(ego, car("h2", 92.0, 1.6, 22.0)), MERGE_LONG)
    assert not keeping.shield.intervened


def _two_sided_merge(y0: float, dx: float, vy_other: float, steps: int = 40) -> float:
    """The ego merges from y0 (1 m/s across, 15 m/s) and replans every step, each plan going on
    into lane 0 and passed through the shield, the car following the plan's first step; h2, 22 m/s,
    ``dx`` along x from the ego in lane 1, changes into lane 0 at ``vy_other`` (< 0) and keeps it.
    Returns the least side-to-side clearance [m] of the two boxes while they overlap along x."""
    from riskgame.planner.core import executed_lat_accel

    ego = car("ego", 100.0, y0, math.hypot(15.0, 1.0), heading=math.atan2(1.0, 15.0), role="ego")
    hx, hy, ay, least = 100.0 + dx, 1.6, 0.0, np.inf
    for k in range(steps):
        t = k * DT
        hvy = vy_other if hy > -1.6 else 0.0
        state = world(ego, car("h2", hx, hy, math.hypot(22.0, hvy), heading=math.atan2(hvy, 22.0)), time=t)
        vx, vy = ego.speed * math.cos(ego.heading), ego.speed * math.sin(ego.heading)
        pts = continue_across(ego.x, ego.y, max(vy, 0.3), -1.6, vx) if ego.y < -1.7 else cruise(ego.x, ego.y, vx)
        plan = Plan(world="w", ego="ego", step=k, time=t, dt=DT, trajectory=tuple(
            TrajectoryPoint(t=t + p.t, x=p.x, y=p.y, speed=p.speed, heading=p.heading) for p in pts))
        out = shield_plan(plan, state, MERGE_LONG, a_lat_now=ay)
        ay = executed_lat_accel(out, state)
        p0 = out.trajectory[0]
        ego = car("ego", p0.x, p0.y, p0.speed, heading=p0.heading, accel=(p0.speed - ego.speed) / DT, role="ego")
        hx, hy = hx + 22.0 * DT, max(-1.6, hy + hvy * DT)
        if abs(hx - ego.x) < 0.5 * (ego.length + 5.0):
            least = min(least, abs(hy - ego.y) - 0.5 * (ego.width + 1.8))
    return least


@pytest.mark.parametrize("y0", [-3.6, -3.2, -2.8])
@pytest.mark.parametrize("dx", [-10.0, -8.0, -6.0, -4.0, -2.0, 0.0])
@pytest.mark.parametrize("vy_other", [-1.0, -1.5, -2.0])
def test_a_two_sided_merge_replanned_every_step_keeps_the_boxes_apart(y0, dx, vy_other):
    """Closed loop over the shield alone: whatever the plan wants, the two never touch while
    alongside (SUMO's default lateral speed of a lane change is 1 m/s; up to twice that here).
    Before the abort took the converging case, 9 of the 36 cases at 1 and 1.5 m/s touched; at
    2 m/s the comfort abort alone left 3 of 18 touching (the emergency abort at a_lat_max mends
    them)."""
    assert _two_sided_merge(y0, dx, vy_other) > 0.0


def test_an_abort_against_a_car_cutting_across_fast_brakes_laterally_within_the_profile():
    """2 m from the ramp's centre, a car 6 m behind crossing at 2 m/s: the comfort abort would
    still touch it as predicted, so the abort brakes harder than a_lat_comfort, within a_lat_max
    and the lateral jerk bound; against 1 m/s the comfort abort keeps clear and is used."""
    vy = 1.0
    ego = car("ego", 100.0, -2.8, math.hypot(15.0, vy), heading=math.atan2(vy, 15.0), role="ego")
    plan = plan_of(continue_across(100.0, -2.8, vy, -1.6, 15.0))
    peaks = {}
    for cross in (1.0, 2.0):
        state = world(ego, car("h2", 94.0, 1.6, math.hypot(22.0, cross), heading=-math.atan2(cross, 22.0)))
        out = shield_plan(plan, state, MERGE_LONG)
        assert out.shield.rule == "lane_change_abort" and out.shield.against == "h2"
        _, _, _, ay = kinematics(state, out)
        assert np.max(np.abs(ay)) <= CAR.a_lat_max + 1e-9
        assert np.max(np.abs(np.diff(ay))) / DT <= RELEASE_MARGIN * CAR.jerk_max + 1e-6
        peaks[cross] = np.max(np.abs(ay))
    assert peaks[1.0] <= CAR.a_lat_comfort + 1e-9 < peaks[2.0]



def test_the_two_sided_abort_does_not_steer_into_a_car_changing_into_the_lane_the_ego_leaves():
    """Four lanes: the ego changes from lane 1 to lane 2 while A crosses from lane 3 into lane 2
    beside it and B from lane 0 into lane 1 beside it. Aborting for A would steer the ego back into
    B's way (the boxes 0.07 m apart, found in review): the plan stands and the ego brakes."""
    road = RoadModel(lane_y=(-1.6, 1.6, 4.8, 8.0), lane_width=3.2, speed_limit=30.0)
    ego = car("ego", 100.0, 2.4, math.hypot(15.0, 1.0), heading=math.atan2(1.0, 15.0), role="ego")
    a = car("A", 98.0, 6.4, math.hypot(22.0, 1.0), heading=-math.atan2(1.0, 22.0))
    b = car("B", 99.0, -1.6, math.hypot(15.0, 1.0), heading=math.atan2(1.0, 15.0))
    plan = plan_of(continue_across(100.0, 2.4, 1.0, 4.8, 15.0))
    out = shield_plan(plan, world(ego, a, b), road)
    assert out.shield.rule != "lane_change_abort"
    # without B the abort for A is taken
    assert shield_plan(plan, world(ego, a), road).shield.rule == "lane_change_abort"
