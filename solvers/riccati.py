"""Feedback Nash equilibrium of the LEQ game by the coupled risk-adjusted Riccati recursion.

Wang, Mehr, Gaidon, Schwager (IROS 2020), Lemma 4.1; at theta = 0 it is the risk-neutral
feedback Nash recursion of Basar & Olsder (1999), Cor. 6.1. The recursion and the one-step risk
identity are written out in ``docs/contracts/lq_game.md``; the compiled loop lives in
``_kernels.py``.

Two kernels compute the same recursion. The dense one works for any game. The structured one
(``riccati_structured_kernel``) uses the planner's structure: the joint dynamics are block
diagonal per agent, player j's controls enter through its own block of B^j and W is block
diagonal (rank 2 per agent), so A, B and the noise factor G have a few nonzero rows per column
and every product with them is O(n^2) per player and step. ``game_structure(game)`` detects it
exactly (the nonzeros of A and B over all steps; the diagonal blocks of W, factored block by
block); ``structure="auto"`` picks the structured kernel when A and B are sparse and the game is
large enough to gain from it, ``"dense"`` / ``"structured"`` force one.

Public functions take an ``LQGame`` and return frozen results:

* ``solve_riccati(game) -> LQSolution`` (raises ``BreakdownError``, ``NonUniqueEquilibriumError``)
* ``riccati_pass(game, bound=True) -> RiccatiPass``: the bare recursion with the breakdown bound
  theta* of every player from the same pass
* ``breakdown_bound(game) -> (theta_max [N], theta_min [N])``
* ``exact_risk(game, strategy) -> [N]``: every player's exact criterion under any affine strategy
* ``mean_path(game, strategy) -> (X [T+1, n], U [T, M])``
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from . import _kernels as K
from .lq_game import BreakdownError, LQGame, LQSolution, NonUniqueEquilibriumError, Strategy, psd_factor

#: pivot threshold (relative to the largest entry) below which the coupled system is singular
SINGULAR_RTOL = 1e-12
#: from this joint state size on, the kernel uses BLAS for its O(n^3) products
BLAS_MIN_N = 24
#: ``structure="auto"``: the structured kernel from this joint state size on (below it, the
#: dense kernel is as fast; benchmarks/bench_riccati.py measures both)
STRUCTURED_MIN_N = 8
#: ``structure="auto"``: the structured kernel only when A and B have at most this share of
#: nonzero entries
STRUCTURED_MAX_FILL = 0.5

STRUCTURES = ("auto", "dense", "structured")


@dataclass(frozen=True)
class GameStructure:
    """The nonzero pattern of a game's dynamics in compressed columns.

    Phi_t = [A_t | B_t] ([n, n+M]): column c is nonzero (at some step) only in rows
    ``rows[ptr[c]:ptr[c+1]]``, with values ``values[t, ptr[c]:ptr[c+1]]``; ptr [n+M+1], rows
    [nnz] (int64), values [T, nnz]. G [T, n, r]: a factor of W (W_t = G_t G_t') built block by
    block over the diagonal blocks of W, with its compressed columns g_ptr [r+1], g_rows, g_values
    [T, gnnz]. fill: share of nonzero entries of [A | B].
    """

    ptr: np.ndarray
    rows: np.ndarray
    values: np.ndarray
    G: np.ndarray
    g_ptr: np.ndarray
    g_rows: np.ndarray
    g_values: np.ndarray
    fill: float


def _compressed_columns(X: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(ptr [p+1], rows [nnz], values [T, nnz]) of a stack X [T, n, p] over the union of its
    nonzero patterns (rows ascending within a column)."""
    nz = np.any(X != 0.0, axis=0)  # [n, p]
    cols, rows = np.nonzero(nz.T)
    ptr = np.zeros(X.shape[2] + 1, dtype=np.int64)
    np.cumsum(np.bincount(cols, minlength=X.shape[2]), out=ptr[1:])
    return ptr, rows.astype(np.int64), np.ascontiguousarray(X[:, rows, cols])


def _diagonal_blocks(W: np.ndarray) -> list[tuple[int, int]]:
    """The finest contiguous partition [s, e) of the states with every W_t block diagonal on it
    (a block ends at p when no row before p has a nonzero at or beyond column p)."""
    nz = np.any(W != 0.0, axis=0)
    n = nz.shape[0]
    idx = np.arange(n)
    last = np.where(nz.any(axis=1), n - 1 - np.argmax(nz[:, ::-1], axis=1), idx)
    reach = np.maximum.accumulate(np.maximum(last, idx))
    ends = np.flatnonzero(reach == idx) + 1
    starts = np.concatenate([[0], ends[:-1]])
    return list(zip(starts.tolist(), ends.tolist()))


def block_noise_factor(W: np.ndarray) -> np.ndarray:
    """W_t = G_t G_t' with G [T, n, r] block diagonal over the diagonal blocks of W (``psd_factor``
    per block, blocks of one size in one batch; a global eigendecomposition would mix the blocks
    of agents with equal noise)."""
    T, n, _ = W.shape
    blocks = _diagonal_blocks(W)
    const = T > 1 and not np.any(W - W[:1])
    Wc = W[:1] if const else W
    parts: list[tuple[int, np.ndarray]] = []  # (first row, factor [T', size, r_b])
    for size in sorted({e - s for s, e in blocks}):
        starts = [s for s, e in blocks if e - s == size]
        stack = np.stack([Wc[:, s:s + size, s:s + size] for s in starts], axis=1)  # [T', k, b, b]
        F = psd_factor(stack)  # [T', k, b, r_b]
        parts += [(s, F[:, j]) for j, s in enumerate(starts)]
    parts.sort(key=lambda p: p[0])
    r = sum(F.shape[-1] for _, F in parts)
    G = np.zeros((Wc.shape[0], n, r))
    c = 0
    for s, F in parts:
        G[:, s:s + F.shape[1], c:c + F.shape[2]] = F
        c += F.shape[2]
    return np.ascontiguousarray(np.broadcast_to(G, (T, n, r)))


def game_structure(game: LQGame) -> GameStructure:
    """Detect the nonzero pattern of [A | B] and factor W block by block (exact for any game: a
    dense game gets full patterns)."""
    ptr, rows, values = _compressed_columns(np.concatenate([game.A, game.B], axis=2))
    G = block_noise_factor(game.W)
    g_ptr, g_rows, g_values = _compressed_columns(G)
    fill = rows.size / (game.n * (game.n + game.M))
    return GameStructure(ptr, rows, values, G, g_ptr, g_rows, g_values, float(fill))


#: structures of time-invariant dynamics, keyed by their one-step data (the iterative LEQ loop
#: builds a new LQGame with the same A, B, W every iteration: detect once)
_CACHE: dict[tuple, GameStructure] = {}
_CACHE_SIZE = 16


def _constant(X: np.ndarray) -> bool:
    if X.shape[0] == 1 or X.strides[0] == 0:
        return True
    return bool(K.constant_in_time(X))


def cached_structure(game: LQGame) -> GameStructure:
    """``game_structure`` with a small cache for time-invariant A, B and W (the planner's games)."""
    A, B, W = game.A, game.B, game.W
    if not (_constant(A) and _constant(B) and _constant(W)):
        return game_structure(game)
    key = (game.T, game.n, game.M, A[0].tobytes(), B[0].tobytes(), W[0].tobytes())
    s = _CACHE.get(key)
    if s is None:
        s = game_structure(game)
        if len(_CACHE) >= _CACHE_SIZE:
            _CACHE.pop(next(iter(_CACHE)))
        _CACHE[key] = s
    return s


def _full_structure(game: LQGame) -> GameStructure:
    """Full patterns: the structured kernel as a dense pass (for the bound on a dense game)."""
    n, M = game.n, game.M
    Phi = np.concatenate([game.A, game.B], axis=2)
    cols, rows = np.meshgrid(np.arange(n + M), np.arange(n), indexing="ij")
    G = np.array(game.noise_factor)
    r = G.shape[2]
    gc, gr = np.meshgrid(np.arange(r), np.arange(n), indexing="ij")
    return GameStructure(np.arange(n + M + 1, dtype=np.int64) * n, rows.ravel().astype(np.int64),
                         np.ascontiguousarray(Phi[:, rows.ravel(), cols.ravel()]), G,
                         np.arange(r + 1, dtype=np.int64) * n, gr.ravel().astype(np.int64),
                         np.ascontiguousarray(G[:, gr.ravel(), gc.ravel()]), 1.0)


def _choose(game: LQGame, structure: str) -> GameStructure | None:
    if structure not in STRUCTURES:
        raise ValueError(f"structure: expected one of {STRUCTURES}, got {structure!r}")
    if structure == "dense" or (structure == "auto" and game.n < STRUCTURED_MIN_N):
        return None
    s = cached_structure(game)
    if structure == "auto" and s.fill > STRUCTURED_MAX_FILL:
        return None
    return s


@dataclass(frozen=True)
class RiccatiPass:
    """One backward pass: P [T, M, n], alpha [T, M], J [N] (exact risk criterion of the
    equilibrium), the kernel used (``"dense"`` or ``"structured"``) and, when asked for, the
    breakdown bound of every player from the same pass:

    theta_max [N]: theta*_i = min over steps t of 1 / lambda_max(G_t' Z^i_{t+1} G_t) where
    lambda_max > 0 (inf otherwise), the x0_cov term (step -1, factor L0) included: the largest
    theta_i with I - theta_i G'Z^i G positive definite at every step.
    theta_min [N]: the risk-seeking side, max over steps of 1 / lambda_min where lambda_min < 0
    (-inf otherwise): the most negative theta_i with that matrix positive definite.

    Z^i depends on every theta (risk-averse players inflate it), so the bound of a pass at theta is
    the margin of that pass, not the breakdown point of the game: raising theta_i towards
    theta_max changes Z and with it the bound; the true breakdown theta is the fixed point
    theta_i = theta*_i(theta). NaN when the bound was not computed.
    """

    P: np.ndarray
    alpha: np.ndarray
    J: np.ndarray
    theta_max: np.ndarray
    theta_min: np.ndarray
    kernel: str

def _factors(game: LQGame) -> tuple[np.ndarray, np.ndarray]:
    return game.noise_factor, game.x0_factor


def _raise_status(game: LQGame, status: int, player: int, step: int) -> None:
    if status == K.BREAKDOWN:
        raise BreakdownError(player, step, f"{game.names[player]}, theta={game.theta[player]:g}")
    if status == K.SINGULAR:
        raise NonUniqueEquilibriumError(step)


def _run(game: LQGame, structure: str, bound: bool):
    """The chosen kernel; returns (P, alpha, J, status, player, step, tmax, tmin, kernel)."""
    G, L0 = _factors(game)
    offsets = np.asarray(game.offsets, dtype=np.int64)
    s = _choose(game, structure)
    kernel = "dense" if s is None else "structured"
    if s is None and not bound:
        P, alpha, J, status, player, step = K.riccati_kernel(
            game.A, game.B, G, game.Q, game.l, game.R, game.theta, offsets, game.x0, L0,
            SINGULAR_RTOL, game.n >= BLAS_MIN_N)
        nan = np.full(game.N, np.nan)
        return P, alpha, J, status, player, step, nan, nan, kernel
    if s is None:
        s = _full_structure(game)
    out = K.riccati_structured_kernel(
        s.ptr, s.rows, s.values, s.G, s.g_ptr, s.g_rows, s.g_values, game.Q, game.l, game.R,
        game.theta, offsets, game.x0, L0, SINGULAR_RTOL, bound)
    tmax, tmin = out[6], out[7]
    if not bound:
        tmax = tmin = np.full(game.N, np.nan)
    return (*out[:6], tmax, tmin, kernel)


def solve_riccati(game: LQGame, *, structure: str = "auto", with_bound: bool = False) -> LQSolution:
    """Feedback Nash strategies ``u^i_t = -P^i_t x_t - alpha^i_t`` and each player's risk cost.

    Returns an ``LQSolution`` (method ``"riccati"``) with the mean path (w = 0) and the exact risk
    criterion J^i of the equilibrium, whose value function is the recursion's own Z^i, zeta^i
    plus the accumulated constants (the log-det and linear-noise terms). ``info["kernel"]`` names
    the kernel used (``structure``: ``"auto" | "dense" | "structured"``); ``with_bound`` adds
    ``info["theta_max"]``, ``info["theta_min"]`` (see ``RiccatiPass``).
    """
    t0 = time.perf_counter()
    P, alpha, J, status, player, step, tmax, tmin, kernel = _run(game, structure, with_bound)
    elapsed = time.perf_counter() - t0
    _raise_status(game, status, player, step)
    X, U = K.rollout_kernel(game.A, game.B, P, alpha, game.x0)
    info = {"kernel": kernel}
    if with_bound:
        info.update(theta_max=tmax, theta_min=tmin)
    return LQSolution(Strategy(P, alpha), X, U, J, method="riccati", converged=True,
                      iterations=1, solve_time_s=elapsed, info=info)


def riccati_gains(game: LQGame, *, structure: str = "auto") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The bare recursion for inner loops: (P [T,M,n], alpha [T,M], J [N]).
    Raises like ``solve_riccati``."""
    P, alpha, J, status, player, step, _, _, _ = _run(game, structure, False)
    _raise_status(game, status, player, step)
    return P, alpha, J


def riccati_pass(game: LQGame, *, bound: bool = True, structure: str = "auto") -> RiccatiPass:
    """The bare recursion with the breakdown bound of every player from the same pass (the
    eigenvalues of the r x r matrices G'Z^i G the pass forms anyway). Raises like
    ``solve_riccati``; see ``RiccatiPass`` for what the bound means."""
    P, alpha, J, status, player, step, tmax, tmin, kernel = _run(game, structure, bound)
    _raise_status(game, status, player, step)
    return RiccatiPass(P, alpha, J, tmax, tmin, kernel)


def breakdown_bound(game: LQGame, *, structure: str = "auto") -> tuple[np.ndarray, np.ndarray]:
    """(theta_max [N], theta_min [N]) of the pass at the game's own thetas (``RiccatiPass``)."""
    p = riccati_pass(game, bound=True, structure=structure)
    return p.theta_max, p.theta_min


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
    riccati_pass(game, bound=True, structure="structured")
    from .ileq import warm_up_loop  # ileq imports this module

    warm_up_loop()
    return time.perf_counter() - t0
