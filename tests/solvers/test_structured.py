"""The structured Riccati kernel against the dense one and the CasADi route, and the breakdown
bound theta* of the backward pass against brute force.

Tolerances: structured vs dense 1e-10 relative (max|a - b| / max(1, max|b|)): the same recursion
in another order of operations, measured ~1e-15. Against IPOPT 1e-6 as in test_cross_check.py.
theta* vs eigenvalues of an independently computed value sequence: 1e-8 relative (the bound
skips a step only when a Cholesky factorization proves it inside, to 1e-11 relative).
"""

from __future__ import annotations

import numpy as np
import pytest

from riskgame.models.dynamics import joint_matrices, velocity_noise
from riskgame.solvers.lq_game import BreakdownError, LQGame, NonUniqueEquilibriumError, Strategy
from riskgame.solvers.random_games import random_game
from riskgame.solvers.riccati import (block_noise_factor, breakdown_bound, game_structure,
                                      riccati_gains, riccati_pass, solve_riccati)

TOL = 1e-10


def rel(a, b):
    return float(np.max(np.abs(np.asarray(a) - np.asarray(b))) / max(1.0, float(np.max(np.abs(b)))))


def _psd(rng, n, rank, scale):
    C = rng.standard_normal((n, rank))
    return scale * C @ C.T / rank


