"""Best responses of the LEQ game by risk-sensitive certainty equivalence: a saddle point per step.

An independent route to player i's best response against the others' *fixed* affine feedback
strategies, for games of any size the planner builds (n = 16 states: 0.04-0.1 s per player).
It never runs a Riccati recursion (no minimisation step by step, no coupled gain system): each
gain comes from one linear solve of the stationarity conditions of a whole-horizon quadratic.

The problem of one player
-------------------------
With ``u^j = -P^j x - alpha^j`` fixed for every j != i, player i controls

    x_{tau+1} = Acl_tau x_tau + B^i_tau u_tau + beta_tau + G_tau v_tau,   v_tau ~ N(0, I),

``Acl = A - sum_{j!=i} B^j P^j``, ``beta = -sum_{j!=i} B^j alpha^j``, ``W = G G'``, with stage
cost ``1/2 x'Qo x + qo'x + 1/2 u'R^ii u`` (``Qo = Q^i + sum_{j!=i} P^j'R^{ij}P^j``,
``qo = l^i + sum_{j!=i} P^j'R^{ij}alpha^j``; constants do not matter) and terminal
``1/2 x'Q^i_T x + l^i_T'x``; it minimises ``J^i = (1/theta) log E exp(theta Psi^i)``.

Certainty equivalence (Whittle, "Risk-sensitive linear/quadratic/Gaussian control", Adv. Appl.
Prob. 13, 1981; Jacobson, IEEE TAC 18(2), 1973). For a quadratic value ``V``,
``(1/theta) log E exp(theta V(mu + G v)) = ext_v [V(mu + G v) - |v|^2 / (2 theta)] + const``
(the Gaussian integral of an exponentiated quadratic is exact by Laplace's method; the constant
``-(1/(2 theta)) log det(I - theta G'ZG)`` does not depend on ``mu``). So player i's optimal
feedback control at ``(t, x_t)`` is the ``u_t`` of the stationary point of the **stress**

    S_t(u, v; x_t) = sum_{tau=t}^{T-1} [1/2 x'Qo x + qo'x + 1/2 u'R^ii u - |v_tau|^2 / (2 theta)]
                     + 1/2 x_T'Q^i_T x_T + l^i_T'x_T                                           (1)

over the whole remaining sequences ``u_t..u_{T-1}`` and ``v_t..v_{T-1}`` (minimised in u, made
stationary in v: maximised for theta > 0, minimised for theta < 0). Why the open-loop stationary
point gives the *feedback* control: along the dynamic-programming path every later decision is
stationary, so by the envelope theorem the derivative of the optimal continuation equals the
partial derivative with the later sequences held fixed; the DP path therefore satisfies every
first-order condition of (1), and (1) being quadratic, its stationary point is unique when the
system below is nonsingular. The affine map ``x_t -> u_t`` read off that point is the best
response ``u_t = -P_t x_t - alpha_t`` for every ``x_t`` (every gain is identified, whatever the
initial-state distribution). Nothing here needs ``I - theta G'ZG`` positive definite for the
*open-loop* plan (which often fails in the planner's games: (1) is then not convex in u after
eliminating v, so a minimiser would not do); the breakdown condition of the feedback best
response is checked where it belongs, by the exact risk of the resulting profile
(:func:`riskgame.solvers.ibr.exact_risk_sequential`).

Scaled noise: ``v = sqrt(|theta|) n`` turns the penalty into ``-sgn(theta) |n|^2 / 2`` and the
noise input into ``c G n`` (``c = sqrt(|theta|)``), smooth through theta = 0 (there ``n = 0``).

The linear system
-----------------
Stack ``w_t = [u_t; n_t; u_{t+1}; n_{t+1}; ...]`` (``k = m_i + r`` per step). (1) is
``1/2 w_t'H_t w_t + w_t'(F_t x_t + f_t) + (terms without w)``, and its stationary point is
``w_t* = -H_t^{-1}(F_t x_t + f_t)``: ``P_t`` and ``alpha_t`` are the first ``m_i`` rows of
``H_t^{-1} F_t`` and ``H_t^{-1} f_t``. With ``E_tau = [B^i_tau, c G_tau]`` [n, k] and the
decision-free closed loop's cost Hessian and gradient at ``x = 0``,

    Lam_T = Q^i_T,  Lam_tau = Qo_tau + Acl_tau' Lam_{tau+1} Acl_tau,
    eta_T = l^i_T,  eta_tau = qo_tau + Acl_tau'(Lam_{tau+1} beta_tau + eta_{tau+1}),          (2)

the blocks follow from ``S_t = stage_t + S_{t+1}(x_{t+1})`` (chain rule only):

    H_t = [[D_t + E_t'Lam_{t+1}E_t, (F_{t+1}E_t)'], [F_{t+1}E_t, H_{t+1}]],  D_t = diag(R^ii_t, -sgn I)
    F_t = [E_t'Lam_{t+1}Acl_t; F_{t+1}Acl_t],
    f_t = [E_t'(Lam_{t+1}beta_t + eta_{t+1}); F_{t+1}beta_t + f_{t+1}].                      (3)

``H_{t+1}`` is the trailing block of ``H_t``, so ``H_0`` is built once and every ``H_t`` is a
trailing block of it; each step's gains are one dense symmetric-indefinite solve (LAPACK's
Bunch-Kaufman ``dsytrf``, size ``(T - t) k``).

Second-order check (inertia). The stationary point is a best response -- a minimum in the
player's controls and, for theta > 0, the noise's maximum -- only if (1) is convex in u and
concave in the noise where the dynamic programme says so: the backward block elimination of
``H_t`` has, at every step, the noise pivot ``-(I - theta G'ZG)`` (negative definite exactly
when that step does not break down) and the control pivot ``R^ii + B'Z~B`` (positive definite),
so by Sylvester's law ``H_t`` has exactly ``(T - t) r`` negative eigenvalues for theta >= 0 and
none for theta < 0. The count is read off LAPACK's factorisation (a necessary condition:
``SaddleBestResponse.saddle``); the breakdown of the best response itself is decided by its exact
risk.

(2) is the policy evaluation of a loop with *no* decision in it (player i's inputs and the noise
are the unknowns of (1)), not a Riccati step. Cost per player: ``sum_t ((T-t) k)^3 / 3`` flops,
n = 16, T = 30, m_i = 2, r = 8: 0.04-0.1 s with one BLAS thread on a loaded core.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from .lq_game import LQGame, Strategy

__all__ = ["SaddleBestResponse", "SingularStressError", "best_response", "best_responses"]

#: the stationarity system counts as singular when its reciprocal condition number is below this
SINGULAR_RCOND = 1e-13


class SingularStressError(ArithmeticError):
    """The stationarity system of a player's stress (1) is singular: no unique best response."""

    def __init__(self, player: int, step: int, rcond: float):
        self.player, self.step = int(player), int(step)
        super().__init__(f"player {player}: the stress of step {step} has no unique stationary point "
                         f"(reciprocal condition {rcond:.2g})")


