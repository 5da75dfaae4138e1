"""The planning core on hand-made merge scenes (no SUMO, no Zenoh)."""

import math
from dataclasses import replace

import numpy as np
import pytest


from riskgame.models.road import RoadModel
from riskgame.models.spacing import bumper_gap, lateral_clearance, required_gap
from riskgame.models.scene import HumanEstimate, VehicleState, WorldState
from riskgame.planner.core import PlannerConfig, WarmStart, plan_step
from riskgame.planner.merge_gap import MergeGapSettings
from riskgame.planner.risk_scale import RiskScale
from riskgame.solvers.ileq import IleqSettings

ROAD = RoadModel(lane_y=(-1.6, 1.6), lane_width=3.2, ramp_y=-4.8, ramp_end_x=250.0, speed_limit=30.0)
# the iteration cap binds; the game's own merge is tested here, so the gap choice that holds the ego
# until a gap fits (planner/merge_gap.py, tests/planner/test_merge_gap.py) is off
CFG = PlannerConfig(target_lane=0, v_ref=25.0, ileq=IleqSettings(time_budget_s=3600.0),
                    merge_gap=MergeGapSettings(enabled=False))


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


def overlap_deficit(out, follower="ego"):
    """Largest shortfall [m] of the speed-dependent spacing (models.spacing, the config's s0, T_h,
    b; less the recovery slack) of ``follower`` along the plan, at the steps where its box
    overlaps another's laterally and it is behind."""
    X, spec, cfg = out.result.X, out.spec, CFG.spacing
    k = spec.ids.index(follower)
    th = cfg.time_headway if k == 0 else cfg.human_time_headway
    worst = -np.inf
    for j in range(len(spec.ids)):
        if j == k:
            continue
        f, l = 4 * k, 4 * j
        behind = X[1:, f] <= X[1:, l]
        over = lateral_clearance(X[1:, f + 1], X[1:, l + 1], 1.8, 1.8) < 0
        need = required_gap(X[1:, f + 2], X[1:, l + 2], cfg.s0, th, cfg.decel)
        short = need - bumper_gap(X[1:, l], X[1:, f], 5.0, 5.0)
        con = [c for c in spec.constraints[k] if ("gap", follower, spec.ids[j]) in getattr(c, "keys", ())][0]
        if getattr(con, "slack", None) is not None:
            short = short - con.slack[1:, con.keys.index(("gap", follower, spec.ids[j]))]
        if np.any(behind & over):
            worst = max(worst, float(np.max(short[behind & over])))
    return worst


def test_ego_yields_to_a_faster_human_closer_to_the_merge():
    out = plan_step(scene((100.0, -4.8, 22.0), (108.0, -1.6, 26.0)), "ego", ROAD, CFG, {})
    assert not out.plan.solver.fallback
    assert end_x(out.plan) < end_x(out.plan, "h1") - 5.0  # the human passes first, with a gap
    assert overlap_deficit(out) <= CFG.al.tol  # never in the human's lane without the spacing


@pytest.mark.parametrize("lead", [(130.0, -1.6, 20.0), (115.0, -1.6, 22.0), (160.0, -0.8, 10.0),
                                  (170.0, -1.6, 22.0)])
def test_the_ego_keeps_the_spacing_wherever_it_shares_a_lane(lead):
    """Behind a slower car (some closer than the spacing at the start: a cut-in 10 m ahead, one
    halfway between the lanes): wherever the boxes overlap laterally, the plan keeps the spacing (less
    the recovery slack of a deficit present at the start)."""
    out = plan_step(scene((100.0, -1.6, 25.0), lead), "ego", ROAD, CFG, {})
    assert not out.plan.solver.fallback
    assert overlap_deficit(out) <= CFG.al.tol


def test_ego_goes_first_when_it_has_the_gap():
    """The game's equilibrium goes first (within the comfort lateral acceleration it no longer
    overshoots lane 0's centre, by about 1 m at 3 s with a_lat_max). The gap (10 m bumper to bumper at 24 m/s, 0.4 s for the
    human behind) is below RSS's safe distance, so the shield aborts the merge in the plan sent."""
    out = plan_step(scene((100.0, -4.8, 24.0), (85.0, -1.6, 24.0)), "ego", ROAD, CFG, {})
    p = out.plan
    assert not p.solver.fallback and out.constrained.violation <= CFG.al.tol
    (x_ego, y_ego), (x_h1, _) = game_end(out), game_end(out, "h1")
    assert x_ego > x_h1 + 5.0
    assert abs(y_ego - ROAD.lane_y[0]) < 0.8  # (nearly) merged into lane 0 in 3 s
    assert out.shield.intervened and out.shield.rule == "lane_change_abort" and out.shield.against == "h1"


