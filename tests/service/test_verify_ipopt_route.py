"""The live cross-check's CasADi/IPOPT route (service/verify_worker.py, route ``ipopt``) on seeded
small random games (solvers/random_games.py), as the planner hands them: ``x0_cov = 0``.

Each player's IPOPT best response to the others' Riccati strategies, started at zero gains (never
at its own Riccati gains), must agree with the Riccati gains to the check's tolerance (1e-6; the
route identifies the gains with an initial covariance far inside the x0 term's bound) and give a
relative Nash gap within 1e-8; a strategy that is not an equilibrium must be a disagreement of
the IPOPT route on its own. IPOPT really solves (about 0.1-0.5 s per best response at n <= 6,
T <= 10)."""

from __future__ import annotations

import numpy as np
import pytest

from riskgame.service.verify_worker import VerifySettings, cross_check
from riskgame.solvers.ibr import exact_risk_sequential
from riskgame.solvers.lq_game import Strategy
from riskgame.solvers.random_games import planner_structured_game, random_game
from riskgame.solvers.riccati import solve_riccati

#: the IPOPT route alone decides these tests' verdicts (the saddle route has its own tests)
IPOPT_ONLY = VerifySettings(ipopt_max_states=8)


def small_game(seed: int):
    """N = 2..3, n = 3..6, m_i = 1..2, T = 6..10, theta in [-0.5, 1] (a risk-neutral player in
    some), singular noise in odd seeds; x0_cov = 0 as in the planner's games."""
    rng = np.random.default_rng(500 + seed)
    N = 2 + seed % 2
    n, T = int(rng.integers(3, 7)), int(rng.integers(6, 11))
    m = tuple(int(k) for k in rng.integers(1, 3, size=N))
    game = random_game(rng, N=N, n=n, m=m, T=T, theta_range=(-0.5, 1.0), singular_W=bool(seed % 2),
                       x0_cov_scale=0.0)
    if seed % 3 == 0:
        theta = game.theta.copy()
        theta[-1] = 0.0
        game = game.with_theta(theta)
    return game


def ipopt_check(game, strategy=None):
    ric = solve_riccati(game)
    strategy = ric.strategy if strategy is None else strategy
    rep = cross_check(game, strategy, exact_risk_sequential(game, strategy), (), IPOPT_ONLY)
    return rep, rep.route("ipopt")


@pytest.mark.parametrize("seed", range(6))
def test_the_ipopt_route_agrees_with_riccati_on_small_random_games(seed):
    game = small_game(seed)
    assert not np.any(game.x0_cov)
    rep, ipopt = ipopt_check(game)
    assert ipopt.status == "ok", (ipopt.reason, ipopt)
    assert ipopt.max_abs_gain_diff <= 1e-6 and max(map(abs, ipopt.nash_gap_rel)) <= 1e-8
    assert len(ipopt.ipopt_iterations) == game.N and min(ipopt.ipopt_iterations) >= 3  # a real solve each
    assert rep.status == "ok", rep.reason


def test_the_ipopt_route_agrees_on_a_planner_structured_game():
    """Double integrators with velocity noise (rank 2 of 4 per agent), risk-seeking and averse."""
    game = planner_structured_game(np.random.default_rng(7), N=2, T=8, theta=[0.3, -0.2])
    rep, ipopt = ipopt_check(game)
    assert ipopt.status == "ok", ipopt.reason
    assert ipopt.max_abs_gain_diff <= 1e-6 and max(map(abs, ipopt.nash_gap_rel)) <= 1e-8


@pytest.mark.parametrize("seed", [0, 1])
def test_a_wrong_strategy_is_a_disagreement_of_the_ipopt_route(seed):
    """One player's gain moved by 1e-2 at one step: the IPOPT best response of that player finds
    its Riccati gain again (gain difference about 1e-2) and a positive Nash gap (second order in
    the move: 1e-3 gives only 4e-9 relative in seed 1)."""
    game = small_game(seed)
    ric = solve_riccati(game)
    P = ric.strategy.P.copy()
    P[game.T // 2, -1, 0] += 1e-2  # the last player's last control, on state 0
    rep, ipopt = ipopt_check(game, Strategy(P, ric.strategy.alpha))
    assert ipopt.status == "disagree" and "gain difference" in ipopt.reason, ipopt
    assert ipopt.max_abs_gain_diff > 1e-3 and ipopt.nash_gap_rel[-1] > 1e-8
    assert rep.status == "disagree" and "ipopt: gain difference" in rep.reason


def test_above_its_size_limit_the_ipopt_route_is_skipped_and_the_saddle_route_checks():
    game = small_game(2)
    ric = solve_riccati(game)
    settings = VerifySettings(ipopt_max_states=game.n - 1)
    rep = cross_check(game, ric.strategy, ric.risk_cost, (), settings)
    assert rep.status == "ok" and rep.route("saddle").status == "ok"
    ipopt = rep.route("ipopt")
    assert ipopt.status == "skipped" and ipopt.reason == f"too large: {game.n} states > {game.n - 1}"
