"""The merge's gap choice (planner/merge_gap.py): against the shield's own RSS check, the deadline
of the acceleration lane, the choice between gaps, and the core's use of it."""

import math

import numpy as np
import pytest

from riskgame.models.road import RoadModel
from riskgame.models.scene import TrajectoryPoint, VehicleState, WorldState
from riskgame.models.vehicle import VehicleProfile
from riskgame.planner.core import PlannerConfig, merge_decision, plan_step
from riskgame.planner.game_builder import SpacingSettings, build_game
from riskgame.planner.merge_gap import GapChoice, MergeGapSettings, _ego_motion, choose_gap, merging
from riskgame.planner.shield import ShieldConfig, check_plan, rss_params

ROAD = RoadModel(lane_y=(-1.6, 1.6), lane_width=3.2, ramp_y=-4.8, ramp_end_x=600.0, speed_limit=25.0,
                 ramp_shape=((100.0, -20.0), (200.0, -4.8)))
P = rss_params(ShieldConfig(), VehicleProfile())
CAR = VehicleProfile()


def _v(vid, x, y, speed, role="human", accel=0.0):
    return VehicleState(id=vid, role=role, x=x, y=y, speed=speed, heading=0.0, accel=accel)


def _state(ego_x, ego_v, others, ego_y=-4.8):
    return WorldState(world="w", step=10, time=1.0, dt=0.1,
                      vehicles=(_v("ego", ego_x, ego_y, ego_v, "ego"),) + tuple(others))


def _lane_change(state, v_ref, lateral_time=3.0, T=30, dt=0.1):
    """The ego's lane change to lane 0 (a smooth cosine in y) at the speed profile the gap choice
    assumes toward ``v_ref``."""
    e = state.by_id()["ego"]
    xs, vs = _ego_motion(e, np.array([v_ref]), T, dt, CAR, ROAD, tau=MergeGapSettings().speed_response_s)
    pts = []
    for k in range(1, T + 1):
        s = min(k * dt / lateral_time, 1.0)
        y = e.y + (ROAD.lane_y[0] - e.y) * 0.5 * (1 - math.cos(math.pi * s))
        pts.append(TrajectoryPoint(t=state.time + k * dt, x=float(xs[0, k]), y=y, speed=float(vs[0, k]),
                                   heading=0.0, accel=float((vs[0, k] - vs[0, k - 1]) / dt)))
    return tuple(pts)


def test_merging_applies_only_on_the_ramp_side_with_a_target():
    assert merging(ROAD, _v("ego", 300, -4.8, 20, "ego"), 0)
    assert not merging(ROAD, _v("ego", 300, -1.6, 20, "ego"), 0)
    assert not merging(ROAD, _v("ego", 300, -4.8, 20, "ego"), None)
    assert not merging(RoadModel(lane_y=(0.0, 3.2)), _v("ego", 300, 0.0, 20, "ego"), 0)


def test_an_empty_lane_is_entered_at_once():
    g = choose_gap(_state(300.0, 22.0, []), "ego", ROAD, 0, P, CAR)
    assert g.go and g.fit_in_s == 0.0 and g.gap == (None, None) or g.gap[1] is None


def test_a_close_follower_at_the_same_speed_is_not_cut_in_front_of():
    """10 m behind at the same speed: RSS wants about 40 m; the ego holds and changes speed."""
    st = _state(300.0, 22.0, [_v("f", 285.0, -1.6, 22.0)])
    g = choose_gap(st, "ego", ROAD, 0, P, CAR)
    assert not g.go and g.fit_in_s > 0
    chk = check_plan(st, "ego", _lane_change(st, 22.0), ShieldConfig(), CAR, ROAD)
    assert chk.dangerous[:, list(chk.ids).index("f")].any()  # the shield agrees: it would abort