def test_a_risk_averse_ego_keeps_more_distance_than_a_risk_seeking_one():
    """Following a slower human in lane 0 at about the spacing: at the ends of the paper's range
    (on the scene's scale, planner/risk_scale.py) a risk-averse ego ends farther back in the game's
    equilibrium than a risk-seeking one. (A leader's own theta no longer matters here: with the
    spacing a constraint of the follower, the leader's cost does not depend on the ego.)"""
    sc = scene((100.0, -1.6, 25.0), (150.0, -1.6, 20.0))
    seeking = plan_step(sc, "ego", ROAD, replace(CFG, theta_ego=-5.0), {})
    averse = plan_step(sc, "ego", ROAD, replace(CFG, theta_ego=5.0), {})
    assert game_end(averse)[0] < game_end(seeking)[0] - 0.3


def test_a_human_theta_changes_its_predicted_yielding_in_the_merge():
    """The human behind the merging ego keeps the spacing too: a risk-seeking human (theta < 0)
    is predicted to hold on farther than a risk-averse one (the game's equilibrium)."""
    sc = scene((100.0, -4.8, 24.0), (85.0, -1.6, 24.0))
    seeking = plan_step(sc, "ego", ROAD, CFG, theta(h1=-5.0))
    averse = plan_step(sc, "ego", ROAD, CFG, theta(h1=5.0))
    assert game_end(seeking, "h1")[0] > game_end(averse, "h1")[0] + 0.3
    assert seeking.plan.humans["h1"].theta == -5.0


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
    assert warm.constrained.iterations <= cold.constrained.iterations  # LQ solves over all AL iterations
    assert isinstance(first.warm, WarmStart) and first.warm.multipliers
    # the multipliers come back shifted by one step, keyed by agent ids
    key = next(iter(first.constrained.multipliers))
    np.testing.assert_array_equal(first.warm.multipliers[key][:-1], first.constrained.multipliers[key][1:])


def test_iteration_limit_returns_best_iterate_flagged():
    cfg = PlannerConfig(target_lane=0, v_ref=25.0, ileq=IleqSettings(max_iter=1))
    p = plan_step(scene((100.0, -4.8, 22.0), (108.0, -1.6, 26.0)), "ego", ROAD, cfg, {}).plan
    assert not p.solver.converged and p.solver.reason.startswith("iteration limit") and not p.solver.fallback
    assert all(math.isfinite(q.x) for q in p.trajectory)


def test_a_failed_solve_gives_a_flagged_braking_profile():
    bad = scene((100.0, -4.8, float("nan")), (108.0, -1.6, 26.0))
    p = plan_step(bad, "ego", ROAD, CFG, {}).plan
    assert p.solver.fallback and "solver failed" in p.solver.reason
    speeds = [q.speed for q in p.trajectory]
    assert all(b <= a for a, b in zip(speeds, speeds[1:])) and all(math.isfinite(q.x) for q in p.trajectory)


def _normal_accel(out, k: int = 0) -> np.ndarray:
    """Agent k's planned acceleration across its direction of travel [T] (m/s2), from the game's
    solution: (v_x a_y - v_y a_x) / |v| at each step's start."""
    X, U = out.result.X, out.result.U
    vx, vy = X[:-1, 4 * k + 2], X[:-1, 4 * k + 3]
    ax, ay = U[:, 2 * k], U[:, 2 * k + 1]
    return (vx * ay - vy * ax) / np.maximum(np.hypot(vx, vy), 1e-9)


def test_every_player_plans_its_lateral_acceleration_within_the_comfort_limit():
    """A merge the equilibrium makes at once (the scene above): with ``comfort_lateral`` every
    player's acceleration across its path stays within ``a_lat_comfort``; without it the ego's lane
    change uses more (up to ``a_lat_max``), so the bound is what keeps it."""
    sc = scene((100.0, -4.8, 24.0), (85.0, -1.6, 24.0))
    p = CFG.vehicle
    comfort = plan_step(sc, "ego", ROAD, CFG, {})
    hard = plan_step(sc, "ego", ROAD, replace(CFG, comfort_lateral=False), {})
    for k in range(len(comfort.spec.ids)):
        assert np.max(np.abs(_normal_accel(comfort, k))) <= p.a_lat_comfort + 1e-6
    assert p.a_lat_comfort + 0.2 < np.max(np.abs(_normal_accel(hard))) <= p.a_lat_max + 1e-6


def test_a_plan_the_shield_changed_is_the_next_plan_s_previous_control():
    """The shield aborts the merge of the ego-goes-first scene: what the car executes is the
    shield's plan, so its first lateral acceleration (not the game's) is carried as the ego's
    u_{-1} (the next game's jerk bound and the next abort start from it)."""
    from riskgame.planner.core import executed_lat_accel

    sc = scene((100.0, -4.8, 24.0), (85.0, -1.6, 24.0))
    out = plan_step(sc, "ego", ROAD, CFG, {})
    assert out.plan.shield.intervened and out.plan.shield.rule == "lane_change_abort"
    game_ay = float(out.result.U[0, 1])
    sent_ay = executed_lat_accel(out.plan, sc)
    assert abs(game_ay - sent_ay) > 0.1  # the abort does not steer as the game planned
    assert out.warm.applied["ego"][1] == pytest.approx(sent_ay, abs=1e-12)
    # a plan the shield leaves alone carries the game's own control: the same first step
    free = plan_step(scene((100.0, -1.6, 25.0)), "ego", ROAD, CFG, {})
    assert not free.plan.shield.intervened
    assert free.warm.applied["ego"][1] == pytest.approx(float(free.result.U[0, 1]), abs=1e-12)
    assert executed_lat_accel(free.plan, scene((100.0, -1.6, 25.0))) == pytest.approx(float(free.result.U[0, 1]), abs=1e-6)


