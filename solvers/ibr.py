"""Independent route to the feedback Nash equilibrium of the LEQ game: best responses by IPOPT.

This module never runs the coupled Nash (Riccati) recursion of ``contracts/lq_game.md``. It
evaluates each player's exact criterion ``J^i = (1/theta_i) log E exp(theta_i Psi^i)`` under
*fixed* affine strategies from its definition, and lets IPOPT (CasADi's bundled plugin) minimise
it over one player's gains at a time.

Exact risk of a fixed strategy profile
--------------------------------------
Under ``u_t = -P_t x_t - alpha_t`` the closed loop is ``x_{t+1} = F_t x_t + beta_t + G_t w_t``
with ``F_t = A_t - B_t P_t``, ``beta_t = -B_t alpha_t``, ``W_t = G_t G_t'`` and
``x_0 = x0 + L_0 xi_0``, ``x0_cov = L_0 L_0'``. Stacking the standard normal vector
``xi = [xi_0; w~_0; ...; w~_{T-1}]`` (reduced dimension ``D = rank x0_cov + sum_t rank W_t``),
every state is affine in ``xi`` and player i's cost is a quadratic form

    Psi^i = c + g' xi + 1/2 xi' H xi.                                               (1)

The Gaussian integral of an exponentiated quadratic form (Jacobson, "Optimal stochastic linear
systems with exponential performance criteria...", IEEE TAC 18(2), 1973; Whittle,
*Risk-sensitive Optimal Control*, Wiley 1990) gives, when ``I - theta H`` is positive definite,

    J = c + (theta/2) g' (I - theta H)^{-1} g - (1/(2 theta)) log det(I - theta H),  (2)

and ``J = c + 1/2 tr H`` at ``theta = 0`` (its limit). :func:`exact_risk_stacked` evaluates (2)
densely (an eigendecomposition of the ``D x D`` matrix ``H``; ``log1p`` keeps it continuous in
theta). If ``I - theta H`` is not positive definite, ``E exp(theta Psi)`` is infinite: neurotic
breakdown.

Sequential form, and what a breakdown *step* means here
-------------------------------------------------------
Integrating (2) one noise block at a time, last block first (the tower property; the noise is
independent over time), is a block LDL' factorisation of ``I - theta H`` in reverse block order.
With the fixed-strategy value ``V_t(x) = 1/2 x'Z_t x + z_t'x + c_t`` (``Z_T = Q_T``, ``z_T = l_T``,
``c_T = 0``) one step is the one-step identity of the contract,

    S_t   = I - theta G_t' Z_{t+1} G_t                          (the pivot of block w_t)
    Zt    = Z_{t+1} + theta Z_{t+1} G_t S_t^{-1} G_t' Z_{t+1}
    zt    = z_{t+1} + theta Z_{t+1} G_t S_t^{-1} G_t' z_{t+1}
    c^+   = c_{t+1} + (theta/2) z_{t+1}' G_t S_t^{-1} G_t' z_{t+1} - (1/(2 theta)) log det S_t
    Z_t   = Qbar_t + F_t' Zt F_t,   z_t = qbar_t + F_t'(zt + Zt beta_t),
    c_t   = cbar_t + 1/2 beta_t' Zt beta_t + zt' beta_t + c^+                            (3)

with ``Qbar_t = Q_t + P_t'R_t P_t``, ``qbar_t = l_t + P_t'R_t alpha_t``,
``cbar_t = 1/2 alpha_t'R_t alpha_t``, and a last integration over ``xi_0`` (``G = L_0``,
``F = 0``, ``beta = x0``). This is *policy evaluation* of the fixed closed loop (no minimisation),
not the Nash recursion. The pivots ``S_t`` are the Schur complements of ``I - theta H`` on the
trailing blocks, so ``I - theta H`` is positive definite iff every ``S_t`` is, and the breakdown
step reported by this module is **the largest t whose pivot ``S_t`` (noise ``W_t``) fails**:
the player has no finite risk from step t on. It tests the same matrix as the contract's
breakdown condition at step t: when the strategies from t+1 on are the Riccati solver's own,
its ``Z^i_{t+1}`` is exactly this fixed-strategy value. A failure in the ``x0_cov`` block only
(which the Riccati recursion never sees) is reported as step 0 with detail ``"x0_cov"``.

Best response by IPOPT (formulation chosen)
-------------------------------------------
Player i minimises ``J^i`` over its own gains ``k_t = (P^i_t, alpha^i_t)``, t < T, the others'
affine strategies held fixed. The NLP is *single shooting* over the gains only: the objective
is the composition of T steps of (3), ``v_t = f(v_{t+1}, k_t)`` with ``v = (vech Z, z, c)``,
closed by the x0 integration, each step a CasADi SX function (``S_t`` factored by an LDL'
whose pivots are written ``1 - theta e_k``, so ``log det S_t = sum log1p(-theta e_k)`` is
smooth through theta = 0, and a pivot ``<= 0`` gives NaN so that IPOPT's line search backs off:
iterates never leave the no-breakdown region). IPOPT (no bounds, exact Hessian, tol 1e-12)
does the optimisation; nothing solves a Riccati equation. IPOPT starts from the player's current
gains, or zero gains, or, if both break down, from a continuation in theta (best responses at
growing ``theta' in [0, theta_i]`` while the previous answer stays finite).

Why not the alternatives: a dense symbolic (2) has ``D`` up to ~370 (``T = 30, n = 12``) and
needs a symbolic 370 x 370 log-determinant; letting CasADi differentiate the composition twice
costs ``T m_i (n+1)`` (~1200) directional sweeps per Hessian (4 s per Hessian already at
``n = 8, T = 20``); and a lifted (multiple-shooting) NLP with the values as variables has a
cheap block Hessian but wandered off the feasible manifold on random starts (IPOPT's filter
accepted infeasible steps into breakdown). So the exact Hessian of the single-shooting NLP is
assembled (and passed to IPOPT as ``hess_lag``) by the second-order adjoint of the composition
from CasADi-AD first and second derivatives of *one step* (:func:`_br_problem`): the cost of
T step Hessians in ``n(n+1)/2 + n + 1 + m_i(n+1)`` variables plus ``O(T^2)`` small products.
It is checked against CasADi's own AD Hessian in the tests. The NLP depends on the game only
through its parameter vector, so it is built once per shape ``(n, m_i, T)`` and process.
Measured (2 loaded cores): n = 4, T = 10: build 0.2 s, a cold best response ~0.1 s;
n = 8, T = 20: build 1.6 s, ~1.6 s cold; n = 12, m_i = 3, T = 30: build ~20 s (1.5 GB), Hessian
1.5 s, ~40 s cold; warm starts (IBR sweeps, or at an equilibrium) need 0-5 IPOPT iterations.
IBR with N = 3, n = 12, m_i = 2, T = 20: 85 s from zero gains (14 sweeps), 7 s for the one
sweep from an equilibrium; 50 games N = 2, n = 4, m_i = 2, T = 10: 45-65 s from zero gains,
3-5 s from their equilibria.

Identification: a gain is only determined where the state has mass. Supply a game with
``x0_cov`` positive definite when gains are compared. With ``x0_cov = 0`` only the control
``-P^i_0 x0 - alpha^i_0`` is identified at t = 0, so the best response holds ``P^i_0`` at its
starting value (a bound, IPOPT's fixed variable) and optimises ``alpha^i_0``: with
``init=riccati.strategy`` the Riccati ``P_0`` is kept, from zero gains ``P_0 = 0`` is returned.
If ``x0_cov`` is singular but nonzero, or ``W_t`` is singular, gains along directions the state
never visits are not identified either: IPOPT then returns one of many equally good gains (it
may drift far along them, costing accuracy); risk costs and Nash gaps stay right, but the gains
need not match another solver's and gain-based convergence of :func:`iterated_best_response`
may fail (observed with singular ``W`` and ``x0_cov = 0``). The feedback Nash gains themselves
do not depend on ``x0_cov``.

The open-loop Nash solution (:func:`open_loop_nash`) is the negative control: each player
best-responds to the others' fixed control *sequences*; under ``P = 0`` the matrix ``H`` of (1)
does not depend on the controls, so every ``J^i`` is quadratic in the stacked controls and the
equilibrium is one linear system (numpy).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from functools import lru_cache

import casadi as ca
import numpy as np

from .lq_game import BreakdownError, LQGame, LQSolution, Strategy

__all__ = [
    "BestResponse",
    "BestResponseSolver",
    "best_response",
    "exact_risk_player",
    "exact_risk_sequential",
    "exact_risk_stacked",
    "initial_cost_to_go",
    "iterated_best_response",
    "mean_path",
    "nash_gap",
    "open_loop_nash",
]

_PD_EPS = 1e-12  # I - theta H (or a pivot S_t) counts as positive definite above this eigenvalue


# ---------------------------------------------------------------------------------------------
# numpy: closed loop, mean path, exact risk
# ---------------------------------------------------------------------------------------------
def _psd_factor(S: np.ndarray, reduced: bool = True) -> np.ndarray:
    """A factor ``G`` with ``S = G G'`` for symmetric PSD ``S`` [n, n].

    ``reduced``: drop the null directions (G is [n, rank]); otherwise G is [n, n].
    """
    lam, V = np.linalg.eigh(0.5 * (S + S.T))
    tol = S.shape[0] * np.finfo(float).eps * max(1.0, float(np.abs(lam).max(initial=0.0)))
    lam = np.where(lam > tol, lam, 0.0)
    G = V * np.sqrt(lam)
    return G[:, lam > 0] if reduced else G


def mean_path(game: LQGame, strategy: Strategy) -> tuple[np.ndarray, np.ndarray]:
    """Mean state and control path under ``u = -P x - alpha`` (``w = 0``, ``x_0 = x0``).

    Returns
    -------
    x_mean : [T+1, n]
    u_mean : [T, M]
    """
    T, n = game.T, game.n
    x = np.empty((T + 1, n))
    u = np.empty((T, game.M))
    x[0] = game.x0
    for t in range(T):
        u[t] = -strategy.P[t] @ x[t] - strategy.alpha[t]
        x[t + 1] = game.A[t] @ x[t] + game.B[t] @ u[t]
    return x, u


def _stage_terms(game: LQGame, strategy: Strategy, i: int, t: int):
    """Player i's stage cost in the state under the profile: ``1/2 x'Qb x + qb'x + cb`` (t < T)."""
    P, a, R = strategy.P[t], strategy.alpha[t], game.R[i, t]
    return (game.Q[i, t] + P.T @ R @ P, game.l[i, t] + P.T @ R @ a, 0.5 * a @ R @ a)


