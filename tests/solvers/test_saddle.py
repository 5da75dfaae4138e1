"""Best responses by certainty equivalence (solvers/saddle.py) against the Riccati equilibrium and
against IPOPT's best response (solvers/ibr.py), on seeded random games and on the planner's games.

Tolerance: gains and offsets within 1e-9 of the other route's, relative to max(1, |P|). Measured:
5e-15 against the Riccati equilibrium on the 24 random games, 1e-15 .. 2e-12 against IPOPT off
the equilibrium (IPOPT at tol 1e-12, 5-7 iterations from the perturbed gains), 1e-13 on the
planner's 16-state highway game.
"""

from __future__ import annotations

import numpy as np
import pytest

from riskgame.models.road import RoadModel
from riskgame.models.scene import VehicleState, WorldState
from riskgame.planner.core import PlannerConfig, plan_step
from riskgame.planner.estimates import FixedTheta
from riskgame.solvers import saddle
from riskgame.solvers.ibr import best_response as ipopt_best_response
from riskgame.solvers.ibr import exact_risk_player, exact_risk_sequential
from riskgame.solvers.lq_game import Strategy
from riskgame.solvers.random_games import random_game
from riskgame.solvers.riccati import solve_riccati

TOL = 1e-9


def rel(a, b) -> float:
    return float(np.max(np.abs(np.asarray(a) - np.asarray(b))) / max(1.0, float(np.max(np.abs(b)))))


def game_for(seed: int):
    """N = 2..4, n = 2..8, T = 3..15, theta in [-2, 2] (one player risk neutral in every fourth),
    singular W in every other game, known or uncertain x0."""
    rng = np.random.default_rng(500 + seed)
    N = 2 + seed % 3
    n, T = int(rng.integers(2, 9)), int(rng.integers(3, 16))
    m = tuple(int(k) for k in rng.integers(1, 3, size=N))
    game = random_game(rng, N=N, n=n, m=m, T=T, theta_range=(-2.0, 2.0), singular_W=bool(seed % 2),
                       x0_cov_scale=0.1 * (seed % 3 != 0))
    if seed % 4 == 0:
        theta = game.theta.copy()
        theta[0] = 0.0
        game = game.with_theta(theta)
    return game


@pytest.mark.parametrize("seed", range(24))
def test_best_responses_to_the_riccati_equilibrium_are_its_strategies(seed):
    game = game_for(seed)
    ric = solve_riccati(game)
    for br in saddle.best_responses(game, ric.strategy):
        P_i, a_i = ric.strategy.player(game, br.player)
        assert rel(br.P, P_i) < TOL and rel(br.alpha, a_i) < TOL, (seed, br.player)
        assert br.rcond > saddle.SINGULAR_RCOND


def test_the_player_own_gains_are_not_an_input():
    """Replacing player i's gains by garbage changes nothing of its best response."""
    game = game_for(5)
    ric = solve_riccati(game)
    rng = np.random.default_rng(0)
    P = ric.strategy.P.copy()
    a = ric.strategy.alpha.copy()
    P[:, game.sl(1)] = rng.standard_normal(P[:, game.sl(1)].shape)
    a[:, game.sl(1)] = 7.0
    br = saddle.best_response(game, Strategy(P, a), 1)
    ref = saddle.best_response(game, ric.strategy, 1)
    np.testing.assert_array_equal(br.P, ref.P)
    np.testing.assert_array_equal(br.alpha, ref.alpha)


