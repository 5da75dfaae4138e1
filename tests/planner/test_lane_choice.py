"""Lane choice by the risk-sensitive ego criterion (planner/lane_choice.py), on synthetic scenes."""

import math

import numpy as np
import pytest

from riskgame.models.road import RoadModel
from riskgame.models.scene import VehicleState, WorldState
from riskgame.planner.core import PlannerConfig, plan_step
from riskgame.planner.core import warm_start_for
from riskgame.planner.lane_choice import LaneChooser, ego_criterion, lq_path_cost
from riskgame.solvers.riccati import solve_riccati
from riskgame.solvers.ileq import IleqSettings

UNTIMED = PlannerConfig(ileq=IleqSettings(time_budget_s=3600.0))  # the iteration cap binds, not the load

ROAD = RoadModel(lane_y=(-3.2, 0.0, 3.2), speed_limit=30.0)


def scene(gap=15.0, v_lead=25.0, v_ego=25.0, side=None, step=10):
    """The ego in the middle lane; a leader ``gap`` m ahead in its lane; optionally a car in the
    left lane at x = ``side``."""
    vs = [VehicleState("ego", "ego", 0.0, 0.0, v_ego, 0.0, lane_index=1),
          VehicleState("h0", "human", gap, 0.0, v_lead, 0.0, lane_index=1)]
    if side is not None:
        vs.append(VehicleState("h1", "human", side, 3.2, 30.0, 0.0, lane_index=2))
    return WorldState("w", step, step * 0.1, 0.1, tuple(vs))


def test_lq_path_cost_matches_the_solver_at_zero_noise():
    out = plan_step(scene(), "ego", ROAD, PlannerConfig(target_lane=1, accel_std=0.0, lat_accel_std=0.0, human_accel_std=0.0,
                                                                 human_lat_accel_std=0.0), {})
    lq = out.result.lq_game
    sol = solve_riccati(lq)
    assert lq_path_cost(lq, sol.x_mean, sol.u_mean, 0) == pytest.approx(float(sol.risk_cost[0]), rel=1e-9, abs=1e-9)


def test_risk_premium_grows_with_theta():
    premiums = []
    for theta in (-2.0, 0.0, 1.0):
        out = plan_step(scene(gap=12.0), "ego", ROAD, PlannerConfig(theta_ego=theta, target_lane=1, ileq=UNTIMED.ileq), {})
        premiums.append(ego_criterion(out)[1])
    assert premiums[0] < premiums[1] < premiums[2]
    assert premiums[1] > 0  # theta = 0: 1/2 tr(W Z) terms


def test_fallback_costs_infinity():
    from riskgame.planner.core import fallback_outcome

    out = fallback_outcome(scene(), "ego", PlannerConfig(), "test")
    j, p = ego_criterion(out)
    assert j == math.inf and math.isnan(p)


def test_free_road_keeps_the_lane():
    ch = LaneChooser("ego", ROAD, UNTIMED, decision_horizon=60)
    out = ch(scene(gap=60.0, v_lead=30.0, v_ego=30.0), {})
    assert ch.last.target == 1 and not ch.last.committed and ch.lane_changes == 0
    assert set(ch.last.costs) == {0, 1, 2}
    assert len(out.plan.trajectory) == PlannerConfig().horizon  # the plan itself: the planning horizon


def test_blocked_neutral_ego_changes_lane_with_a_long_decision_horizon():
    """Closing on a slower leader: over 6 s passing it is clearly cheaper than braking behind it
    (about half the criterion). (Over the 3 s planning horizon the two are within about 10 % of
    each other, either way by the scene: not asserted.)"""
    long = LaneChooser("ego", ROAD, UNTIMED, decision_horizon=60)
    long(scene(gap=45.0, v_lead=22.0), {})
    assert long.last.target in (0, 2) and long.last.committed and long.lane_changes == 1
    assert long.last.costs[long.last.target] < 0.8 * long.last.costs[1]


def test_commitment_until_arrival():
    ch = LaneChooser("ego", ROAD, UNTIMED, decision_horizon=60)
    ch(scene(gap=45.0, v_lead=22.0, step=10), {})
    target = ch.last.target
    assert target != 1
    ch(scene(gap=45.0, v_lead=22.0, step=11), {})  # still in lane 1: committed, one solve, no candidate costs
    assert ch.last.committed and ch.last.target == target and ch.last.costs == {}
    arrived = WorldState("w", 12, 1.2, 0.1, (VehicleState("ego", "ego", 0.0, ROAD.lane_y[target], 30.0, 0.0),))
    ch(arrived, {})
    assert not ch.last.committed and ch.last.current == target


def test_decide_every_skips_decisions():
    ch = LaneChooser("ego", ROAD, UNTIMED, decide_every=5)
    ch(scene(gap=60.0, v_lead=30.0, v_ego=30.0, step=10), {})
    assert ch.last.costs
    for k in range(11, 15):
        ch(scene(gap=60.0, v_lead=30.0, v_ego=30.0, step=k), {})
        assert ch.last.costs == {}
    ch(scene(gap=60.0, v_lead=30.0, v_ego=30.0, step=15), {})
    assert set(ch.last.costs) == {0, 1, 2}


def test_aged_warm_start_shifts():
    from riskgame.planner.core import WarmStart

    u = np.arange(10.0).reshape(5, 2)
    w = WarmStart(step=3, controls={"ego": u})
    assert warm_start_for(w, 4) is w
    a = warm_start_for(w, 6)
    assert a.step == 5 and np.array_equal(a.controls["ego"], np.vstack([u[2:], u[-1:], u[-1:]]))
    assert warm_start_for(w, 3) is None and warm_start_for(w, 100) is None and warm_start_for(None, 4) is None


def test_bad_arguments():
    with pytest.raises(ValueError):
        LaneChooser("ego", ROAD, UNTIMED, decide_every=0)
    with pytest.raises(ValueError):
        LaneChooser("ego", ROAD, UNTIMED, decision_horizon=1)
    with pytest.raises(ValueError):
        LaneChooser("ego", ROAD, UNTIMED, arrive_tol_m=0.0)


def test_every_candidate_carries_the_controls_that_were_driven():
    """At a decision step each candidate lane is planned, but only the chosen plan is driven:
    every candidate's warm start carries the driven plan's first controls as ``applied`` (the next
    plans' u_{-1} and the shield's lateral start), not its own, which no car executed."""
    ch = LaneChooser("ego", ROAD, UNTIMED, decide_every=1, decision_horizon=None)
    out = ch(scene(), {})
    assert len(ch._warm) == 3  # the ego's lane and both neighbours were planned
    own = {key: w for key, w in ch._warm.items() if w is out.warm}
    assert len(own) == 1
    for w in ch._warm.values():
        assert set(w.applied) == set(out.warm.applied)
        for vid, u in out.warm.applied.items():
            np.testing.assert_array_equal(w.applied[vid], u)