@dataclass(frozen=True)
class SaddleBestResponse:
    """Player ``player``'s best response: ``P`` [T, m_i, n], ``alpha`` [T, m_i]; ``rcond``: the
    smallest reciprocal condition number (1-norm estimate) of the systems ``H_t`` solved;
    ``saddle``: every ``H_t`` has the inertia of a best response (module docstring)."""

    player: int
    P: np.ndarray
    alpha: np.ndarray
    rcond: float
    saddle: bool
    solve_time_s: float

    def apply(self, game: LQGame, strategy: Strategy) -> Strategy:
        """``strategy`` with this player's gains replaced by the best response."""
        return strategy.replace_player(game, self.player, self.P, self.alpha)


def _others_loop(game: LQGame, strategy: Strategy, i: int):
    """The closed loop of the others' fixed strategies and player i's cost in it (module text):
    Acl [T, n, n], beta [T, n], Qo [T, n, n], qo [T, n]."""
    s = game.sl(i)
    P = np.array(strategy.P, dtype=float)
    a = np.array(strategy.alpha, dtype=float)
    P[:, s, :] = 0.0
    a[:, s] = 0.0
    R = game.R[i]
    Acl = game.A - np.einsum("tij,tjk->tik", game.B, P)
    beta = -np.einsum("tij,tj->ti", game.B, a)
    RP = np.einsum("tij,tjk->tik", R, P)
    Qo = game.Q[i, :game.T] + np.einsum("tji,tjk->tik", P, RP)
    qo = game.l[i, :game.T] + np.einsum("tji,tj->ti", P, np.einsum("tij,tj->ti", R, a))
    return Acl, beta, Qo, qo


def _negative_pivots(fac: np.ndarray, ipiv: np.ndarray) -> int:
    """Negative eigenvalues of ``H`` from its Bunch-Kaufman factors ``H = U D U'`` (``dsytrf``,
    upper): by Sylvester's law of inertia those of ``D``, whose 2 x 2 blocks (``ipiv[k] =
    ipiv[k-1] < 0``, 1-based) each have one negative and one positive eigenvalue."""
    neg, k = 0, len(ipiv) - 1
    while k >= 0:
        if ipiv[k] < 0 and k > 0 and ipiv[k - 1] == ipiv[k]:
            neg += 1
            k -= 2
        else:
            neg += int(fac[k, k] < 0)
            k -= 1
    return neg


