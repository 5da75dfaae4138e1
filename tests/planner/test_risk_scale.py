"""theta on the scene's scale (issue 11): the mapping, the breakdown bound it is relative to, and
the planner playing the paper's whole range without breakdown."""

import math
from dataclasses import replace

import numpy as np
import pytest

from riskgame.models.scene import HumanEstimate, VehicleState, WorldState
from riskgame.planner.core import PlannerConfig, plan_step
from riskgame.planner.risk_scale import RiskScale, game_theta, kappa, premium_factor, scene_bound, seeking_reach, user_theta
from riskgame.service.codec import decode_plan, encode_plan
from riskgame.solvers.lq_game import BreakdownError
from riskgame.solvers.random_games import random_game
from riskgame.solvers.riccati import riccati_pass


def test_mapping_ends_and_inverse():
    b = np.array([2.0, 10.0, np.inf])
    mirror = RiskScale(rho=0.7, seeking="mirror")
    np.testing.assert_allclose(game_theta([5.0, -5.0, 5.0], b, mirror), [1.4, -7.0, 0.7 * mirror.max_bound])
    np.testing.assert_allclose(game_theta([9.0, 0.0, -9.0], b, mirror), [1.4, 0.0, -0.7 * mirror.max_bound])  # clipped
    s = RiskScale(rho=0.7)
    # the averse side is the mirror's; -5 reaches kappa = -1.7228 (log(1 + x) / x = 1 / f(0.7))
    np.testing.assert_allclose(game_theta([5.0, 2.5, 9.0], b, s), [1.4, 3.5, 0.7 * s.max_bound])
    assert seeking_reach(s) == pytest.approx(1.72285, abs=1e-5)
    np.testing.assert_allclose(game_theta([-5.0, -9.0], b[:2], s), [-2.0 * 1.72285, -10.0 * 1.72285], rtol=1e-5)
    for scale in (s, mirror):
        for u, bi in ((2.5, 2.0), (-4.0, 10.0), (-1e-7, 3.0), (-0.003, 3.0), (-5.0, 1.0)):
            assert user_theta(game_theta([u], [bi], scale)[0], bi, scale) == pytest.approx(u, rel=1e-9, abs=1e-15)
    raw = RiskScale(mode="raw")
    np.testing.assert_allclose(game_theta([1.5, -2.0], b[:2], raw), [1.5, -2.0])
    with pytest.raises(ValueError, match="rho"):
        RiskScale(rho=1.0)
    with pytest.raises(ValueError, match="seeking"):
        RiskScale(seeking="both")


@pytest.mark.parametrize("rho", [0.3, 0.7, 0.95])
def test_seeking_divides_the_premium_as_averse_multiplies_it(rho):
    """On the premium curve f(kappa) = -log(1 - kappa) / kappa: f(kappa(-u)) f(kappa(+u)) = 1 for
    every u, kappa increasing in u, kappa(+u) = rho u / 5; the reach is finite for every rho < 1."""
    s = RiskScale(rho=rho)
    u = np.concatenate([-np.logspace(-9, np.log10(5.0), 200), np.linspace(0.0, 5.0, 101)])
    k_minus, k_plus = kappa(u, s), kappa(-u, s)
    np.testing.assert_allclose(premium_factor(k_minus) * premium_factor(k_plus), 1.0, rtol=1e-12)
    grid = np.linspace(-5.0, 5.0, 1001)
    assert np.all(np.diff(kappa(grid, s)) > 0)
    np.testing.assert_allclose(kappa(np.linspace(0, 5, 11), s), rho * np.linspace(0, 1, 11), rtol=0, atol=1e-15)
    assert rho < seeking_reach(s) < np.inf


@pytest.mark.parametrize("kappa_value", [0.3, -0.6, -1.72])
def test_premium_factor_is_the_entropic_criterion_of_a_gaussian_mode(kappa_value):
    """Monte Carlo: Psi = lambda w^2 / 2, w ~ N(0, 1); (1/theta) log E exp(theta Psi) over its
    risk-neutral value lambda / 2 equals f(theta lambda) (1e6 draws, seeded, within 1 %)."""
    rng = np.random.default_rng(11)
    lam = 2.0
    theta = kappa_value / lam
    w = rng.standard_normal(1_000_000)
    psi = 0.5 * lam * w * w
    crit = np.log(np.mean(np.exp(theta * psi))) / theta
    assert crit / (0.5 * lam) == pytest.approx(float(premium_factor(np.array(kappa_value))), rel=0.01)


@pytest.mark.parametrize("seed", range(6))
def test_scene_bound_is_the_joint_breakdown_fraction(seed):
    """Every player at its bound: the recursion holds; one bisection step further: it breaks down
    (unless the neutral margin itself is never reached)."""
    rng = np.random.default_rng(seed)
    game = random_game(rng, N=2 + seed % 2, n=4, T=12, w_scale=0.5, theta_range=(0.0, 0.0))
    s = RiskScale(iterations=8)
    b = scene_bound(game, s)
    b0 = riccati_pass(game, bound=True).theta_max
    assert np.all(b <= b0 + 1e-12) and np.all(b > 0)
    riccati_pass(game.with_theta(b), bound=False)  # holds
    frac = float(np.max(b / np.minimum(b0, s.max_bound)))
    if frac < 1 - 2.0 ** -s.iterations:
        with pytest.raises(BreakdownError):
            riccati_pass(game.with_theta(b * (frac + 2.0 ** -s.iterations) / frac), bound=False)


