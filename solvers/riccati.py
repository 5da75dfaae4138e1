"""Feedback Nash equilibrium of the LEQ game by the coupled risk-adjusted Riccati recursion.

Wang, Mehr, Gaidon, Schwager (IROS 2020), Lemma 4.1; at theta = 0 it is the risk-neutral
feedback Nash recursion of Basar & Olsder (1999), Cor. 6.1. The recursion and the one-step risk
identity are written out in ``docs/contracts/lq_game.md``; the compiled loop lives in
``_kernels.py``.

Public functions take an ``LQGame`` and return frozen results:

* ``solve_riccati(game) -> LQSolution`` (raises ``BreakdownError``, ``NonUniqueEquilibriumError``)
* ``exact_risk(game, strategy) -> [N]``: every player's exact criterion under any affine strategy
* ``mean_path(game, strategy) -> (X [T+1, n], U [T, M])``
"""

from __future__ import annotations

import time

import numpy as np

from . import _kernels as K
from .lq_game import BreakdownError, LQGame, LQSolution, NonUniqueEquilibriumError, Strategy, psd_factor

#: pivot threshold (relative to the largest entry) below which the coupled system is singular
SINGULAR_RTOL = 1e-12
#: from this joint state size on, the kernel uses BLAS for its O(n^3) products
BLAS_MIN_N = 24

def _factors(game: LQGame) -> tuple[np.ndarray, np.ndarray]:
    return game.noise_factor, game.x0_factor


def _raise_status(game: LQGame, status: int, player: int, step: int) -> None:
    if status == K.BREAKDOWN:
        raise BreakdownError(player, step, f"{game.names[player]}, theta={game.theta[player]:g}")
    if status == K.SINGULAR:
        raise NonUniqueEquilibriumError(step)


def solve_riccati(game: LQGame) -> LQSolution:
    """Feedback Nash strategies ``u^i_t = -P^i_t x_t - alpha^i_t`` and each player's risk cost.

    Returns an ``LQSolution`` (method ``"riccati"``) with the mean path (w = 0) and the exact risk
    criterion J^i of the equilibrium, whose value function is the recursion's own Z^i, zeta^i
    plus the accumulated constants (the log-det and linear-noise terms).
    """
    G, L0 = _factors(game)
    offsets = np.asarray(game.offsets, dtype=np.int64)
    t0 = time.perf_counter()
    P, alpha, J, status, player, step = K.riccati_kernel(
        game.A, game.B, G, game.Q, game.l, game.R, game.theta, offsets, game.x0, L0, SINGULAR_RTOL, game.n >= BLAS_MIN_N)
    elapsed = time.perf_counter() - t0
    _raise_status(game, status, player, step)
    X, U = K.rollout_kernel(game.A, game.B, P, alpha, game.x0)
    return LQSolution(Strategy(P, alpha), X, U, J, method="riccati", converged=True,
                      iterations=1, solve_time_s=elapsed)


def riccati_gains(game: LQGame) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The bare recursion for inner loops: (P [T,M,n], alpha [T,M], J [N]).
    Raises like ``solve_riccati``."""
    G, L0 = _factors(game)
    P, alpha, J, status, player, step = K.riccati_kernel(
        game.A, game.B, G, game.Q, game.l, game.R, game.theta,
        np.asarray(game.offsets, dtype=np.int64), game.x0, L0, SINGULAR_RTOL, game.n >= BLAS_MIN_N)
    _raise_status(game, status, player, step)
    return P, alpha, J


def exact_risk(game: LQGame, strategy: Strategy) -> np.ndarray:
    """Exact ``J^i = (1/theta_i) log E exp(theta_i Psi^i)`` under any affine strategies: [N].

    Policy evaluation (not optimisation): the closed-loop value function is propagated backward
    and each step takes the exact Gaussian risk of a quadratic (contracts/lq_game.md), including
    the constant and log-det terms and the initial-state covariance. Raises ``BreakdownError``
    when a player's criterion is infinite under these strategies.
    """
    _check_strategy(game, strategy)
    G, L0 = _factors(game)
    J, status, player, step = K.evaluate_kernel(
        game.A, game.B, G, game.Q, game.l, game.R, game.theta,
        strategy.P, strategy.alpha, game.x0, L0)
    _raise_status(game, status, player, step)
    return J


def mean_path(game: LQGame, strategy: Strategy) -> tuple[np.ndarray, np.ndarray]:
    """Mean state and control path (w = 0, x_0 = x0): X [T+1, n], U [T, M]."""
    _check_strategy(game, strategy)
    return K.rollout_kernel(game.A, game.B, strategy.P, strategy.alpha, game.x0)


def _check_strategy(game: LQGame, strategy: Strategy) -> None:
    if strategy.P.shape != (game.T, game.M, game.n):
        raise ValueError(f"strategy: P has shape {strategy.P.shape}, game needs {(game.T, game.M, game.n)}")


def warm_up() -> float:
    """Load (or compile, on first use after install) the compiled kernels; returns seconds taken.
    Call once at start-up so that the first real solve meets its time budget."""
    t0 = time.perf_counter()
    T, n = 2, 2
    game = LQGame(A=np.tile(np.eye(n), (T, 1, 1)), B=np.tile(np.eye(n), (T, 1, 1)),
                  W=np.tile(0.01 * np.eye(n), (T, 1, 1)), Q=np.tile(np.eye(n), (2, T + 1, 1, 1)),
                  l=np.zeros((2, T + 1, n)), R=np.broadcast_to(np.eye(n), (2, T, n, n)),
                  theta=np.array([0.1, -0.1]), x0=np.ones(n), x0_cov=0.01 * np.eye(n), m=(1, 1))
    sol = solve_riccati(game)
    exact_risk(game, sol.strategy)
    return time.perf_counter() - t0