def _check_strategy(game: LQGame, strategy: Strategy) -> None:
    if strategy.P.shape != (game.T, game.M, game.n):
        raise ValueError(f"strategy: P has shape {strategy.P.shape}, expected "
                         f"{(game.T, game.M, game.n)}")


def _stacked_blocks(game: LQGame):
    """Noise factors ``[L_0, G_0, ..., G_{T-1}]`` (reduced) and block offsets into ``xi``."""
    factors = [_psd_factor(game.x0_cov)] + [_psd_factor(game.W[t]) for t in range(game.T)]
    starts = np.concatenate([[0], np.cumsum([f.shape[1] for f in factors])]).astype(int)
    return factors, starts


def _closed_loop_affine(game: LQGame, strategy: Strategy):
    """States as affine functions of the stacked standard normal ``xi`` [D].

    Returns ``Phi`` [T+1, n, D] and ``m`` [T+1, n] with ``x_t = m_t + Phi_t xi``, and the block
    offsets ``starts`` [T+2] (block 0 is ``xi_0``, block t+1 is ``w_t``).
    """
    T, n = game.T, game.n
    factors, starts = _stacked_blocks(game)
    D = int(starts[-1])
    Phi = np.zeros((T + 1, n, D))
    m, _ = mean_path(game, strategy)
    Phi[0, :, starts[0]:starts[1]] = factors[0]
    for t in range(T):
        F = game.A[t] - game.B[t] @ strategy.P[t]
        Phi[t + 1] = F @ Phi[t]
        Phi[t + 1, :, starts[t + 1]:starts[t + 2]] += factors[t + 1]
    return Phi, m, starts


def _quadratic_form(game: LQGame, strategy: Strategy, i: int, Phi, m):
    """Player i's ``Psi^i = c + g'xi + 1/2 xi'H xi`` (eq. (1)): returns c, g [D], H [D, D]."""
    T = game.T
    c, g, H = 0.0, np.zeros(Phi.shape[2]), np.zeros((Phi.shape[2],) * 2)
    for t in range(T + 1):
        if t < T:
            Qb, qb, cb = _stage_terms(game, strategy, i, t)
        else:
            Qb, qb, cb = game.Q[i, T], game.l[i, T], 0.0
        c += 0.5 * m[t] @ Qb @ m[t] + qb @ m[t] + cb
        g += Phi[t].T @ (Qb @ m[t] + qb)
        H += Phi[t].T @ Qb @ Phi[t]
    return c, g, 0.5 * (H + H.T)