def _merge_state(step, dx=5.0, v_h=22.0):
    return WorldState("w", step, step * 0.1, 0.1, (VehicleState("ego", "ego", 450.0 + 2.0 * step, -4.8, 20.0, 0.0),
                                                    VehicleState("h0", "human", 450.0 + dx + 2.2 * step, -1.6, v_h, 0.0)))


@pytest.fixture(scope="module")
def road():
    from riskgame.sumo_scenarios.roads import road_for_scenario

    return road_for_scenario("merge")


@pytest.mark.parametrize("dx,v_h", [(5.0, 22.0), (-8.0, 25.0), (15.0, 18.0)])
def test_the_papers_range_plays_without_breakdown(road, dx, v_h):
    """+5 and -5 for both players over twenty replans of a contested merge: no theta is ever
    shrunk; where the carried bound is too high for the game being solved, the thetas are mapped
    onto the bound of the game that broke down (``rebounds``; it happens in these scenes at +5), so
    every plan reports the user's theta and plays the game's inside its bound; the two ends give
    different plans."""
    from riskgame.planner.merge_gap import MergeGapSettings

    ends, rebounds = {}, 0
    for th in (-5.0, 5.0):
        cfg = PlannerConfig(theta_ego=th, target_lane=0, merge_gap=MergeGapSettings(enabled=False))
        warm = None
        for k in range(1, 21):
            out = plan_step(_merge_state(k, dx, v_h), "ego", road, cfg, {"h0": HumanEstimate(None, th, "given")}, warm)
            s = out.plan.solver
            assert not s.fallback and s.breakdown_clamped == (), (th, k, s)
            rebounds += out.result.rebounds
            assert out.plan.theta_ego == pytest.approx(th) and out.plan.humans["h0"].theta == pytest.approx(th)
            # averse: inside the bound; seeking: at most the reach beyond it (it cannot break down)
            reach = 1.0 if th > 0 else seeking_reach(cfg.risk_scale) * (1 + 1e-12)
            assert 0 < abs(s.theta_game["ego"]) < reach * s.theta_bound["ego"]
            warm = out.warm
        ends[th] = np.array([(p.x, p.y) for p in out.plan.trajectory])
    assert np.max(np.abs(ends[5.0] - ends[-5.0])) > 1e-3
    if dx == 5.0:
        assert rebounds > 0  # the rebound is exercised


def test_a_breakdown_is_mapped_onto_the_bound_of_the_game_that_broke_down():
    """solve_ileq's ``rebound``: a game played above its breakdown bound goes on at rho times the
    bound of the LQ game that broke down (no halving); without it the theta is halved; a rebound
    that grows a theta is refused."""
    from riskgame.solvers.ileq import IleqSettings, solve_ileq
    from riskgame.solvers.lq_game import LQGame

    from riskgame.models.road import RoadModel
    from riskgame.planner.game_builder import build_game

    road = RoadModel(lane_y=(-1.6, 1.6), lane_width=3.2, ramp_y=-4.8, ramp_end_x=250.0, speed_limit=30.0)
    state = WorldState("w", 0, 0.0, 0.1, (VehicleState("ego", "ego", 100.0, -1.6, 25.0, 0.0),
                                          VehicleState("h1", "human", 112.0, -1.6, 20.0, 0.0)))
    spec = build_game(state, "ego", road, {"h1": 0.0}, 0.0, horizon=20, dt=0.1, radius_m=80.0, max_humans=3,
                      target_lane=None, v_ref=25.0, accel_std=0.5, lat_accel_std=0.1)
    X, _ = spec.game.rollout(np.zeros((20, 4)))
    b = scene_bound(spec.game.lq_approximation(X, np.zeros(2)), RiskScale())
    game = replace(spec.game, theta=np.array([0.0, 4.0 * b[1]]))  # far beyond h1's bound
    seen: list[LQGame] = []

    def rebound(lq, player):
        seen.append((lq, player))
        return np.array([0.0, 0.7 * scene_bound(lq, RiskScale())[1]])

    res = solve_ileq(game, None, IleqSettings(), rebound)
    assert res.rebounds >= 1 and res.shrunk == () and 0 < res.theta[1] < 4.0 * b[1]
    assert all(player == 1 for _, player in seen)  # the player that broke down
    riccati_pass(res.lq_game, bound=False)  # holds at the thetas played
    plain = solve_ileq(game, None, IleqSettings())
    assert plain.shrunk == (1,) and plain.rebounds == 0
    with pytest.raises(ValueError, match="rebound"):
        solve_ileq(game, None, IleqSettings(), lambda lq, player: np.array([0.0, 8.0 * b[1]]))