RAMP_ROAD = RoadModel(lane_y=(-1.6, 1.6), lane_width=3.2, ramp_y=-4.8, ramp_end_x=596.0, speed_limit=25.0,
                      ramp_shape=((200.0, -36.8), (360.0, -6.4), (398.48, -4.86), (401.48, -4.8)), ramp_speed_limit=20.0)


def _on_ramp(vid, role, x, v):
    xs, ys = np.array(RAMP_ROAD.ramp_shape).T
    i = int(np.searchsorted(xs, x)) - 1
    return VehicleState(vid, role, x, float(np.interp(x, xs, ys)), v,
                        math.atan2(ys[i + 1] - ys[i], xs[i + 1] - xs[i]))


def test_the_ego_keeps_its_lane_through_the_ramp_s_bend_braking_with_a_follower_behind():
    """Receding horizon through the merge scenario's ramp corner (0.148 rad at x = 360), the ego
    braking toward 8 m/s, a human 25 m behind on the ramp at up to 17 m/s: the executed path stays on
    the ramp's rounded centre line and the car's box inside its lane. (Before the ramp's frame,
    path heading and rounded corners: 1.4 m out on the outside, the ramp-follower scene's
    rear-ends.)"""
    cfg = replace(CFG, target_lane=None, v_ref=8.0)
    ego, h1 = _on_ramp("ego", "ego", 335.0, 19.5), _on_ramp("h1", "human", 310.0, 17.0)
    xs, ys = RAMP_ROAD.ramp_path(cfg.vehicle.a_lat_comfort)
    px, py = np.array(RAMP_ROAD.ramp_shape).T
    warm, worst_path, worst_lane, speeds = None, 0.0, 0.0, []
    for step in range(50):
        state = WorldState("default", step, step * 0.1, 0.1, (ego, h1))
        out = plan_step(state, "ego", RAMP_ROAD, cfg, {}, warm)
        assert out.plan.shield is None or not out.plan.shield.intervened, out.plan.shield
        p = out.plan.trajectory[0]
        if p.x < RAMP_ROAD.acc_start_x:
            worst_path = max(worst_path, abs(p.y - float(np.interp(p.x, xs, ys))))
            worst_lane = max(worst_lane, abs(p.y - float(np.interp(p.x, px, py))))
        ego = VehicleState("ego", "ego", p.x, p.y, p.speed, p.heading, accel=(p.speed - ego.speed) / 0.1)
        v_h = min(17.0, max(0.0, (ego.x - h1.x - 5.0 - 5.0) / 1.0))  # keeps 1 s, 5 m behind the ego
        h1 = _on_ramp("h1", "human", h1.x + v_h * 0.1, v_h)
        warm = out.warm
        speeds.append(p.speed)
    assert ego.x > 380.0 and speeds[-1] < 12.0  # through the corner, braking
    # within 0.3 m of the rounded centre line (which passes 0.55 m inside the corner), its box at
    # most 0.1 m over the 3.2 m lane's edge (0.7 m each side of a 1.8 m car): measured 0.28 m and
    # 0.74 m; the effort on a_y makes it cut the corner a little more than the rounded line does
    assert worst_path < 0.3
    assert worst_lane + 0.5 * 1.8 < 0.5 * 3.2 + 0.1


def test_behind_a_slower_car_on_the_ramp_s_slope_the_game_keeps_the_spacing(monkeypatch):
    """A leader 55 m ahead on the ramp's 0.19 slope is 10 m higher in y, far outside the spacing
    constraint's lateral gate as y goes; across the ramp (the pair's lateral frame) it is in the
    ego's lane, and the game's plan keeps the spacing behind it (within the smoothing's 0.25 m)."""
    cfg = replace(CFG, target_lane=None, v_ref=20.0)
    state = WorldState("default", 0, 0.0, 0.1, (_on_ramp("ego", "ego", 255.0, 16.0), _on_ramp("h1", "human", 310.0, 10.0)))

    def worst_deficit(out):
        X, sp = out.result.X, cfg.spacing
        need = required_gap(X[1:, 2], X[1:, 6], sp.s0, sp.time_headway, sp.decel)
        return float(np.max(need - bumper_gap(X[1:, 4], X[1:, 0], 5.0, 5.0)))

    assert worst_deficit(plan_step(state, "ego", RAMP_ROAD, cfg, {})) < 0.25
    monkeypatch.setattr(RoadModel, "ramp_shift", lambda self: (np.zeros(0), np.zeros(0)))  # pairs in y
    assert worst_deficit(plan_step(state, "ego", RAMP_ROAD, cfg, {})) > 5.0