def _gaussian_risk(theta: float, c: float, g: np.ndarray, H: np.ndarray):
    """Eq. (2) via ``H = V diag(lam) V'``; returns ``(J, min eigenvalue of I - theta H)``."""
    if H.shape[0] == 0:
        return c, 1.0
    lam, V = np.linalg.eigh(H)
    if theta == 0.0:
        return c + 0.5 * lam.sum(), 1.0
    s = 1.0 - theta * lam
    if s.min() <= _PD_EPS:
        return np.inf, float(s.min())
    h = V.T @ g
    quad = 0.5 * theta * np.sum(h * h / s)
    logdet = -np.sum(np.log1p(-theta * lam)) / (2.0 * theta)
    return c + quad + logdet, float(s.min())


def _attribute_breakdown(theta: float, H: np.ndarray, starts: np.ndarray) -> tuple[int, str]:
    """Largest block b whose trailing principal submatrix of ``I - theta H`` is not PD.

    Trailing submatrices are nested, so PD-ness is monotone in b: bisection. Block b >= 1 is the
    noise ``w_{b-1}`` (step ``b - 1``); block 0 is ``x0_cov`` (reported as step 0).
    """
    def pd_from(b):
        s0 = starts[b]
        if s0 == H.shape[0]:
            return True
        sub = H[s0:, s0:]
        return np.min(1.0 - theta * np.linalg.eigvalsh(sub)) > _PD_EPS

    lo, hi = 0, len(starts) - 1  # pd_from(hi) is True (empty); pd_from(lo) is False
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if pd_from(mid):
            hi = mid
        else:
            lo = mid
    return (lo - 1, "") if lo >= 1 else (0, "x0_cov")


def exact_risk_stacked(game: LQGame, strategy: Strategy) -> np.ndarray:
    """Exact entropic risk ``J^i`` of every player under affine strategies, from eq. (2).

    The closed-loop path is written as an affine function of the stacked standard normal vector
    ``xi = [x0 noise; w_0; ...; w_{T-1}]`` (reduced by the ranks of ``x0_cov`` and ``W_t``), each
    ``Psi^i`` as the quadratic form (1), and the Gaussian integral (2) is evaluated densely.

    Parameters
    ----------
    game : LQGame
    strategy : Strategy
        ``P`` [T, M, n], ``alpha`` [T, M].

    Returns
    -------
    J : [N]

    Raises
    ------
    BreakdownError
        If ``I - theta_i H^i`` is not positive definite; ``step`` is the largest t whose noise
        block ``w_t`` makes the trailing block fail (see the module docstring).
    """
    _check_strategy(game, strategy)
    Phi, m, starts = _closed_loop_affine(game, strategy)
    J = np.empty(game.N)
    for i in range(game.N):
        theta = float(game.theta[i])
        c, g, H = _quadratic_form(game, strategy, i, Phi, m)
        J[i], smin = _gaussian_risk(theta, c, g, H)
        if not np.isfinite(J[i]):
            step, detail = _attribute_breakdown(theta, H, starts)
            raise BreakdownError(i, step, detail or f"min eig of I - theta H = {smin:.3g}")
    return J


def _one_step_risk(theta, Z, z, c, G):
    """``(1/theta) log E exp(theta (1/2 y'Zy + z'y + c))`` pieces for ``y = mu + G v``.

    Returns ``Zt, zt, c_plus, min eig S`` (S = I - theta G'ZG); the risk is
    ``1/2 mu'Zt mu + zt'mu + c_plus``.
    """
    if G.shape[1] == 0:
        return Z, z, c, 1.0
    M = G.T @ Z @ G
    if theta == 0.0:
        return Z, z, c + 0.5 * np.trace(M), 1.0
    M = 0.5 * (M + M.T)
    mu = np.linalg.eigvalsh(M)
    smin = float(np.min(1.0 - theta * mu))
    if smin <= _PD_EPS:
        return None, None, None, smin
    ZG = Z @ G
    Y = np.linalg.solve(np.eye(G.shape[1]) - theta * M, np.column_stack([ZG.T, G.T @ z]))
    Zt = Z + theta * ZG @ Y[:, :-1]
    zt = z + theta * ZG @ Y[:, -1]
    # log det S = sum log1p(-theta mu): no cancellation for small theta
    c_plus = c + 0.5 * theta * (G.T @ z) @ Y[:, -1] - np.sum(np.log1p(-theta * mu)) / (2 * theta)
    return 0.5 * (Zt + Zt.T), zt, c_plus, smin


def _policy_values(game: LQGame, strategy: Strategy, i: int, theta: float | None = None):
    """Fixed-strategy value coefficients of player i by the sequential integration (3).

    Returns ``Z`` [T+1, n, n], ``z`` [T+1, n], ``c`` [T+1] and ``J`` (after the x0 integration);
    ``theta`` overrides ``game.theta[i]``. Raises BreakdownError at the largest failing step.
    """
    T, n = game.T, game.n
    theta = float(game.theta[i]) if theta is None else float(theta)
    Z = np.empty((T + 1, n, n))
    z = np.empty((T + 1, n))
    c = np.empty(T + 1)
    Z[T], z[T], c[T] = game.Q[i, T], game.l[i, T], 0.0
    for t in range(T - 1, -1, -1):
        Zt, zt, cp, smin = _one_step_risk(theta, Z[t + 1], z[t + 1], c[t + 1],
                                          _psd_factor(game.W[t]))
        if Zt is None:
            raise BreakdownError(i, t, f"min eig of I - theta G'ZG = {smin:.3g}")
        F = game.A[t] - game.B[t] @ strategy.P[t]
        beta = -game.B[t] @ strategy.alpha[t]
        Qb, qb, cb = _stage_terms(game, strategy, i, t)
        Zn = Qb + F.T @ Zt @ F
        Z[t] = 0.5 * (Zn + Zn.T)
        z[t] = qb + F.T @ (zt + Zt @ beta)
        c[t] = cb + 0.5 * beta @ Zt @ beta + zt @ beta + cp
    Zt, zt, cp, smin = _one_step_risk(theta, Z[0], z[0], c[0], _psd_factor(game.x0_cov))
    if Zt is None:
        raise BreakdownError(i, 0, f"x0_cov; min eig = {smin:.3g}")
    x0 = game.x0
    return Z, z, c, float(0.5 * x0 @ Zt @ x0 + zt @ x0 + cp)


def exact_risk_sequential(game: LQGame, strategy: Strategy) -> np.ndarray:
    """Exact risk ``J^i`` [N] by the per-step Gaussian integration (3) of the fixed closed loop.

    Same value as :func:`exact_risk_stacked` (eq. (2) factored in reverse block order), in
    ``O(T n^3)`` instead of ``O((n T)^3)``. Raises BreakdownError like it.
    """
    _check_strategy(game, strategy)
    return np.array([_policy_values(game, strategy, i)[3] for i in range(game.N)])