def structured_game(rng, K=3, T=12, theta=(-0.5, 0.5), time_varying=False, x0_cov=0.05,
                    w_rank=2, double_integrator=False, indefinite=False, w_scale=0.02):
    """K agents of 4 states and 2 controls each: block-diagonal A (random sparse 4 x 4 blocks, or
    the double integrator), player k's controls acting on agent k's block only, W block diagonal
    of rank ``w_rank`` per agent; dense coupled costs Q^i (PSD; with ``indefinite`` player 0's
    has a negative direction), R^ij small PSD, R^ii PD."""
    nb, mb = 4, 2
    n, M = nb * K, mb * K
    A = np.zeros((T, n, n))
    B = np.zeros((T, n, M))
    W = np.zeros((T, n, n))
    Ad, Bd = joint_matrices(K, 0.1)
    for k in range(K):
        s, c = slice(nb * k, nb * k + nb), slice(mb * k, mb * k + mb)
        if double_integrator:
            Ak, Bk = Ad[s, s], Bd[s, c]
        else:
            Ak = 0.9 * np.eye(nb) + 0.2 * rng.standard_normal((nb, nb)) * (rng.random((nb, nb)) < 0.5)
            Bk = rng.standard_normal((nb, mb)) * (rng.random((nb, mb)) < 0.6)
            Bk[0, 0] = Bk[1, 1] = 1.0  # every control acts
        Wk = _psd(rng, nb, w_rank, w_scale)
        for t in range(T):
            e = 0.02 * rng.standard_normal((nb, nb)) * (Ak != 0) if time_varying else 0.0
            A[t, s, s] = Ak + e
            B[t, s, c] = Bk
            W[t, s, s] = Wk * (1 + 0.3 * rng.random()) if time_varying else Wk
    Q = np.empty((K, T + 1, n, n))
    l = 0.3 * rng.standard_normal((K, T + 1, n))
    R = np.zeros((K, T, M, M))
    for i in range(K):
        base = _psd(rng, n, n // 2, 1.0) + 0.1 * np.eye(n)
        if indefinite and i == 0:
            v = W[0] @ rng.standard_normal(n)  # a direction the noise excites
            base = base - 3.0 * np.max(np.linalg.eigvalsh(base)) * np.outer(v, v) / (v @ v)
        Q[i] = base
        Q[i, T] = 2 * base
        for j in range(K):
            c = slice(mb * j, mb * j + mb)
            R[i, :, c, c] = (_psd(rng, mb, mb, 0.5) + 0.5 * np.eye(mb)) if i == j else _psd(rng, mb, mb, 0.05)
    th = rng.uniform(*theta, size=K)
    game = LQGame(A=A, B=B, W=W, Q=Q, l=l, R=R, theta=th, x0=rng.standard_normal(n),
                  x0_cov=_psd(rng, n, n, x0_cov) if x0_cov else np.zeros((n, n)), m=(mb,) * K)
    for _ in range(50):  # well posed at its thetas: shrink the noise until the dense kernel solves it
        try:
            solve_riccati(game, structure="dense")
            return game
        except BreakdownError:
            game = game.with_(W=0.3 * game.W, x0_cov=0.3 * game.x0_cov)
    raise AssertionError("no well-posed game")


def assert_same(a, b, tol=TOL):
    assert rel(a.strategy.P, b.strategy.P) < tol
    assert rel(a.strategy.alpha, b.strategy.alpha) < tol
    assert rel(a.x_mean, b.x_mean) < tol
    assert rel(a.risk_cost, b.risk_cost) < tol


# -- structure detection -------------------------------------------------------------------------

def test_planner_dynamics_are_detected_as_structured():
    K, T = 5, 7
    A, B = joint_matrices(K, 0.1)
    W = velocity_noise(K, 0.1, 1.0, 0.5)
    game = LQGame(A=np.broadcast_to(A, (T,) + A.shape), B=np.broadcast_to(B, (T,) + B.shape),
                  W=np.broadcast_to(W, (T,) + W.shape), Q=np.broadcast_to(np.eye(4 * K), (K, T + 1, 4 * K, 4 * K)),
                  l=np.zeros((K, T + 1, 4 * K)), R=np.broadcast_to(np.eye(2 * K), (K, T, 2 * K, 2 * K)),
                  theta=np.zeros(K), x0=np.zeros(4 * K), x0_cov=np.zeros((4 * K, 4 * K)), m=(2,) * K)
    s = game_structure(game)
    # double integrator: 6 nonzeros in A and 4 in B per agent
    assert s.rows.size == 10 * K and s.fill == pytest.approx(10 * K / (4 * K * 6 * K))
    # the noise factor is block diagonal, rank 2 per agent, and reproduces W
    assert s.G.shape == (T, 4 * K, 2 * K)
    np.testing.assert_allclose(np.einsum("tab,tcb->tac", s.G, s.G), game.W, atol=1e-15)
    for c in range(2 * K):
        rows = s.g_rows[s.g_ptr[c]:s.g_ptr[c + 1]]
        assert rows.min() // 4 == rows.max() // 4  # one agent per column
    assert solve_riccati(game).info["kernel"] == "structured"


def test_dense_games_keep_the_dense_kernel(rng):
    game = random_game(rng, N=3, n=9, m=2, T=6)
    assert game_structure(game).fill == 1.0
    assert solve_riccati(game).info["kernel"] == "dense"
    small = random_game(rng, N=2, n=4, m=1, T=6)
    assert solve_riccati(small).info["kernel"] == "dense"  # below STRUCTURED_MIN_N
    with pytest.raises(ValueError, match="structure"):
        solve_riccati(small, structure="sparse")


def test_block_noise_factor_of_singular_and_time_varying_blocks(rng):
    game = structured_game(rng, K=3, T=5, time_varying=True, w_rank=1)
    G = block_noise_factor(game.W)
    assert G.shape == (5, 12, 3)
    np.testing.assert_allclose(np.einsum("tab,tcb->tac", G, G), game.W, atol=1e-15)


# -- structured vs dense -------------------------------------------------------------------------

@pytest.mark.parametrize("seed", range(12))
def test_structured_equals_dense_on_random_structured_games(seed):
    rng = np.random.default_rng(500 + seed)
    game = structured_game(rng, K=2 + seed % 4, T=int(rng.integers(3, 25)), time_varying=bool(seed % 2),
                           x0_cov=0.05 if seed % 3 else 0.0, w_rank=1 + seed % 4,
                           double_integrator=seed % 5 == 0)
    if seed % 4 == 0:
        game = game.with_theta(np.r_[0.0, game.theta[1:]])  # a risk-neutral player
    dense = solve_riccati(game, structure="dense")
    struct = solve_riccati(game, structure="structured")
    assert struct.info["kernel"] == "structured" and dense.info["kernel"] == "dense"
    assert_same(struct, dense)
    P, a, J = riccati_gains(game, structure="structured")
    assert rel(P, dense.strategy.P) < TOL and rel(J, dense.risk_cost) < TOL


@pytest.mark.parametrize("seed", range(6))
def test_structured_kernel_is_exact_on_dense_games(seed):
    """With full patterns the structured kernel is a dense pass: it solves any lq_game/1 file."""
    rng = np.random.default_rng(900 + seed)
    game = random_game(rng, N=2 + seed % 3, n=int(rng.integers(2, 9)), m=(1, 2, 1, 2)[: 2 + seed % 3],
                       T=int(rng.integers(2, 15)), theta_range=(-2.0, 2.0), singular_W=bool(seed % 2),
                       time_varying=seed >= 3)
    assert_same(solve_riccati(game, structure="structured"), solve_riccati(game, structure="dense"))


def test_both_kernels_report_the_same_breakdown(rng):
    game = structured_game(rng, K=3, T=10, theta=(0.1, 0.2), w_scale=0.02)
    theta = game.theta.copy()
    theta[1] = 1e4
    bad = game.with_theta(theta)
    errors = []
    for structure in ("dense", "structured"):
        with pytest.raises(BreakdownError) as err:
            solve_riccati(bad, structure=structure)
        errors.append((err.value.player, err.value.step))
    assert errors[0] == errors[1] == (1, game.T - 1)


def test_structured_kernel_reports_a_singular_coupled_system(rng):
    game = structured_game(rng, K=2, T=4)
    B, R = game.B.copy(), game.R.copy()
    B[:, :, 2:4] = 0.0  # player 2 cannot act ...
    R[1, :, 2:4, 2:4] = 1e-300 * np.eye(2)  # ... and does not pay for it: singular system
    with pytest.raises(NonUniqueEquilibriumError) as err:
        solve_riccati(game.with_(B=B, R=R), structure="structured")
    assert err.value.step == game.T - 1


@pytest.mark.parametrize("seed", [0, 1, pytest.param(2, marks=pytest.mark.slow)])
def test_structured_equals_the_casadi_best_response(seed):
    """The independent route (IPOPT best responses iterated to a fixed point, test_cross_check.py)."""
    from riskgame.solvers.ibr import iterated_best_response

    rng = np.random.default_rng(700 + seed)
    game = structured_game(rng, K=2, T=3 + 2 * seed, theta=(-1.0, 1.0), double_integrator=seed == 0)
    ric = solve_riccati(game, structure="structured")
    init = Strategy(ric.strategy.P * (1 + 0.05 * rng.standard_normal(ric.strategy.P.shape)),
                    ric.strategy.alpha + 0.05 * rng.standard_normal(ric.strategy.alpha.shape))
    ibr = iterated_best_response(game, init=init)
    assert ibr.converged and ibr.iterations > 1
    assert_same(ibr, ric, tol=1e-6)


# -- the breakdown bound -------------------------------------------------------------------------

def numpy_value_sequence(g: LQGame):
    """The recursion (contracts/lq_game.md) in plain numpy with the risk step written through the
    push-through identity Zt = Z (I - theta W Z)^-1 (not the kernels' factor form): the values
    Z^i_t of every player, [N, T+1, n, n], and Z^i_0 (for the x0 term)."""
    T, n, N = g.T, g.n, g.N
    Z = [g.Q[i, T].copy() for i in range(N)]
    z = [g.l[i, T].copy() for i in range(N)]
    out = np.empty((N, T + 1, n, n))
    for i in range(N):
        out[i, T] = Z[i]
    for t in reversed(range(T)):
        Zt, zt = [], []
        for i in range(N):
            S = np.eye(n) - g.theta[i] * g.W[t] @ Z[i]
            Zt.append(np.linalg.solve(S.T, Z[i].T).T)
            zt.append(np.linalg.solve(np.eye(n) - g.theta[i] * Z[i] @ g.W[t], z[i]))
        S = np.zeros((g.M, g.M))
        rhs = np.zeros((g.M, n + 1))
        for i in range(N):
            s = g.sl(i)
            BZ = g.B[t][:, s].T @ Zt[i]
            S[s] = BZ @ g.B[t]
            S[s, s] += g.R[i, t][s, s]
            rhs[s, :n] = BZ @ g.A[t]
            rhs[s, n] = g.B[t][:, s].T @ zt[i]
        X = np.linalg.solve(S, rhs)
        P, a = X[:, :n], X[:, n]
        F = g.A[t] - g.B[t] @ P
        for i in range(N):
            Ri = g.R[i, t]
            Z[i] = g.Q[i, t] + P.T @ Ri @ P + F.T @ Zt[i] @ F
            Z[i] = 0.5 * (Z[i] + Z[i].T)
            z[i] = g.l[i, t] + P.T @ Ri @ a + F.T @ (zt[i] + Zt[i] @ (-g.B[t] @ a))
            out[i, t] = Z[i]
    return out


def brute_force_bound(g: LQGame):
    """theta_max, theta_min from the eigenvalues of G_t' Z^i_{t+1} G_t over every step (G_t from
    numpy's eigh of W_t) and of L0' Z^i_0 L0 for the initial-state covariance."""
    Z = numpy_value_sequence(g)

    def factor(W):
        lam, V = np.linalg.eigh(W)
        keep = lam > 1e-12 * max(lam.max(), 1e-300)
        return V[:, keep] * np.sqrt(lam[keep])

    tmax, tmin = np.full(g.N, np.inf), np.full(g.N, -np.inf)
    for i in range(g.N):
        lams = [np.linalg.eigvalsh(factor(g.W[t]).T @ Z[i, t + 1] @ factor(g.W[t])) for t in range(g.T)]
        if np.any(g.x0_cov):
            L0 = factor(g.x0_cov)
            lams.append(np.linalg.eigvalsh(L0.T @ Z[i, 0] @ L0))
        lam = np.concatenate(lams)
        scale = np.max(np.abs(lam))
        if lam.max() > 0:
            tmax[i] = 1 / lam.max()
        if lam.min() < -1e-11 * scale:
            tmin[i] = 1 / lam.min()
    return tmax, tmin


@pytest.mark.parametrize("seed", range(10))
def test_theta_star_equals_the_brute_force_bound(seed):
    rng = np.random.default_rng(300 + seed)
    if seed < 6:
        game = structured_game(rng, K=2 + seed % 3, T=int(rng.integers(3, 20)), time_varying=bool(seed % 2),
                               x0_cov=0.05 if seed % 3 else 0.0, w_rank=1 + seed % 3,
                               indefinite=seed >= 3, theta=(-0.2, 0.2))
        structures = ("structured", "dense")
    else:
        game = random_game(rng, N=2 + seed % 2, n=int(rng.integers(3, 8)), m=2, T=int(rng.integers(3, 15)),
                           theta_range=(-1.0, 1.0), singular_W=bool(seed % 2))
        structures = ("dense", "structured")
    tmax, tmin = brute_force_bound(game)
    assert np.all(tmax > 0) and np.all(tmin < 0)
    if seed >= 3 and seed < 6:
        assert np.isfinite(tmin[0])  # the indefinite player has a risk-seeking bound
    for structure in structures:
        p = riccati_pass(game, bound=True, structure=structure)
        np.testing.assert_allclose(p.theta_max, tmax, rtol=1e-8)
        np.testing.assert_allclose(p.theta_min, tmin, rtol=1e-8)
        # the pass is finite, so every player is strictly inside its own bound
        assert np.all(game.theta < p.theta_max) and np.all(game.theta > p.theta_min)
    # the bound comes with the same gains as the plain pass
    np.testing.assert_allclose(riccati_pass(game).P, riccati_gains(game)[0], rtol=1e-12, atol=1e-14)
    b = breakdown_bound(game)
    np.testing.assert_allclose(b[0], tmax, rtol=1e-8)


def test_without_noise_there_is_no_bound(rng):
    game = structured_game(rng, K=2, T=5, x0_cov=0.0)
    p = riccati_pass(game.with_(W=np.zeros_like(game.W)), bound=True)
    assert np.all(np.isinf(p.theta_max)) and np.all(p.theta_max > 0) and np.all(np.isneginf(p.theta_min))
    assert np.all(np.isnan(riccati_pass(game, bound=False).theta_max))


def _finite(game, i, th, *, breakdown_only=False):
    """The pass at theta_i = th, or None when it breaks down (player i); at the breakdown point
    itself (within rounding) the coupled system may be singular first: also None, unless
    ``breakdown_only``."""
    theta = game.theta.copy()
    theta[i] = th
    try:
        return riccati_pass(game.with_theta(theta), bound=True)
    except BreakdownError as exc:
        assert exc.player == i
        return None
    except NonUniqueEquilibriumError:
        if breakdown_only:
            raise
        return None


@pytest.mark.parametrize("seed", range(4))
def test_recursion_is_finite_just_inside_the_fixed_point_bound_and_breaks_down_just_outside(seed):
    """theta*_i depends on theta_i (through Z); the true breakdown of player i is the fixed point
    theta_i = theta*_i(theta_i), found here by bisection on 'the pass is finite'. Just inside it
    the pass is finite and its own bound has closed onto it; just outside it breaks down."""
    rng = np.random.default_rng(40 + seed)
    game = structured_game(rng, K=2 + seed % 2, T=15, theta=(0.0, 0.3), double_integrator=seed % 2 == 1,
                           x0_cov=0.02 if seed % 2 else 0.0, w_scale=0.5)
    i = seed % game.N
    lo = 0.0
    hi = float(_finite(game, i, 0.0).theta_max[i])  # the bound of the neutral pass
    while _finite(game, i, hi) is not None:  # risk aversion may also relax it: widen
        lo, hi = hi, 2 * hi
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if _finite(game, i, mid) is None:
            hi = mid
        else:
            lo = mid
        if hi - lo <= 1e-13 * hi:
            break
    theta_b = hi
    inside = _finite(game, i, theta_b * (1 - 1e-7))
    assert inside is not None and _finite(game, i, theta_b * (1 + 1e-7), breakdown_only=True) is None
    # the margin of a pass is positive and closes onto the fixed point
    assert theta_b * (1 - 1e-7) < inside.theta_max[i] <= theta_b * (1 + 1e-4)
    far = _finite(game, i, 0.5 * theta_b)
    assert far.theta_max[i] > 0.5 * theta_b


def test_the_planners_iterative_solve_is_the_same_with_either_kernel(monkeypatch):
    """A planner game (ego merging among 3 humans, planner/game_builder.py): the iterative LEQ
    solve takes the structured kernel by default and gives the dense kernel's plan."""
    from riskgame.models.road import RoadModel
    from riskgame.models.scene import VehicleState, WorldState
    from riskgame.planner.game_builder import build_game
    from riskgame.solvers import riccati
    from riskgame.solvers.ileq import solve_ileq

    road = RoadModel(lane_y=(-1.6, 1.6), lane_width=3.2, ramp_y=-4.8, ramp_end_x=250.0, speed_limit=30.0)
    cars = [("ego", (100.0, -4.8, 22.0)), ("h1", (108.0, -1.6, 26.0)), ("h2", (80.0, 1.6, 28.0)),
            ("h3", (130.0, -1.6, 24.0))]
    ws = WorldState("default", 0, 0.0, 0.1, tuple(
        VehicleState(v, "ego" if v == "ego" else "human", *s, heading=0.0) for v, s in cars))
    spec = build_game(ws, "ego", road, {"h1": 0.5, "h2": -1.0, "h3": 1.0}, 0.0, horizon=30, dt=0.1,
                      radius_m=80.0, max_humans=3, target_lane=0, v_ref=25.0, accel_std=0.5,
                      lat_accel_std=0.1)
    lq = spec.game.lq_approximation(spec.game.rollout(np.zeros((30, 8)))[0], spec.game.theta)
    assert solve_riccati(lq).info["kernel"] == "structured"
    structured = solve_ileq(spec.game)
    monkeypatch.setattr(riccati, "STRUCTURED_MIN_N", 10 ** 9)
    assert solve_riccati(lq).info["kernel"] == "dense"
    dense = solve_ileq(spec.game)
    # the same iterations (converged or not: the game now clamps its bounds) and the same plan
    assert structured.iterations == dense.iterations > 0 and structured.converged == dense.converged
    assert rel(structured.X, dense.X) < 1e-9 and rel(structured.U, dense.U) < 1e-9