def test_plan_codec_carries_game_thetas_and_bounds(road):
    out = plan_step(_merge_state(1), "ego", road, PlannerConfig(theta_ego=2.0, target_lane=0),
                    {"h0": HumanEstimate(None, -1.0, "given")})
    back = decode_plan(encode_plan(out.plan))
    assert back.solver.theta_game == pytest.approx(out.plan.solver.theta_game)
    assert back.solver.theta_bound == pytest.approx(out.plan.solver.theta_bound)
    from dataclasses import replace

    inf = replace(out.plan, solver=replace(out.plan.solver, theta_bound={"ego": math.inf}))
    assert decode_plan(encode_plan(inf)).solver.theta_bound == {"ego": math.inf}  # null on the wire
    assert b'"bound_rebounds"' not in encode_plan(inf) and decode_plan(encode_plan(inf)).solver.bound_rebounds == 0
    twice = replace(out.plan, solver=replace(out.plan.solver, bound_rebounds=2))
    assert decode_plan(encode_plan(twice)).solver.bound_rebounds == 2


def test_mixed_signs_play_inside_the_tighter_of_both_bounds():
    """The planner's bound with thetas of mixed signs, on 40 random 3-player games: never above
    the all-averse bound, and the game at every player's +-5 (rho * bound) along the played signs
    never breaks down, where at the all-averse bound it does in some."""
    from riskgame.planner.core import _bound

    s = RiskScale(iterations=8)
    d = np.array([1.0, -1.0, 0.6])
    old_breaks = 0
    for seed in range(40):
        game = random_game(np.random.default_rng(100 + seed), N=3, n=4, T=12, w_scale=0.5, theta_range=(0.0, 0.0))
        b, averse = _bound(game, s, d), scene_bound(game, s)
        assert np.all(b <= averse + 1e-12)
        riccati_pass(game.with_theta(game_theta(5.0 * d, b, s)), bound=False)  # holds
        try:
            riccati_pass(game.with_theta(game_theta(5.0 * d, averse, s)), bound=False)
        except BreakdownError:
            old_breaks += 1
        assert np.array_equal(_bound(game, s, np.abs(d)), averse)  # one sign: the all-averse bound
    assert old_breaks > 0


def _three_humans(step, joined=None):
    """The merge with the ego and up to three humans in lane 0; ``joined``: the step from which
    h2 is in the scene (None: from the start)."""
    cars = [VehicleState("ego", "ego", 450.0 + 2.0 * step, -4.8, 20.0, 0.0),
            VehicleState("h0", "human", 455.0 + 2.2 * step, -1.6, 22.0, 0.0),
            VehicleState("h1", "human", 425.0 + 2.1 * step, -1.6, 21.0, 0.0)]
    if joined is None or step >= joined:
        cars.append(VehicleState("h2", "human", 480.0 + 2.2 * step, -1.6, 22.0, 0.0))
    return WorldState("w", step, step * 0.1, 0.1, tuple(cars))


def test_the_bound_refresh_after_the_plan_changes_no_plan(road, monkeypatch):
    """The bound refresh that is due runs after the plan is out (``PlannerLoop.finish``): with it
    the state -> plan path computes a bound only for the first plan (and on a breakdown, for the
    game that broke down: ``_Rebound``); the plans are the same
    whether the refresh runs after a plan or at the start of the next (a new human joining
    midway: it plays on the carried humans' tightest bound for one plan, then on its own)."""
    from riskgame.planner import core
    from riskgame.planner.estimates import FixedTheta
    from riskgame.planner.loop import PlannerLoop

    cfg = PlannerConfig(theta_ego=5.0, target_lane=0, risk_scale=RiskScale(refresh_steps=4))
    states = [_three_humans(k, joined=6) for k in range(1, 15)]
    lazy, eager = (PlannerLoop("ego", road, cfg, FixedTheta(3.0)) for _ in range(2))
    calls = []
    real = core._bound
    monkeypatch.setattr(core, "_bound", lambda *a, **k: calls.append(1) or real(*a, **k))
    refreshed = 0
    for k, state in enumerate(states):
        a = lazy.step(state).plan
        carried = dict(eager.warm.bounds) if eager.warm is not None else {}
        before = len(calls)
        out = eager.step(state)
        b = out.plan
        # the eager loop's path: a bound for the first plan only, and where the solve broke down
        assert len(calls) - before == (k == 0) + out.result.rebounds, k
        refreshed += eager.warm.refresh is not None
        eager.finish()
        assert eager.warm.refresh is None
        assert a.solver.theta_game == pytest.approx(b.solver.theta_game, abs=0.0), k
        assert a.solver.theta_bound == pytest.approx(b.solver.theta_bound, abs=0.0), k
        np.testing.assert_array_equal([(p.x, p.y, p.speed) for p in a.trajectory],
                                      [(p.x, p.y, p.speed) for p in b.trajectory])
        if k == 5:  # h2 joined: the humans' tightest carried bound
            assert "h2" not in carried and b.solver.theta_bound["h2"] == min(carried["h0"], carried["h1"])
    assert refreshed >= 4  # the first plan, h2's joining and every refresh_steps plans