def exact_risk_player(game: LQGame, strategy: Strategy, i: int) -> float:
    """Player i's exact risk ``J^i`` alone, as :func:`exact_risk_sequential` computes it (a
    Nash gap needs only the deviating player's risk)."""
    _check_strategy(game, strategy)
    return _policy_values(game, strategy, i)[3]


def initial_cost_to_go(game: LQGame, strategy: Strategy) -> np.ndarray:
    """Every player's quadratic cost-to-go ``Z^i_0`` [N, n, n] under fixed affine strategies.

    ``V^i_0(x) = 1/2 x'Z^i_0 x + ...`` is the fixed-strategy value of eq. (3) at step 0 (all
    noise ``w_0 .. w_{T-1}`` integrated), the matrix the last integration over ``xi_0`` sees:
    that term is finite iff ``I - theta_i L_0' Z^i_0 L_0`` is positive definite
    (``x0_cov = L_0 L_0'``), e.g. for ``x0_cov = s I`` iff ``theta_i s lam_max(Z^i_0) < 1``.
    Raises BreakdownError like :func:`exact_risk_sequential` for a failure at a step t < T.
    """
    _check_strategy(game, strategy)
    return np.stack([_policy_values(game.with_(x0_cov=np.zeros((game.n, game.n))), strategy, i)[0][0]
                     for i in range(game.N)])


# ---------------------------------------------------------------------------------------------
# CasADi: one step of (3) as an SX function, its derivatives, the best-response NLP
# ---------------------------------------------------------------------------------------------
def _nv(n: int) -> int:
    """Size of a packed value ``v = [vech_lower(Z); z; c]``."""
    return n * (n + 1) // 2 + n + 1


def _np_params(n: int, m: int) -> int:
    """Size of one step's parameters (see :func:`_step_function`)."""
    return n * n + n + n * m + n * n + n * n + n + 1 + m * m


def _pack_value(Z, z, c) -> np.ndarray:
    r, k = np.tril_indices(Z.shape[0])
    return np.concatenate([Z[r, k], z, [c]])


def _vecF(a) -> np.ndarray:
    return np.asarray(a, dtype=float).ravel(order="F")


def _log1p_ratio(s):
    """``-log1p(-s)/s``, smooth through ``s = 0`` (value 1): the log-det term of a pivot
    ``d = 1 - theta e`` is ``-(1/(2 theta)) log d = (e/2) * _log1p_ratio(theta e)``."""
    series = 1 + s / 2 + s ** 2 / 3 + s ** 3 / 4
    safe = ca.if_else(ca.fabs(s) < 1e-6, 1e-6, s)
    return ca.if_else(ca.fabs(s) < 1e-6, series, -ca.log1p(-safe) / safe)


@lru_cache(maxsize=None)
def _step_function(n: int, m: int) -> ca.Function:
    """One step of eq. (3): ``v_t = f(v_{t+1}, k_t, p_t, theta)`` in CasADi SX.

    ``v = [vech_lower(Z); z; c]`` [n(n+1)/2 + n + 1]; ``k = [vec_F(P^i_t) (m x n); alpha^i_t]``;
    ``p = [vec_F(Acl); beta_o; vec_F(B^i); vec_F(G); vec_F(Q_o); q_o; c_o; vec_F(R^ii)]`` with
    ``Acl = A - sum_{j!=i} B^j P^j``, ``beta_o = -sum_{j!=i} B^j alpha^j``, ``G`` [n, n] a
    (zero-padded) factor of ``W_t``, and ``Q_o = Q^i + sum_{j!=i} P^j'R^{ij}P^j``, ``q_o``, ``c_o``
    the matching linear and constant terms. ``vec_F`` is column-major (CasADi's reshape).

    ``S = I - theta G'ZG`` is factored as ``(I + theta l) D (I + theta l)'`` with pivots
    ``d_k = 1 - theta e_k``, so every quantity (and ``-(1/(2 theta)) log det S =
    sum_k e_k/2 * (-log1p(-theta e_k)/(theta e_k))``) is smooth in theta through 0. A pivot
    ``<= 0`` (breakdown) gives NaN, which makes IPOPT cut its step back.
    """
    v = ca.SX.sym("v", _nv(n))
    k = ca.SX.sym("k", m * (n + 1))
    p = ca.SX.sym("p", _np_params(n, m))
    th = ca.SX.sym("theta")
    rows, cols = np.tril_indices(n)
    nz = len(rows)
    Zn = ca.SX(n, n)
    for e, (r, q) in enumerate(zip(rows, cols)):
        Zn[r, q] = v[e]
        Zn[q, r] = v[e]
    zn, cn = v[nz:nz + n], v[nz + n]
    P = ca.reshape(k[:m * n], m, n)
    a = k[m * n:]
    sizes = [(n, n), (n, 1), (n, m), (n, n), (n, n), (n, 1), (1, 1), (m, m)]
    parts, off = [], 0
    for r, q in sizes:
        parts.append(ca.reshape(p[off:off + r * q], r, q))
        off += r * q
    Acl, beta_o, Bi, G, Qo, qo, co, Rii = parts

    ZG = ca.mtimes(Zn, G)
    Mmat = ca.mtimes(G.T, ZG)
    rhs = ca.horzcat(ZG.T, ca.mtimes(G.T, zn))
    ell = [[None] * n for _ in range(n)]
    d = [None] * n
    logdet_term = 0
    for kk in range(n):
        e_k = Mmat[kk, kk]
        for j in range(kk):
            e_k = e_k + th * ell[kk][j] ** 2 * d[j]
        d[kk] = 1 - th * e_k
        logdet_term = logdet_term + 0.5 * e_k * _log1p_ratio(th * e_k)
        for r in range(kk + 1, n):
            acc = -Mmat[r, kk]
            for j in range(kk):
                acc = acc - th * ell[r][j] * ell[kk][j] * d[j]
            ell[r][kk] = acc / d[kk]
    y = [rhs[r, :] for r in range(n)]  # S Y = rhs by the LDL' factors
    for r in range(n):
        for j in range(r):
            y[r] = y[r] - th * ell[r][j] * y[j]
    y = [y[r] / d[r] for r in range(n)]
    for r in range(n - 1, -1, -1):
        for j in range(r + 1, n):
            y[r] = y[r] - th * ell[j][r] * y[j]
    Y = ca.vertcat(*y)
    Zt = Zn + th * ca.mtimes(ZG, Y[:, :n])
    zt = zn + th * ca.mtimes(ZG, Y[:, n])
    c_plus = cn + 0.5 * th * ca.dot(rhs[:, n], Y[:, n]) + logdet_term

    F = Acl - ca.mtimes(Bi, P)
    beta = beta_o - ca.mtimes(Bi, a)
    Znew = Qo + ca.mtimes(P.T, ca.mtimes(Rii, P)) + ca.mtimes(F.T, ca.mtimes(Zt, F))
    znew = qo + ca.mtimes(P.T, ca.mtimes(Rii, a)) + ca.mtimes(F.T, zt + ca.mtimes(Zt, beta))
    cnew = (co + 0.5 * ca.dot(a, ca.mtimes(Rii, a)) + 0.5 * ca.dot(beta, ca.mtimes(Zt, beta))
            + ca.dot(zt, beta) + c_plus)
    vech = ca.vertcat(*[0.5 * (Znew[r, q] + Znew[q, r]) for r, q in zip(rows, cols)])
    return ca.Function("leq_step", [v, k, p, th], [ca.vertcat(vech, znew, cnew)],
                       ["v_next", "k", "p", "theta"], ["v"])