@pytest.mark.parametrize("seed", range(12))
def test_a_go_is_a_lane_change_the_shield_accepts(seed):
    """Random target-lane traffic: whenever the choice says go, a lane change at its speed is not
    dangerous against any car of the gap (the same RSS formulas, checked over the plan)."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 5))
    xs = np.sort(rng.uniform(150.0, 450.0, n))
    others = [_v(f"h{i}", float(x), -1.6, float(rng.uniform(15.0, 27.0))) for i, x in enumerate(xs)]
    goes = 0
    for ego_x in np.linspace(210.0, 420.0, 15):
        for ego_v in (15.0, 20.0, 25.0):
            st = _state(float(ego_x), ego_v, others)
            g = choose_gap(st, "ego", ROAD, 0, P, CAR)
            if not g.go:
                continue
            goes += 1
            chk = check_plan(st, "ego", _lane_change(st, g.v_ref), ShieldConfig(), CAR, ROAD)
            for vid in g.gap:
                if vid is not None:
                    assert not chk.dangerous[:, list(chk.ids).index(vid)].any(), (seed, ego_x, ego_v, vid)
    assert goes > 0 or n >= 3  # sparse traffic always leaves a moment to go


def test_the_end_of_the_acceleration_lane_is_a_deadline():
    """Near the end at speed the ego could no longer stop before it while still in the lane: hold."""
    assert choose_gap(_state(330.0, 25.0, []), "ego", ROAD, 0, P, CAR).go
    late = choose_gap(_state(560.0, 25.0, []), "ego", ROAD, 0, P, CAR)
    assert not late.go


def test_the_change_starts_on_the_acceleration_lane_not_the_ramp():
    st = _state(150.0, 20.0, [], ego_y=-12.0)
    g = choose_gap(st, "ego", ROAD, 0, P, CAR)
    assert not g.go and g.fit_in_s > 0


def test_a_gap_ahead_is_reached_by_speeding_up_and_one_behind_by_slowing():
    """Cars alongside the ego with room only far ahead or far behind: the speed goes accordingly."""
    ahead = choose_gap(_state(300.0, 20.0, [_v("a", 302.0, -1.6, 20.0), _v("b", 200.0, -1.6, 20.0),
                                             _v("c", 420.0, -1.6, 20.0)]), "ego", ROAD, 0, P, CAR)
    assert not ahead.go and math.isfinite(ahead.fit_in_s)
    assert ahead.v_ref != pytest.approx(20.0)
    if ahead.gap == ("a", "c"):
        assert ahead.v_ref > 20.0
    elif ahead.gap == ("b", "a"):
        assert ahead.v_ref < 20.0


def test_a_gap_behind_a_car_beside_the_ego_is_reached_by_dropping_back_then_matching_the_lane_speed():
    """Car a beside the ego, car c just ahead of it, car b 80 m behind a, all at the ego's speed:
    the gap (b, a) has room only for the ego at the lane's speed (75 m of bumper space against
    5 m + RSS 38.6 m behind + the accepted 1 s, 24 m, ahead). Holding one slower speed never
    gets it there at that speed; dropping back and then matching does."""
    st = _state(300.0, 22.0, [_v("a", 300.0, -1.6, 22.0), _v("b", 220.0, -1.6, 22.0), _v("c", 322.0, -1.6, 22.0)])
    g = choose_gap(st, "ego", ROAD, 0, P, CAR, spacing=SpacingSettings())
    assert g.gap == ("b", "a") and not g.go and math.isfinite(g.fit_in_s)
    assert g.v_ref < 22.0 - 3.0  # it drops back first
    one_speed = choose_gap(st, "ego", ROAD, 0, P, CAR, MergeGapSettings(switch_step_s=12.0), spacing=SpacingSettings())
    assert one_speed.gap == (None, None) and math.isinf(one_speed.fit_in_s)
    # the game's own 1.5 s ahead does not fit in the same gap (the merge accepts a human's 1 s)
    strict = choose_gap(st, "ego", ROAD, 0, P, CAR, MergeGapSettings(time_headway=1.5), spacing=SpacingSettings())
    assert strict.gap == (None, None)


@pytest.mark.parametrize("dv", [1.0, -1.0, 5.0])
def test_the_motions_close_a_speed_difference_no_faster_than_the_game_s_response(dv):
    """With the response limit the speed difference shrinks at most by dt / tau per step:
    |dv_k| >= |dv_0| (1 - dt / tau)^k; without it the last m/s goes much faster."""
    ego = _v("ego", 300.0, -4.8, 20.0, "ego")
    tau, dt = 1.5, 0.1
    _, v = _ego_motion(ego, np.array([20.0 + dv]), 40, dt, CAR, ROAD, tau=tau)
    left = np.abs(20.0 + dv - v[0])
    assert np.all(left >= abs(dv) * (1.0 - dt / tau) ** np.arange(41) - 1e-12)
    _, v_fast = _ego_motion(ego, np.array([20.0 + dv]), 40, dt, CAR, ROAD)
    assert np.abs(20.0 + dv - v_fast[0, -1]) < left[-1]


def test_the_previous_gap_is_kept_while_it_fits_nearly_as_early():
    st = _state(300.0, 20.0, [_v("a", 302.0, -1.6, 20.0), _v("b", 200.0, -1.6, 20.0), _v("c", 420.0, -1.6, 20.0)])
    best = choose_gap(st, "ego", ROAD, 0, P, CAR)
    other = ("b", "a") if best.gap == ("a", "c") else ("a", "c")
    kept = choose_gap(st, "ego", ROAD, 0, P, CAR, MergeGapSettings(keep_s=20.0), previous=other)
    assert kept.gap == other
    assert choose_gap(st, "ego", ROAD, 0, P, CAR, MergeGapSettings(keep_s=0.0), previous=other).gap == best.gap


def test_settings_are_validated():
    with pytest.raises(ValueError, match="lateral_time_s"):
        MergeGapSettings(lateral_time_s=0.0)
    with pytest.raises(ValueError, match="speeds"):
        MergeGapSettings(speeds=1)
    with pytest.raises(ValueError, match="time_headway"):
        MergeGapSettings(time_headway=-1.0)
    with pytest.raises(ValueError, match="switch_step_s"):
        MergeGapSettings(switch_step_s=0.0)


def test_the_core_holds_the_ego_in_its_lane_until_the_gap_fits():
    """plan_step with target lane 0 and a close follower: the plan stays on the acceleration lane;
    with the gap choice off the game steers over (and the shield has to step in)."""
    st = _state(300.0, 22.0, [_v("f", 287.0, -1.6, 22.0)])
    cfg = PlannerConfig(target_lane=0, max_humans=1)
    g = merge_decision(st, "ego", ROAD, cfg, None)
    assert isinstance(g, GapChoice) and not g.go
    held = plan_step(st, "ego", ROAD, cfg, {})
    assert max(abs(p.y - ROAD.ramp_y) for p in held.plan.trajectory) < 0.3
    assert held.warm is not None and held.warm.merge_gap == g.gap
    assert merge_decision(st, "ego", ROAD, PlannerConfig(target_lane=0, merge_gap=MergeGapSettings(enabled=False)),
                          None) is None


def _merge_game(hold):
    """The ego on the acceleration lane at 22 m/s, a car 20 m ahead in lane 0 at 22 m/s (the
    game's 1.5 s wants 35 m + lengths: a deficit of about 20 m)."""
    st = _state(300.0, 22.0, [_v("a", 320.0, -1.6, 22.0)])
    return build_game(st, "ego", ROAD, {}, 0.0, horizon=60, dt=0.1, radius_m=100.0, max_humans=2, target_lane=0,
                      v_ref=22.0, accel_std=0.3, lat_accel_std=0.1, merge_hold_s=hold)


def test_a_merge_s_accepted_deficit_is_held_through_the_lane_change_then_closed():
    sp = SpacingSettings()
    spec = _merge_game(2.0)
    ego_spacing = spec.constraints[0][0]
    assert ego_spacing.slack is not None
    sigma = ego_spacing.slack[:, ego_spacing.keys.index(("gap", "ego", "a"))]
    h0 = float(ego_spacing.required(22.0, 22.0)[0]) - (20.0 - 5.0)  # s0 + 1.5 s * 22 m/s (+ the smoothing)
    assert h0 == pytest.approx(sp.s0 + sp.time_headway * 22.0 - 15.0, abs=0.5 * sp.eps)
    t = np.arange(61) * 0.1
    np.testing.assert_allclose(sigma[t <= 2.0 + 1e-9], h0, rtol=1e-9)  # held through the lane change
    closing = (t > 2.0) & (t < 2.0 + sp.recovery_time)
    np.testing.assert_allclose(sigma[closing], h0 * (1.0 - (t[closing] - 2.0) / sp.recovery_time), atol=1e-9)
    # not merging: the car a lane away is not the ego's leader yet, so no deficit is accepted
    assert _merge_game(None).constraints[0][0].slack is None


def test_on_the_ramp_proper_the_ego_keeps_a_share_of_the_ramp_s_limit():
    """A slow target lane (5 m/s, a car every 12 m) would have the ego crawl at 5 m/s already on the
    ramp, where it cannot merge and the car behind it on the ramp cannot pass; it keeps half the
    ramp's limit there, and drops to the lane's speed on the acceleration lane. Without a car
    behind it on the ramp it may slow there."""
    road = RoadModel(lane_y=(-1.6, 1.6), lane_width=3.2, ramp_y=-4.8, ramp_end_x=400.0, speed_limit=25.0,
                     ramp_shape=((100.0, -20.0), (200.0, -4.8)), ramp_speed_limit=20.0)
    assert road.acc_start_x == pytest.approx(200.0)
    queue = [_v(f"h{i}", 130.0 + 12.0 * i, -1.6, 5.0) for i in range(45)]
    follower = _v("f", 120.0, -16.0, 16.0)  # on the ramp, 30 m behind
    on_ramp = _state(150.0, 16.0, queue + [follower], ego_y=-12.4)
    crawl = choose_gap(on_ramp, "ego", road, 0, P, CAR, MergeGapSettings(ramp_floor_share=0.0))
    kept = choose_gap(on_ramp, "ego", road, 0, P, CAR)
    assert not kept.go and crawl.v_ref < 10.0 <= kept.v_ref
    alone = choose_gap(_state(150.0, 16.0, queue, ego_y=-12.4), "ego", road, 0, P, CAR)
    assert alone.v_ref < 10.0
    on_lane = _state(300.0, 16.0, [_v(f"h{i}", 130.0 + 12.0 * i, -1.6, 5.0) for i in range(45)])
    assert choose_gap(on_lane, "ego", road, 0, P, CAR).v_ref < 10.0  # on the acceleration lane: no floor
    # the candidate motions keep the floor until the acceleration lane, then go for their goal
    e = on_ramp.by_id()["ego"]
    xs, vs = _ego_motion(e, np.array([0.0]), 120, 0.1, CAR, road, tau=1.5, floor_share=0.5)
    assert vs[0, xs[0] < 200.0].min() >= 10.0 - 1e-9 and vs[0, -1] < 5.0
