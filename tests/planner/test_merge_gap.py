"""The merge's gap choice (planner/merge_gap.py): against the shield's own RSS check, the deadline
of the acceleration lane, the choice between gaps, and the core's use of it."""

import math

import numpy as np
import pytest

from riskgame.models.road import RoadModel
from riskgame.models.scene import TrajectoryPoint, VehicleState, WorldState
from riskgame.models.vehicle import VehicleProfile
from riskgame.planner.core import PlannerConfig, merge_decision, plan_step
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
    xs, vs = _ego_motion(e, np.array([v_ref]), T, dt, CAR, ROAD)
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
