"""Random well-posed LEQ games for tests and benchmarks (shared by every solver's tests).

Use :func:`random_game` with a seeded ``numpy.random.Generator``; the same seed gives the same
game on every machine (only numpy's ``default_rng`` streams are used).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from riskgame.models.dynamics import joint_matrices, velocity_noise

from .lq_game import LQGame

__all__ = ["random_game", "planner_structured_game"]


def _psd(rng: np.random.Generator, n: int, rank: int, scale: float) -> np.ndarray:
    C = rng.standard_normal((n, rank)) / np.sqrt(max(rank, 1))
    S = C @ C.T
    return scale * 0.5 * (S + S.T)


def _zero_gain_tilt(A, Q, W, x0_cov, theta: float) -> float:
    """Largest ``theta * lambda_max(W_t^{1/2} Z_{t+1} W_t^{1/2})`` (and the x0 block) along the
    risk-adjusted zero-gain value ``Z_t = Q_t + A_t' Zt_{t+1} A_t``; ``inf`` on breakdown."""
    T = A.shape[0]

    def tilt(Z, S):
        lam, V = np.linalg.eigh(S)
        G = V * np.sqrt(np.clip(lam, 0.0, None))
        Mt = G.T @ Z @ G
        return G, 0.5 * (Mt + Mt.T)

    Z, worst = Q[T], 0.0
    for t in range(T - 1, -1, -1):
        G, Mt = tilt(Z, W[t])
        s = theta * float(np.max(np.linalg.eigvalsh(Mt)))
        worst = max(worst, s)
        if s >= 1.0:
            return np.inf
        ZG = Z @ G
        Zt = Z + theta * ZG @ np.linalg.solve(np.eye(len(Mt)) - theta * Mt, ZG.T)
        Z = Q[t] + A[t].T @ Zt @ A[t]
        Z = 0.5 * (Z + Z.T)
    _, Mt = tilt(Z, x0_cov)
    return max(worst, theta * float(np.max(np.linalg.eigvalsh(Mt))))