def _solve_symmetric(H: np.ndarray, rhs: np.ndarray) -> tuple[np.ndarray, float, int]:
    """``H^{-1} rhs`` for symmetric (indefinite) ``H`` by LAPACK's Bunch-Kaufman ``dsytrf`` /
    ``dsytrs``; ``dsycon``'s estimate of the reciprocal condition number (1-norm); the number of
    negative eigenvalues of ``H``."""
    from scipy.linalg import lapack

    fac, ipiv, info = lapack.dsytrf(H)
    if info != 0:
        return rhs * np.nan, 0.0, -1
    x, info = lapack.dsytrs(fac, ipiv, rhs)
    rc, info2 = lapack.dsycon(fac, ipiv, float(np.abs(H).sum(axis=0).max()))
    return x, (float(rc) if info == info2 == 0 else 0.0), _negative_pivots(fac, ipiv)


def best_response(game: LQGame, strategy: Strategy, i: int) -> SaddleBestResponse:
    """Player i's best response to the others' affine strategies in ``strategy`` (eqs. (1)-(3)).

    Parameters
    ----------
    game : LQGame
    strategy : Strategy
        ``P`` [T, M, n], ``alpha`` [T, M]; player i's own gains are not used.
    i : int

    Returns
    -------
    SaddleBestResponse
        ``P`` [T, m_i, n] (1/s2, 1/s), ``alpha`` [T, m_i] (m/s2).

    Raises
    ------
    SingularStressError
        If some ``H_t`` is singular (reciprocal condition below :data:`SINGULAR_RCOND`).
    """
    t_start = time.perf_counter()
    if strategy.P.shape != (game.T, game.M, game.n):
        raise ValueError(f"strategy: P has shape {strategy.P.shape}, expected {(game.T, game.M, game.n)}")
    T, n = game.T, game.n
    s = game.sl(i)
    mi = game.m[i]
    theta = float(game.theta[i])
    G = game.noise_factor  # [T, n, r]
    r = G.shape[2]
    k = mi + r
    c, sgn = np.sqrt(abs(theta)), (1.0 if theta < 0 else -1.0)
    Acl, beta, Qo, qo = _others_loop(game, strategy, i)
    E = np.concatenate([game.B[:, :, s], c * G], axis=2)  # [T, n, k]
    D = np.zeros((T, k, k))
    D[:, :mi, :mi] = game.R[i][:, s, s]
    D[:, mi:, mi:] = sgn * np.eye(r)

    K = T * k
    H0 = np.zeros((K, K))
    F = np.zeros((K, n))  # F_t is F[t k:], filled backward
    f = np.zeros(K)
    Lam, eta = np.array(game.Q[i, T]), np.array(game.l[i, T])  # at tau = t + 1
    P_i, a_i, rcond, saddle_ok = np.empty((T, mi, n)), np.empty((T, mi)), np.inf, True
    for t in range(T - 1, -1, -1):
        o, e = t * k, (t + 1) * k
        LE = Lam @ E[t]
        H0[o:e, o:e] = D[t] + E[t].T @ LE
        FE = F[e:] @ E[t]  # F_{t+1} E_t
        H0[e:, o:e] = FE
        H0[o:e, e:] = FE.T
        g_next = Lam @ beta[t] + eta
        f[e:] = F[e:] @ beta[t] + f[e:]
        f[o:e] = E[t].T @ g_next
        F[e:] = F[e:] @ Acl[t]
        F[o:e] = LE.T @ Acl[t]
        eta = qo[t] + Acl[t].T @ g_next
        Lam = Qo[t] + Acl[t].T @ Lam @ Acl[t]
        Lam = 0.5 * (Lam + Lam.T)
        # F and f now hold F_t, f_t in rows o: (rows before o are still zero)
        H = H0[o:, o:]
        sol, rc, neg = _solve_symmetric(H, np.column_stack([F[o:], f[o:]]))
        rcond = min(rcond, rc)
        if rc < SINGULAR_RCOND:
            raise SingularStressError(i, t, rc)
        if neg != (T - t) * r * (sgn < 0):
            saddle_ok = False
        P_i[t] = sol[:mi, :n]
        a_i[t] = sol[:mi, n]
    return SaddleBestResponse(i, P_i, a_i, rcond, saddle_ok, time.perf_counter() - t_start)


def best_responses(game: LQGame, strategy: Strategy) -> list[SaddleBestResponse]:
    """Every player's best response to the others' strategies in ``strategy`` (one Jacobi sweep)."""
    return [best_response(game, strategy, i) for i in range(game.N)]