@lru_cache(maxsize=None)
def _step_derivatives(n: int, m: int) -> tuple[ca.Function, ca.Function, ca.Function]:
    """CasADi-AD derivatives of :func:`_step_function` used by the exact Hessian.

    Returns
    -------
    jac : (v', k, p, theta) -> (v, A = dv/dv' [nv, nv], B = dv/dk [nv, nk])
    hes : (v', k, p, theta, lam) -> (Hvv, Hkv, Hkk), the Hessian of ``lam' f`` in (v', k)
    ini : (v0, p0, theta) -> (J, dJ/dv0, d2J/dv0^2) for the x0 integration ``J = f(v0, 0, p0)[c]``
    """
    f = _step_function(n, m)
    nv, nk, npar = _nv(n), m * (n + 1), _np_params(n, m)
    v, k = ca.SX.sym("v", nv), ca.SX.sym("k", nk)
    p, th, lam = ca.SX.sym("p", npar), ca.SX.sym("theta"), ca.SX.sym("lam", nv)
    out = f(v, k, p, th)
    jac = ca.Function("leq_step_jac", [v, k, p, th],
                      [out, ca.jacobian(out, v), ca.jacobian(out, k)])
    w = ca.vertcat(v, k)
    Hw, _ = ca.hessian(ca.dot(lam, out), w)
    hes = ca.Function("leq_step_hes", [v, k, p, th, lam],
                      [Hw[:nv, :nv], Hw[nv:, :nv], Hw[nv:, nv:]])
    J = f(v, ca.DM.zeros(nk), p, th)[-1]
    HJ, gJ = ca.hessian(J, v)
    ini = ca.Function("leq_x0_risk", [v, p, th], [J, gJ, HJ])
    return jac, hes, ini


def _unpack_params(pflat, n: int, m: int, T: int):
    """Split the NLP parameter vector: step parameters [np, T], x0 parameters, v_T, theta."""
    npar, nv = _np_params(n, m), _nv(n)
    Pm = ca.reshape(pflat[:npar * T], npar, T)
    p0 = pflat[npar * T:npar * (T + 1)]
    vT = pflat[npar * (T + 1):npar * (T + 1) + nv]
    return Pm, p0, vT, pflat[-1]