def random_game(
    rng: np.random.Generator,
    N: int = 2,
    n: int = 4,
    m: int | Sequence[int] = 2,
    T: int = 10,
    theta_range: tuple[float, float] = (-0.5, 0.5),
    singular_W: bool = False,
    x0_cov_scale: float = 0.1,
    *,
    w_scale: float = 0.05,
    time_varying: bool = False,
    coupling: float = 1.0,
    control_leak: float = 0.3,
    margin: float = 0.2,
    dt: float = 0.1,
) -> LQGame:
    """A random LEQ game that is well posed (no breakdown expected near its equilibrium).

    Parameters
    ----------
    rng : numpy.random.Generator
        Source of randomness (e.g. ``np.random.default_rng(seed)``).
    N, n, T : int
        Players, state dimension, horizon (control steps).
    m : int or sequence of N ints
        Control size per player.
    theta_range : (lo, hi)
        Each ``theta_i`` is drawn uniformly from it (use ``(0, 0)`` for risk-neutral players).
    singular_W : bool
        Noise covariances of rank ``max(1, n // 2)`` instead of full rank.
    x0_cov_scale : float
        Scale of the (positive definite) initial-state covariance; 0 gives a known x0.
    w_scale : float
        Scale of ``W_t`` (its eigenvalues are about this size).
    time_varying : bool
        ``A_t, B_t, Q_t, W_t`` vary with t (small perturbations of a nominal value).
    coupling : float
        Weight of the other players' share of the state in each player's ``Q`` (0: every player
        only cares about "its" coordinates, still coupled through the dynamics).
    control_leak : float
        Weight of each player's ``B^i`` on the coordinates it does not own (1: dense random
        ``B``; 0: every player drives only its own coordinates, as vehicles do). Dense ``B``
        with strong coupling makes best-response iteration from scratch diverge in some games
        (the equilibrium itself may still exist).
    margin : float
        ``W`` and ``x0_cov`` are shrunk together (never grown) until
        ``theta_i * lambda_max(G_t' Z^i_{t+1} G_t) <= margin`` for every player with
        ``theta_i > 0``, every step and the x0 block, where ``Z^i`` is the risk-adjusted value of
        the zero strategy: the breakdown condition ``I - theta G'ZG > 0`` then holds with room
        to spare for strategies near the equilibrium (checked, not guaranteed).
    dt : float
        Stored in the game (the step used by the caller's dynamics; not used here).

    Returns
    -------
    LQGame
        ``A_t`` stable-ish (spectral radius about 0.9-1.02), ``R^{ii}`` positive definite,
        ``R^{ij}`` (j != i) small PSD, ``Q^i_t`` PSD (possibly singular), random ``l^i``, ``x0``.
    """
    ms = (int(m),) * N if np.isscalar(m) else tuple(int(k) for k in m)
    if len(ms) != N:
        raise ValueError(f"m: expected {N} control sizes, got {len(ms)}")
    M = sum(ms)
    off = np.concatenate([[0], np.cumsum(ms)]).astype(int)

    def tv(base, scale):
        if not time_varying:
            return np.broadcast_to(base, (T,) + base.shape).copy()
        return base + scale * rng.standard_normal((T,) + base.shape)

    # stable-ish dynamics: a random orthogonal matrix scaled to radius ~0.95, plus a perturbation
    Qr, _ = np.linalg.qr(rng.standard_normal((n, n)))
    A0 = 0.95 * Qr + 0.1 * rng.standard_normal((n, n)) / np.sqrt(n)
    A = tv(A0, 0.02)
    # each player "owns" a share of the state coordinates: its controls act mostly on them
    # (weight 1, elsewhere control_leak) and its Q weighs them (elsewhere coupling)
    owner = np.arange(n) % N
    col_owner = np.repeat(np.arange(N), ms)
    reach = np.where(owner[:, None] == col_owner[None, :], 1.0, control_leak)
    B = tv(reach * rng.standard_normal((n, M)) / np.sqrt(n), 0.02 * reach)
    Q = np.empty((N, T + 1, n, n))
    l = np.empty((N, T + 1, n))
    R = np.zeros((N, T, M, M))
    for i in range(N):
        w = np.where(owner == i, 1.0, coupling)
        base = _psd(rng, n, max(1, n // 2 + 1), 1.0) * np.sqrt(np.outer(w, w)) + np.diag(0.2 * w)
        Q[i, :T] = base
        if time_varying:
            Q[i, :T] += np.stack([_psd(rng, n, 1, 0.05) for _ in range(T)])
        Q[i, T] = 2.0 * base
        l[i] = 0.3 * rng.standard_normal((T + 1, n))
        for j in range(N):
            s = slice(off[j], off[j + 1])
            if j == i:
                Rii = _psd(rng, ms[j], ms[j], 0.5) + 0.5 * np.eye(ms[j])
            else:
                Rii = _psd(rng, ms[j], ms[j], 0.1)
            R[i, :, s, s] = Rii

    theta = rng.uniform(theta_range[0], theta_range[1], size=N)
    rank_w = max(1, n // 2) if singular_W else n
    W = np.stack([_psd(rng, n, rank_w, w_scale) for _ in range(T)]) if time_varying else \
        np.broadcast_to(_psd(rng, n, rank_w, w_scale), (T, n, n)).copy()
    x0 = rng.standard_normal(n)
    x0_cov = _psd(rng, n, n, x0_cov_scale) + (0.1 * x0_cov_scale) * np.eye(n)

    # shrink the noise until theta_i G'Z G stays well inside the no-breakdown region
    for _ in range(200):
        worst = max((_zero_gain_tilt(A, Q[i], W, x0_cov, float(theta[i]))
                     for i in range(N) if theta[i] > 0), default=0.0)
        if worst <= margin:
            break
        shrink = 0.5 if not np.isfinite(worst) else max(0.1, min(0.9, margin / worst))
        W, x0_cov = W * shrink, x0_cov * shrink
    return LQGame(A=A, B=B, W=W, Q=Q, l=l, R=R, theta=theta, x0=x0, x0_cov=x0_cov, m=ms,
                  dt=dt)


def planner_structured_game(rng: np.random.Generator, N: int, T: int, theta: Sequence[float],
                            x0_cov: float = 0.0, time_varying_step: int | None = None) -> LQGame:
    """A game with the planner's structure (``planner/game_builder.py``): N agents, each a double
    integrator (4 states, 2 controls, ``models/dynamics.py``) with velocity noise (rank 2 per
    agent, 1 m/s2 along, 0.5 m/s2 across), dense coupled PSD costs over the whole joint state,
    own effort weight 1 and cross weights 0.1; theta [N]; ``x0_cov`` times the identity.
    ``time_varying_step``: that step's dynamics differ (A[t, 0, 2] x 1.5), so the game is not
    time-invariant. Draws per player q, l, then x0, from ``rng``."""
    A, B = joint_matrices(N, 0.1)
    W = velocity_noise(N, 0.1, 1.0, 0.5)
    n, M = A.shape[0], B.shape[1]
    A = np.tile(A, (T, 1, 1))
    if time_varying_step is not None:
        A[time_varying_step, 0, 2] *= 1.5
    Q, l, R = [], [], []
    for i in range(N):
        q = rng.standard_normal((n, n))
        Q.append(np.tile(q @ q.T / n + 0.1 * np.eye(n), (T + 1, 1, 1)))
        l.append(0.1 * rng.standard_normal((T + 1, n)))
        r = np.eye(M) * 0.1
        r[2 * i:2 * i + 2, 2 * i:2 * i + 2] = np.eye(2)
        R.append(np.tile(r, (T, 1, 1)))
    return LQGame(A=A, B=np.tile(B, (T, 1, 1)), W=np.tile(W, (T, 1, 1)), Q=np.array(Q), l=np.array(l),
                  R=np.array(R), theta=np.asarray(theta, dtype=float), x0=rng.standard_normal(n),
                  x0_cov=x0_cov * np.eye(n), m=(2,) * N)