@pytest.mark.parametrize("seed", [1, 2, 6])
def test_off_equilibrium_the_best_response_matches_ipopt_and_lowers_the_risk(seed):
    """Against a profile that is not an equilibrium (the Riccati gains perturbed by 10 %), the
    best response is IPOPT's (an independent optimiser of the exact risk over player i's gains,
    x0_cov > 0 so that every gain is identified) and no worse than the player's own gains."""
    game = game_for(seed).with_(x0_cov=0.05 * np.eye(game_for(seed).n))
    ric = solve_riccati(game)
    rng = np.random.default_rng(seed)
    off = Strategy(ric.strategy.P * (1 + 0.1 * rng.standard_normal(ric.strategy.P.shape)),
                   ric.strategy.alpha + 0.1 * rng.standard_normal(ric.strategy.alpha.shape))
    J_off = exact_risk_sequential(game, off)
    for i in range(game.N):
        br = saddle.best_response(game, off, i)
        ip = ipopt_best_response(game, off, i)
        assert ip.success
        assert rel(br.P, ip.P) < TOL and rel(br.alpha, ip.alpha) < TOL, (seed, i)
        J_br = exact_risk_sequential(game, br.apply(game, off))[i]
        assert J_br <= J_off[i] + 1e-12 * (1 + abs(J_off[i]))
        assert J_br <= ip.risk + 1e-10 * (1 + abs(ip.risk))  # IPOPT finds nothing better


ROAD = RoadModel(lane_y=(-4.8, -1.6, 1.6, 4.8), lane_width=3.2, ramp_y=None, ramp_end_x=None, speed_limit=25.0)


def highway_game():
    """The planner's game of a highway scene: the ego and 3 humans, 16 states, T = 30."""
    veh = (VehicleState("ego", "ego", 400.0, -4.8, 24.0, 0.0),
           VehicleState("h0", "human", 386.0, -4.8, 25.0, 0.0),
           VehicleState("h1", "human", 401.0, -1.6, 27.0, 0.0),
           VehicleState("h2", "human", 414.0, 1.6, 22.0, 0.0))
    state = WorldState("default", 1, 0.1, 0.1, veh)
    out = plan_step(state, "ego", ROAD, PlannerConfig(theta_ego=0.5), FixedTheta(0.5)(None, ["h0", "h1", "h2"]), None)
    return out.result.lq_game


def test_the_planner_highway_game_of_16_states():
    game = highway_game()
    assert (game.N, game.n, game.T) == (4, 16, 30)
    ric = solve_riccati(game)
    J = exact_risk_sequential(game, ric.strategy)
    for br in saddle.best_responses(game, ric.strategy):
        P_i, a_i = ric.strategy.player(game, br.player)
        assert np.abs(br.P - P_i).max() <= 1e-9 and np.abs(br.alpha - a_i).max() <= 1e-8
        deviated = br.apply(game, ric.strategy)
        gap = J[br.player] - exact_risk_sequential(game, deviated)[br.player]
        assert abs(gap) <= 1e-12 * (1 + abs(J[br.player]))
        assert exact_risk_player(game, deviated, br.player) == exact_risk_sequential(game, deviated)[br.player]


def test_a_singular_stress_is_reported():
    """A player whose control does nothing and costs nothing has no unique best response."""
    game = game_for(3)
    R = game.R.copy()
    B = game.B.copy()
    s = game.sl(0)
    B[:, :, s] = 0.0
    R[0][:, s, s] = 1e-300 * np.eye(game.m[0])
    bad = game.with_(B=B, R=R, check=False)
    with pytest.raises(saddle.SingularStressError, match="player 0"):
        saddle.best_response(bad, solve_riccati(game).strategy, 0)


def test_the_inertia_tells_a_best_response_from_a_mere_stationary_point():
    """Each H_t of a well-posed best response has (T - t) r negative eigenvalues for theta >= 0
    and none for theta < 0 (the count from LAPACK's factors against numpy's eigenvalues); a
    player with a negative control cost (its 'best response' is a maximum) fails the count."""
    for seed in (0, 1, 2, 5):
        game = game_for(seed)
        ric = solve_riccati(game)
        for br in saddle.best_responses(game, ric.strategy):
            assert br.saddle, (seed, br.player)
    H = np.diag([3.0, -1.0, 2.0, -5.0, 0.5])
    H[0, 1] = H[1, 0] = 4.0  # forces a 2 x 2 pivot
    _, _, neg = saddle._solve_symmetric(H, np.ones((5, 1)))
    assert neg == int(np.sum(np.linalg.eigvalsh(H) < 0))
    game = game_for(2)
    R = game.R.copy()
    s = game.sl(0)
    R[0][:, s, s] *= -50.0
    bad = game.with_(R=R, check=False)
    assert not saddle.best_response(bad, solve_riccati(game).strategy, 0).saddle