@lru_cache(maxsize=16)  # n = 12, m = 3, T = 30 holds ~1.5 GB: _br_problem.cache_clear()
def _br_problem(n: int, m: int, T: int, ipopt_items: tuple) -> dict:
    """The best-response NLP for any player with ``m`` controls in any game of this shape.

    Decision variables ``x = vec_F(K)``, ``K = [k_0 .. k_{T-1}]`` [m(n+1), T]; everything about
    the game, the player and the others' gains is in the parameter vector ``p`` (so one IPOPT
    instance serves every game of the shape). The objective is the exact risk, eq. (3) composed
    backward from ``v_T`` and closed by the x0 integration. Its exact Hessian is assembled from
    CasADi-AD derivatives of one step (second-order adjoint of the composition):

        lam_0 = dJ/dv_0,  lam_{t+1} = A_t' lam_t,  Phi_0 = d2J/dv_0^2,
        Phi_{t+1} = A_t' Phi_t A_t + Hvv_t,
        d2J/dk_r^2 = B_r' Phi_r B_r + Hkk_r,
        d2J/dk_r dk_s = (B_r' Phi_r A_r + Hkv_r) A_{r+1} ... A_{s-1} B_s     (r < s),

    where ``A_t = dv_t/dv_{t+1}``, ``B_t = dv_t/dk_t`` and ``H.._t`` is the Hessian of
    ``lam_t' f_t`` -- the cost of a few step Hessians instead of ``T m (n+1)`` sweeps.
    """
    f = _step_function(n, m)
    jac, hes, ini = _step_derivatives(n, m)
    nk, npar, nv = m * (n + 1), _np_params(n, m), _nv(n)
    x = ca.MX.sym("x", nk * T)
    pflat = ca.MX.sym("p", npar * (T + 1) + nv + 1)
    K = ca.reshape(x, nk, T)
    Pm, p0, vT, th = _unpack_params(pflat, n, m, T)

    v = vT
    for t in range(T - 1, -1, -1):
        v = f(v, K[:, t], Pm[:, t], th)
    J = ini(v, p0, th)[0]

    # exact Hessian by the second-order adjoint recursion
    vs, As, Bs = [None] * (T + 1), [None] * T, [None] * T
    vs[T] = vT
    for t in range(T - 1, -1, -1):
        vs[t], As[t], Bs[t] = jac(vs[t + 1], K[:, t], Pm[:, t], th)
    _, lam, Phi = ini(vs[0], p0, th)
    diag, Cs = [None] * T, [None] * T
    for t in range(T):
        Hvv, Hkv, Hkk = hes(vs[t + 1], K[:, t], Pm[:, t], th, lam)
        BPhi = ca.mtimes(Bs[t].T, Phi)
        diag[t] = ca.mtimes(BPhi, Bs[t]) + Hkk
        Cs[t] = ca.mtimes(BPhi, As[t]) + Hkv
        Phi = ca.mtimes(As[t].T, ca.mtimes(Phi, As[t])) + Hvv
        lam = ca.mtimes(As[t].T, lam)
    blocks = [[ca.MX(nk, nk) for _ in range(T)] for _ in range(T)]
    for r in range(T):
        blocks[r][r] = diag[r]
        R = Cs[r]
        for s_ in range(r + 1, T):
            blocks[r][s_] = ca.mtimes(R, Bs[s_])
            if s_ + 1 < T:
                R = ca.mtimes(R, As[s_])
    lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", 0, 1)
    H = ca.triu(ca.blockcat(blocks))
    hess_lag = ca.Function("nlp_hess_l", [x, pflat, lam_f, lam_g], [lam_f * H],
                           ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"])
    opts = {"ipopt." + key: val for key, val in ipopt_items}
    # NaN objective values are how the line search learns it stepped into breakdown: expected, not news
    opts.update({"print_time": False, "hess_lag": hess_lag, "show_eval_warnings": False})
    solver = ca.nlpsol(f"leq_br_n{n}_m{m}_T{T}", "ipopt", {"x": x, "p": pflat, "f": J}, opts)
    return {"solver": solver, "objective": ca.Function("J", [x, pflat], [J]),
            "hessian": ca.Function("H", [x, pflat], [H]),
            "J_expr": J, "x": x, "p": pflat}


@dataclass(frozen=True)
class BestResponse:
    """Player i's best response: gains ``P`` [T, m_i, n], ``alpha`` [T, m_i], its exact risk.

    ``risk`` is player i's exact risk (:func:`exact_risk_sequential`, numpy) of the profile with
    its gains replaced (``info["ipopt_objective"]`` is IPOPT's value of the same quantity);
    ``status`` is IPOPT's return status, ``iterations`` its iteration count.
    """

    player: int
    P: np.ndarray
    alpha: np.ndarray
    risk: float
    success: bool
    status: str
    iterations: int
    solve_time_s: float
    info: dict = field(default_factory=dict)

    def apply(self, game: LQGame, strategy: Strategy) -> Strategy:
        """``strategy`` with player ``player``'s gains replaced by this best response."""
        return strategy.replace_player(game, self.player, self.P, self.alpha)


_IPOPT_DEFAULTS = {
    "tol": 1e-12,
    "acceptable_tol": 1e-9,
    "acceptable_iter": 5,
    "max_iter": 500,
    "print_level": 0,
    "sb": "yes",
    "hessian_approximation": "exact",
}


class BestResponseSolver:
    """IPOPT best response of player ``i`` in ``game``, reusable for many strategy profiles.

    The NLP (module docstring; :func:`_br_problem`) depends only on ``(n, m_i, T)`` and is
    cached per process, so building a solver is cheap after the first of its shape.

    Parameters
    ----------
    game : LQGame
        Supply ``x0_cov`` positive definite if gains are to be compared (module docstring).
    i : int
        The deviating player.
    ipopt_options : dict, optional
        Overrides of the IPOPT options (defaults: tol 1e-12, exact Hessian, quiet).
    """

    def __init__(self, game: LQGame, i: int, ipopt_options: dict | None = None):
        if not 0 <= i < game.N:
            raise ValueError(f"player {i} out of range for {game.N} players")
        self.game, self.i = game, int(i)
        self.theta = float(game.theta[i])
        self._fix_P0 = not np.any(game.x0_cov)
        items = tuple(sorted({**_IPOPT_DEFAULTS, **(ipopt_options or {})}.items()))
        self._problem = _br_problem(game.n, game.m[i], game.T, items)
        n, mi = game.n, game.m[i]
        self._G = [_vecF(_psd_factor(game.W[t], reduced=False)) for t in range(game.T)]
        self._tail = np.concatenate([
            np.zeros(n * n), game.x0, np.zeros(n * mi), _vecF(_psd_factor(game.x0_cov, False)),
            np.zeros(n * n + n + 1 + mi * mi),                  # x0 integration: F = 0, beta = x0
            _pack_value(game.Q[i, game.T], game.l[i, game.T], 0.0),  # v_T
            [float(game.theta[i])]])

    def params(self, strategy: Strategy) -> np.ndarray:
        """The NLP parameter vector for the others' gains in ``strategy``."""
        g, i = self.game, self.i
        s = g.sl(i)
        cols = []
        for t in range(g.T):
            P, a, R, B = strategy.P[t].copy(), strategy.alpha[t].copy(), g.R[i, t], g.B[t]
            P[s], a[s] = 0.0, 0.0
            cols.append(np.concatenate([
                _vecF(g.A[t] - B @ P), -B @ a, _vecF(B[:, s]), self._G[t],
                _vecF(g.Q[i, t] + P.T @ R @ P), g.l[i, t] + P.T @ R @ a, [0.5 * a @ R @ a],
                _vecF(R[s, s])]))
        return np.concatenate([np.concatenate(cols), self._tail])

    def pack(self, strategy: Strategy) -> np.ndarray:
        """Player i's gains in ``strategy`` as the NLP variable vector."""
        Pi, ai = strategy.player(self.game, self.i)
        return np.concatenate([np.concatenate([_vecF(Pi[t]), ai[t]]) for t in range(self.game.T)])

    def unpack(self, x) -> tuple[np.ndarray, np.ndarray]:
        """NLP variables -> ``P^i`` [T, m_i, n], ``alpha^i`` [T, m_i]."""
        g = self.game
        n, mi, T = g.n, g.m[self.i], g.T
        K = np.asarray(x, dtype=float).reshape((mi * (n + 1), T), order="F")
        P_i = np.stack([K[:mi * n, t].reshape((mi, n), order="F") for t in range(T)])
        return P_i, K[mi * n:, :].T.copy()

    def objective(self, strategy: Strategy) -> float:
        """Player i's exact risk under ``strategy`` as the NLP evaluates it (CasADi)."""
        return float(self._problem["objective"](self.pack(strategy), self.params(strategy)))

    def hessian(self, strategy: Strategy) -> np.ndarray:
        """The NLP's exact Hessian (upper triangle) in player i's gains at ``strategy``."""
        return np.asarray(self._problem["hessian"](self.pack(strategy), self.params(strategy)))

    def _risk(self, strategy: Strategy, x, theta: float | None = None) -> float:
        """Player i's exact risk with its gains ``x`` (``inf`` on breakdown)."""
        try:
            prof = strategy.replace_player(self.game, self.i, *self.unpack(x))
            return _policy_values(self.game, prof, self.i, theta)[3]
        except BreakdownError:
            return np.inf

    def _solve(self, x_start, p):
        bounds = {}
        if self._fix_P0:  # P^i_0 is not identified with a known x0: hold it at its start
            k = self.game.m[self.i] * self.game.n
            lbx = np.full(len(x_start), -np.inf)
            ubx = np.full(len(x_start), np.inf)
            lbx[:k] = ubx[:k] = x_start[:k]
            bounds = {"lbx": lbx, "ubx": ubx}
        sol = self._problem["solver"](x0=x_start, p=p, **bounds)
        stats = self._problem["solver"].stats()
        status = str(stats.get("return_status", ""))
        ok = bool(stats.get("success", False)) or status == "Solved_To_Acceptable_Level"
        return np.asarray(sol["x"]).ravel(), float(sol["f"]), ok, status, int(stats["iter_count"])

    def _start(self, strategy: Strategy, p: np.ndarray) -> np.ndarray:
        """A start with finite risk: player i's gains in ``strategy``, else zero gains, else a
        continuation in theta (solve at theta = 0, where nothing breaks down, then move theta
        toward theta_i, re-solving, while the previous answer stays finite)."""
        x = self.pack(strategy)
        if np.isfinite(self._risk(strategy, x)):
            return x
        if np.isfinite(self._risk(strategy, 0.0 * x)):
            return 0.0 * x
        target, lo = self.theta, 0.0
        p = p.copy()
        p[-1] = 0.0
        x = self._solve(x, p)[0]  # risk neutral: finite for any gains
        for _ in range(60):
            th = target
            while (not np.isfinite(self._risk(strategy, x, th))
                   and abs(th - lo) > 1e-6 * abs(target)):
                th = 0.5 * (lo + th)
            if not np.isfinite(self._risk(strategy, x, th)):
                break  # stuck at lo: player i's risk seems infinite beyond it
            if th == target:
                return x
            p[-1] = lo = th
            x = self._solve(x, p)[0]
        # no finite start found: raise, naming the step where the last candidate breaks down
        _policy_values(self.game, strategy.replace_player(self.game, self.i, *self.unpack(x)),
                       self.i)
        raise BreakdownError(self.i, 0, "no start with finite risk found")  # pragma: no cover

    def __call__(self, strategy: Strategy) -> BestResponse:
        """Best response of player ``i`` to the others' gains in ``strategy``.

        IPOPT starts from player i's gains in ``strategy`` if their risk is finite, else from
        zero gains, else from a continuation in theta (:meth:`_start`).

        Raises
        ------
        BreakdownError
            If no start with finite risk is found (player i has no finite risk against the
            others' strategies, as far as the continuation can tell).
        """
        g, i = self.game, self.i
        _check_strategy(g, strategy)
        t0 = time.perf_counter()
        p = self.params(strategy)
        x_start = self._start(strategy, p)
        start_risk = self._risk(strategy, x_start)
        x, f, ok, status, iters = self._solve(x_start, p)
        risk = self._risk(strategy, x)
        if not risk <= start_risk:  # never return something worse than the start
            if not risk <= start_risk + 1e-12 * (1.0 + abs(start_risk)):  # beyond roundoff
                ok, status = False, status + " (kept the starting gains)"
            x, risk = x_start, start_risk
        P_i, a_i = self.unpack(x)
        return BestResponse(i, P_i, a_i, risk, ok, status, iters, time.perf_counter() - t0,
                            {"ipopt_objective": f})


def best_response(game: LQGame, strategy: Strategy, i: int,
                  ipopt_options: dict | None = None) -> BestResponse:
    """Player i's best response to the others' fixed affine strategies, by IPOPT.

    Minimises the exact risk ``J^i`` (eqs. (2)-(3)) over ``(P^i_t, alpha^i_t)_{t<T}``; see
    :class:`BestResponseSolver` (reuse one when calling repeatedly for the same game and player).
    Supply ``game.x0_cov > 0`` if the gains are to be compared (module docstring).

    Returns
    -------
    BestResponse
        ``P`` [T, m_i, n], ``alpha`` [T, m_i], ``risk`` = ``J^i`` after deviating.
    """
    return BestResponseSolver(game, i, ipopt_options)(strategy)


# ---------------------------------------------------------------------------------------------
# Iterated best response, Nash gap, open-loop Nash
# ---------------------------------------------------------------------------------------------
def _solvers_for(game: LQGame, solvers, ipopt_options) -> list[BestResponseSolver]:
    if solvers is not None:
        if len(solvers) != game.N or any(s.game is not game for s in solvers):
            raise ValueError("solvers: need one BestResponseSolver per player of this game")
        return list(solvers)
    return [BestResponseSolver(game, i, ipopt_options) for i in range(game.N)]


def _zero_strategy(game: LQGame) -> Strategy:
    return Strategy(np.zeros((game.T, game.M, game.n)), np.zeros((game.T, game.M)))


def _change(a: Strategy, b: Strategy) -> float:
    """Largest gain change, relative to ``1 + max |gain|`` of ``a``."""
    d = max(np.abs(a.P - b.P).max(initial=0.0), np.abs(a.alpha - b.alpha).max(initial=0.0))
    size = max(np.abs(a.P).max(initial=0.0), np.abs(a.alpha).max(initial=0.0))
    return float(d / (1.0 + size))


def iterated_best_response(
    game: LQGame,
    init: Strategy | None = None,
    max_iter: int = 100,
    tol: float = 1e-8,
    scheme: str = "gauss-seidel",
    damping: float = 0.0,
    ipopt_options: dict | None = None,
    solvers: list[BestResponseSolver] | None = None,
) -> LQSolution:
    """Feedback Nash equilibrium by iterated IPOPT best responses (method ``"ibr"``).

    One iteration is a sweep over the players: ``"gauss-seidel"`` replaces each player's gains
    by its best response to the current profile in turn; ``"jacobi"`` computes every best
    response against the same profile, then replaces all. With ``damping`` d in [0, 1) the new
    gains are ``(1 - d) * best response + d * old``. The iteration stops when a sweep changes
    no gain by more than ``tol * (1 + max |gain|)``. A fixed point is a feedback Nash
    equilibrium (no player gains by deviating to any affine strategy, hence by DP to any
    strategy). Started at an equilibrium (e.g. ``init=riccati_solution.strategy``) it stops
    after one sweep.

    Parameters
    ----------
    game : LQGame
        Use ``x0_cov`` positive definite so that every gain is identified (module docstring).
    init : Strategy, optional
        Starting profile (default: zero gains).
    max_iter : int
        Maximum number of sweeps.
    tol : float
        Relative gain-change tolerance.
    scheme : {"gauss-seidel", "jacobi"}
    damping : float
        Weight of the old gains in each update.
    ipopt_options : dict, optional
        IPOPT option overrides for the best responses.
    solvers : list of BestResponseSolver, optional
        Reuse prebuilt solvers (one per player of ``game``).

    Returns
    -------
    LQSolution
        ``method="ibr"``, ``iterations`` = sweeps done, ``converged``; ``risk_cost`` is
        :func:`exact_risk_stacked`; ``info`` holds ``changes`` (per sweep), ``ipopt_iterations``
        and ``ipopt_status`` (per sweep and player), ``scheme`` and ``damping``.

    Raises
    ------
    BreakdownError
        If a player's best response cannot be started or the final profile breaks down.
    """
    if scheme not in ("gauss-seidel", "jacobi"):
        raise ValueError(f"scheme: expected 'gauss-seidel' or 'jacobi', got {scheme!r}")
    if not 0.0 <= damping < 1.0:
        raise ValueError(f"damping: expected 0 <= damping < 1, got {damping}")
    t0 = time.perf_counter()
    brs = _solvers_for(game, solvers, ipopt_options)
    s = _zero_strategy(game) if init is None else init
    _check_strategy(game, s)

    def blend(br: BestResponse, old: Strategy) -> Strategy:
        if damping == 0.0:
            return br.apply(game, old)
        P_old, a_old = old.player(game, br.player)
        return old.replace_player(game, br.player, (1 - damping) * br.P + damping * P_old,
                                  (1 - damping) * br.alpha + damping * a_old)

    changes, iters, statuses = [], [], []
    converged, sweeps = False, 0
    for sweeps in range(1, max_iter + 1):
        old = s
        if scheme == "gauss-seidel":
            results = []
            for solver in brs:
                br = solver(s)
                results.append(br)
                s = blend(br, s)
        else:
            results = [solver(old) for solver in brs]
            for br in results:
                s = blend(br, s)
        changes.append(_change(old, s))
        iters.append([br.iterations for br in results])
        statuses.append([br.status for br in results])
        if changes[-1] <= tol and all(br.success for br in results):
            converged = True
            break
    x_mean, u_mean = mean_path(game, s)
    return LQSolution(
        strategy=s, x_mean=x_mean, u_mean=u_mean, risk_cost=exact_risk_stacked(game, s),
        method="ibr", converged=converged, iterations=sweeps,
        solve_time_s=time.perf_counter() - t0,
        info={"changes": changes, "ipopt_iterations": iters, "ipopt_status": statuses,
              "scheme": scheme, "damping": damping})


def nash_gap(game: LQGame, strategy: Strategy, ipopt_options: dict | None = None,
             solvers: list[BestResponseSolver] | None = None) -> np.ndarray:
    """What each player gains by deviating alone: ``J^i(strategy) - J^i(best response of i)``.

    ``>= 0`` up to the solver tolerance; zero for every player exactly at a feedback Nash
    equilibrium. Both terms are :func:`exact_risk_stacked` (the deviation found by IPOPT).

    Returns
    -------
    gap : [N]
    """
    brs = _solvers_for(game, solvers, ipopt_options)
    J = exact_risk_stacked(game, strategy)
    gap = np.empty(game.N)
    for i in range(game.N):
        deviated = brs[i](strategy).apply(game, strategy)
        gap[i] = J[i] - exact_risk_stacked(game, deviated)[i]
    return gap


def open_loop_nash(game: LQGame) -> Strategy:
    """Open-loop Nash equilibrium of the LEQ game, as strategies with ``P = 0``.

    Each player chooses a control *sequence* ``u^i_0..u^i_{T-1}`` and best-responds to the
    others' sequences, with the same criterion ``J^i``. With ``P = 0`` the matrix ``H^i`` of
    eq. (1) does not depend on the controls; with ``K = (I - theta H)^{-1}`` and ``E`` the
    stacked noise map, eq. (2) is the quadratic
    ``J^i(u) = 1/2 X'Qt X + lt'X + 1/2 u'R^i u + const`` of the mean path ``X = X_free + S u``,
    ``Qt = Q + theta Q E K E' Q``, ``lt = l + theta Q E K E' l`` (block over time). The players'
    first-order conditions are one linear system in the stacked ``u`` (numpy).

    Returns
    -------
    Strategy
        ``P = 0`` [T, M, n], ``alpha = -u_open`` [T, M].

    Raises
    ------
    BreakdownError
        If ``I - theta_i H^i`` is not positive definite for some player.
    numpy.linalg.LinAlgError
        If the coupled first-order system is singular (no unique open-loop equilibrium).
    """
    T, n, M = game.T, game.n, game.M
    zero = _zero_strategy(game)
    Phi, _, starts = _closed_loop_affine(game, zero)
    E = Phi.reshape((T + 1) * n, -1)
    # mean path X = X_free + S u, u stacked [u_0; ...; u_{T-1}]
    S = np.zeros(((T + 1) * n, T * M))
    X_free = np.zeros((T + 1) * n)
    X_free[:n] = game.x0
    for t in range(T):
        rows, nxt = slice(t * n, (t + 1) * n), slice((t + 1) * n, (t + 2) * n)
        S[nxt] = game.A[t] @ S[rows]
        S[nxt, t * M:(t + 1) * M] += game.B[t]
        X_free[nxt] = game.A[t] @ X_free[rows]
    lhs = np.zeros((T * M, T * M))
    rhs = np.zeros(T * M)
    for i in range(game.N):
        theta = float(game.theta[i])
        Qb = np.zeros(((T + 1) * n,) * 2)
        for t in range(T + 1):
            Qb[t * n:(t + 1) * n, t * n:(t + 1) * n] = game.Q[i, t]
        lb = game.l[i].ravel()
        Rb = np.zeros((T * M, T * M))
        for t in range(T):
            Rb[t * M:(t + 1) * M, t * M:(t + 1) * M] = game.R[i, t]
        H = E.T @ Qb @ E
        H = 0.5 * (H + H.T)
        Qt, lt = Qb, lb
        if theta != 0.0 and H.shape[0]:
            Smat = np.eye(H.shape[0]) - theta * H
            if np.linalg.eigvalsh(Smat).min() <= _PD_EPS:
                step, detail = _attribute_breakdown(theta, H, starts)
                raise BreakdownError(i, step, detail or "open-loop Nash")
            QE = Qb @ E
            Mi = QE @ np.linalg.solve(Smat, QE.T)
            Qt = Qb + theta * Mi
            lt = lb + theta * QE @ np.linalg.solve(Smat, E.T @ lb)
        rows = np.concatenate([np.arange(t * M, (t + 1) * M)[game.sl(i)] for t in range(T)])
        lhs[rows] = (S.T @ Qt @ S + Rb)[rows]
        rhs[rows] = -(S.T @ (Qt @ X_free + lt))[rows]
    u = np.linalg.solve(lhs, rhs).reshape(T, M)
    return Strategy(np.zeros((T, M, n)), -u)
