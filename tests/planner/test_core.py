"""The planning core on hand-made merge scenes (no SUMO, no Zenoh)."""

import math
from dataclasses import replace

import numpy as np
import pytest

from riskgame.models.road import RoadModel
from riskgame.models.scene import HumanEstimate, VehicleState, WorldState
from riskgame.planner.core import PlannerConfig, WarmStart, plan_step
from riskgame.planner.risk_scale import RiskScale
from riskgame.solvers.ileq import IleqSettings

ROAD = RoadModel(lane_y=(-1.6, 1.6), lane_width=3.2, ramp_y=-4.8, ramp_end_x=250.0, speed_limit=30.0)
CFG = PlannerConfig(target_lane=0, v_ref=25.0)


def scene(ego, *humans, step=0):
    """ego / humans as (x, y, speed)."""
    vs = [VehicleState("ego", "ego", *ego, heading=0.0)]
    vs += [VehicleState(f"h{k}", "human", *h, heading=0.0) for k, h in enumerate(humans, 1)]
    return WorldState("default", step, step * 0.1, 0.1, tuple(vs))


def theta(**by_id):
    return {h: HumanEstimate(cmetric=None, theta=t, cls="configured") for h, t in by_id.items()}


def end_x(plan, vid=None):
    pts = plan.trajectory if vid is None else plan.predictions[vid]
    return pts[-1].x


def game_end(out, vid="ego"):
    """(x, y) of ``vid`` at the end of the game's equilibrium (before the RSS shield)."""
    k = out.spec.ids.index(vid)
    return out.result.X[-1, 4 * k] + out.spec.x_offset, out.result.X[-1, 4 * k + 1]


def test_ego_yields_to_a_faster_human_closer_to_the_merge():
    out = plan_step(scene((100.0, -4.8, 22.0), (108.0, -1.6, 26.0)), "ego", ROAD, CFG, {})
    assert out.plan.solver.converged and not out.plan.solver.fallback
    assert end_x(out.plan) < end_x(out.plan, "h1") - 5.0  # the human passes first, with a gap


def test_ego_goes_first_when_it_has_the_gap():
    """The game's equilibrium goes first. The gap (10 m bumper to bumper at 24 m/s, 0.4 s for the
    human behind) is below RSS's safe distance, so the shield aborts the merge in the plan sent."""
    out = plan_step(scene((100.0, -4.8, 24.0), (85.0, -1.6, 24.0)), "ego", ROAD, CFG, {})
    p = out.plan
    assert p.solver.converged
    (x_ego, y_ego), (x_h1, _) = game_end(out), game_end(out, "h1")
    assert x_ego > x_h1 + 5.0
    assert abs(y_ego - ROAD.lane_y[0]) < 0.8  # (nearly) merged into lane 0 in 3 s
    assert out.shield.intervened and out.shield.rule == "lane_change_abort" and out.shield.against == "h1"


def test_ego_slows_more_behind_a_risk_seeking_human():
    """Following a human in lane 0: against a risk-seeking human (theta < 0) the game has the
    ego brake more (it ends farther back) than against a risk-averse one, at the ends of the
    paper's range (on the scene's scale, planner/risk_scale.py). (15 m behind a car 5 m/s slower
    is RSS-dangerous: the shield brakes in both plans sent.)"""
    sc = scene((100.0, -1.6, 25.0), (120.0, -1.6, 20.0))
    seeking = plan_step(sc, "ego", ROAD, CFG, theta(h1=-5.0))
    averse = plan_step(sc, "ego", ROAD, CFG, theta(h1=5.0))
    assert game_end(seeking)[0] < game_end(averse)[0] - 0.5
    assert seeking.plan.humans["h1"].theta == -5.0 and not averse.plan.solver.breakdown_clamped
    assert seeking.shield.intervened and averse.shield.rule == "longitudinal"


def test_plans_are_finite_and_carry_the_contract_fields():
    out = plan_step(scene((100.0, -4.8, 22.0), (108.0, -1.6, 26.0), (80.0, 1.6, 28.0)), "ego", ROAD, CFG,
                    theta(h1=0.5, h2=-1.0))
    p = out.plan
    assert len(p.trajectory) == CFG.horizon and set(p.predictions) == {"h1", "h2"}
    arr = np.array([[q.t, q.x, q.y, q.speed, q.heading, q.accel] for q in p.trajectory])
    assert np.all(np.isfinite(arr))
    np.testing.assert_allclose(np.diff(arr[:, 0]), CFG.dt)
    # physics sanity: x advances by about speed * dt
    np.testing.assert_allclose(np.diff(arr[:, 1]), 0.5 * (arr[1:, 3] + arr[:-1, 3]) * CFG.dt, atol=0.05)


def test_breakdown_shrinks_the_offending_theta_and_says_so():
    """On the raw scale (theta played as given) a human theta of 5 breaks the recursion down here."""
    raw = replace(CFG, risk_scale=RiskScale(mode="raw"))
    out = plan_step(scene((100.0, -1.6, 25.0), (120.0, -1.6, 20.0)), "ego", ROAD, raw, theta(h1=5.0))
    p = out.plan
    assert p.solver.breakdown_clamped == ("h1",)
    assert 0.0 <= p.humans["h1"].theta < 5.0
    assert not p.solver.fallback


def test_warm_start_from_the_previous_plan_converges_faster():
    sc0 = scene((100.0, -4.8, 22.0), (108.0, -1.6, 26.0))
    first = plan_step(sc0, "ego", ROAD, CFG, {})
    # the world moved one step as planned
    X = first.result.X
    sc1 = WorldState("default", 1, 0.1, 0.1, (
        VehicleState("ego", "ego", X[1, 0] + 100.0, X[1, 1], math.hypot(X[1, 2], X[1, 3]), math.atan2(X[1, 3], X[1, 2])),
        VehicleState("h1", "human", X[1, 4] + 100.0, X[1, 5], math.hypot(X[1, 6], X[1, 7]), math.atan2(X[1, 7], X[1, 6]))))
    cold = plan_step(sc1, "ego", ROAD, CFG, {})
    warm = plan_step(sc1, "ego", ROAD, CFG, {}, first.warm)
    assert warm.result.iterations <= cold.result.iterations
    assert isinstance(first.warm, WarmStart)


def test_iteration_limit_returns_best_iterate_flagged():
    cfg = PlannerConfig(target_lane=0, v_ref=25.0, ileq=IleqSettings(max_iter=1))
    p = plan_step(scene((100.0, -4.8, 22.0), (108.0, -1.6, 26.0)), "ego", ROAD, cfg, {}).plan
    assert not p.solver.converged and p.solver.reason == "iteration limit" and not p.solver.fallback
    assert all(math.isfinite(q.x) for q in p.trajectory)


def test_a_failed_solve_gives_a_flagged_braking_profile():
    bad = scene((100.0, -4.8, float("nan")), (108.0, -1.6, 26.0))
    p = plan_step(bad, "ego", ROAD, CFG, {}).plan
    assert p.solver.fallback and "solver failed" in p.solver.reason
    speeds = [q.speed for q in p.trajectory]
    assert all(b <= a for a, b in zip(speeds, speeds[1:])) and all(math.isfinite(q.x) for q in p.trajectory)
