"""The compiled pieces of the fused structured Riccati pass (solvers/_kernels.py) against
independent routes, and the fused pass against the dense kernel on planner-sized games.

Tolerances: eigenvalue extremes vs LAPACK eigvalsh 1e-12 relative (the skip rule proves a step
inside to 1e-11 of its scale, and a step that is not skipped is settled by eigvalsh itself);
Cholesky vs numpy 1e-13; structured vs dense 1e-10 relative (max|a - b| / max(1, max|b|)), as in
test_structured.py (the fastmath reassociation of the structured kernel measured ~1e-15).
"""

from __future__ import annotations

import numpy as np
import pytest

from riskgame.solvers import _kernels as K
from riskgame.solvers.random_games import planner_structured_game
from riskgame.solvers.riccati import cached_structure, game_structure, riccati_pass, solve_riccati

TOL = 1e-10


def rel(a, b):
    return float(np.max(np.abs(np.asarray(a) - np.asarray(b))) / max(1.0, float(np.max(np.abs(b)))))


def _sym_stack(rng, T, r, kind):
    X = rng.standard_normal((T, r, r))
    H = X @ np.swapaxes(X, 1, 2) / r  # PSD
    if kind == "indefinite":
        H = H - 0.6 * np.eye(r)
    elif kind == "dominant":  # diagonally dominant: the Gershgorin discs decide most steps
        H = 0.01 * (X + np.swapaxes(X, 1, 2)) + np.eye(r) * rng.uniform(0.5, 2.0, size=(T, 1, 1))
    elif kind == "repeated":  # the same matrix at every step: every step after the first is skipped
        H = np.broadcast_to(H[:1], H.shape).copy()
    return H * rng.uniform(0.5, 1.5, size=(T, 1, 1))


@pytest.mark.parametrize("kind", ["psd", "indefinite", "dominant", "repeated"])
@pytest.mark.parametrize("seed", range(3))
def test_extreme_eigenvalues_equal_eigvalsh(kind, seed):
    rng = np.random.default_rng(900 + seed)
    r, T = 3 + 4 * seed, 40
    Hs = _sym_stack(rng, T, r, kind)
    w = np.linalg.eigvalsh(Hs)
    hi, lo = K._extreme_eigs(Hs, T, np.empty((r, r)), np.zeros((r, r)))
    scale = np.max(np.abs(w))
    # exact: the largest eigenvalue, and the smallest where it is negative (a positive smallest
    # eigenvalue is only proven positive: the bound needs no more)
    assert abs(hi - w[:, -1].max()) <= 1e-12 * scale
    assert abs(min(lo, 0.0) - min(w[:, 0].min(), 0.0)) <= 1e-11 * scale and lo >= w[:, 0].min() - 1e-12 * scale
    # a prefix of the steps (a pass that broke down after `count` steps)
    hi5, lo5 = K._extreme_eigs(Hs, 5, np.empty((r, r)), np.zeros((r, r)))
    assert abs(hi5 - w[:5, -1].max()) <= 1e-12 * scale
    assert abs(min(lo5, 0.0) - min(w[:5, 0].min(), 0.0)) <= 1e-11 * scale


def test_gershgorin_discs_bound_the_spectrum(rng):
    for _ in range(20):
        H = _sym_stack(rng, 1, 6, "indefinite")[0]
        up, down = K._gershgorin(H)
        w = np.linalg.eigvalsh(H)
        assert up >= w[-1] - 1e-14 and down <= w[0] + 1e-14


def test_row_cholesky_equals_numpy_and_rejects_indefinite_and_nan(rng):
    for r in (1, 4, 16):
        S = _sym_stack(rng, 1, r, "psd")[0] + 0.1 * np.eye(r)
        L = np.full((r, r), np.nan)  # every entry written, the upper triangle zeroed
        assert K._cholesky_rows(S, L)
        np.testing.assert_allclose(L, np.linalg.cholesky(S), rtol=1e-13, atol=1e-13)
        L2 = np.zeros((r, r))
        assert K._cholesky(S, L2)
        np.testing.assert_allclose(L, L2, rtol=1e-13, atol=1e-13)
    S = np.eye(3)
    S[2, 2] = -1e-3
    assert not K._cholesky_rows(S, np.zeros((3, 3)))
    S = np.eye(3)
    S[1, 1] = np.nan
    assert not K._cholesky_rows(S, np.zeros((3, 3)))


def _compressed(G):
    """(ptr, rows, values) of the columns of G [n, r] (the layout of ``GameStructure``)."""
    cols, rows = np.nonzero(G.T)
    ptr = np.zeros(G.shape[1] + 1, dtype=np.int64)
    np.cumsum(np.bincount(cols, minlength=G.shape[1]), out=ptr[1:])
    return ptr, rows.astype(np.int64), np.ascontiguousarray(G[rows, cols])


@pytest.mark.parametrize("seed", range(6))
def test_structured_risk_step_in_place_equals_the_dense_risk_step(seed):
    """``_noise_quadratic`` + ``_risk_structured`` (in place on Z, z) against ``_risk_adjust``
    (the dense kernel's one-step identity, its own buffers) on block-sparse noise factors with
    empty columns, for risk-averse, risk-seeking and neutral theta; 1e-12 relative."""
    rng = np.random.default_rng(1300 + seed)
    n, r = 4 * (2 + seed % 3), 2 * (2 + seed % 3)
    G = np.zeros((n, r))
    for c in range(r):  # two nonzero rows per column inside one agent's block, as the planner's
        k = 4 * (c // 2)
        G[k + 2:k + 4, c] = rng.standard_normal(2)
    if seed % 2:
        G[:, r - 1] = 0.0  # an empty column
    gp, gi, gv = _compressed(G)
    X = rng.standard_normal((n, n))
    Z = X @ X.T / n + 0.1 * np.eye(n)
    z = rng.standard_normal(n)
    lam = np.linalg.eigvalsh(G.T @ Z @ G).max()
    for theta in (0.5 / lam, -2.0 / lam, 0.0):
        Zt, zt = np.empty((n, n)), np.empty(n)
        c_ref, ok_ref = K._risk_adjust(Z, z, G, theta, Zt, zt, np.empty((n, r)), np.empty((r, r)),
                                       np.zeros((r, r)), np.empty((r, n + 1)), np.empty(r))
        Zs, zs = Z.copy(), z.copy()
        Ut, H = np.empty((r, n)), np.empty((r, r))
        K._noise_quadratic(Zs, G, gp, gi, gv, Ut, H)
        np.testing.assert_allclose(H, G.T @ Z @ G, rtol=1e-13, atol=1e-13)
        assert np.array_equal(H, H.T)
        np.testing.assert_allclose(Ut, G.T @ Z, rtol=1e-13, atol=1e-13)
        c, ok = K._risk_structured(Zs, zs, gp, gi, gv, theta, H, np.empty((r, r)), np.zeros((r, r)), Ut,
                                   np.empty(r), np.empty((n, n)))
        assert ok and ok_ref
        assert rel(Zs, Zt) < 1e-12 and rel(zs, zt) < 1e-12 and abs(c - c_ref) <= 1e-12 * max(1.0, abs(c_ref))
        np.testing.assert_allclose(H, G.T @ Z @ G, rtol=1e-13, atol=1e-13)  # H is read only
        if theta == 0.0:
            assert np.array_equal(Zs, Z) and np.array_equal(zs, z)  # neutral: Zt = Z exactly


def test_structured_risk_step_reports_breakdown_and_leaves_the_value_alone(rng):
    n, r = 8, 4
    G = np.zeros((n, r))
    G[2:4, 0:2] = rng.standard_normal((2, 2))
    G[6:8, 2:4] = rng.standard_normal((2, 2))
    gp, gi, gv = _compressed(G)
    X = rng.standard_normal((n, n))
    Z = X @ X.T / n + 0.1 * np.eye(n)
    z = rng.standard_normal(n)
    lam = np.linalg.eigvalsh(G.T @ Z @ G)
    for theta in (1.001 / lam.max(), np.nan):  # just past the bound; NaN
        Zs, zs = Z.copy(), z.copy()
        Ut, H = np.empty((r, n)), np.empty((r, r))
        K._noise_quadratic(Zs, G, gp, gi, gv, Ut, H)
        c, ok = K._risk_structured(Zs, zs, gp, gi, gv, theta, H, np.empty((r, r)), np.zeros((r, r)), Ut,
                                   np.empty(r), np.empty((n, n)))
        assert not ok
        assert np.array_equal(Zs, Z) and np.array_equal(zs, z)
    c, ok = K._risk_structured(Z.copy(), z.copy(), gp, gi, gv, 0.999 / lam.max(), G.T @ Z @ G, np.empty((r, r)),
                               np.zeros((r, r)), G.T @ Z, np.empty(r), np.empty((n, n)))
    assert ok  # just inside


def test_constant_in_time(rng):
    X = np.tile(rng.standard_normal((5, 5)), (7, 1, 1))
    assert K.constant_in_time(X) and K.constant_in_time(X[:1])
    assert K.constant_in_time(np.asfortranarray(X))  # any memory layout
    Y = X.copy()
    Y[6, 4, 4] = np.nextafter(Y[6, 4, 4], np.inf)
    assert not K.constant_in_time(Y)
    Y = X.copy()
    Y[1, 0, 0] = -Y[1, 0, 0] if Y[1, 0, 0] else 1.0
    assert not K.constant_in_time(Y)


@pytest.mark.parametrize("N", [2, 5, 8])
def test_fused_structured_pass_equals_dense_on_planner_sized_games(N):
    """T = 50 as in benchmarks/bench_riccati.py; risk-averse, risk-seeking and neutral players
    (theta = 0 takes the kernel's neutral branch), with and without an initial covariance."""
    rng = np.random.default_rng(70 + N)
    theta = np.linspace(-0.2, 0.2, N)
    theta[N // 2] = 0.0
    for x0_cov in (0.0, 0.01):
        game = planner_structured_game(rng, N, 50, theta, x0_cov=x0_cov)
        s = solve_riccati(game, structure="structured", with_bound=True)
        d = solve_riccati(game, structure="dense")
        assert s.info["kernel"] == "structured" and d.info["kernel"] == "dense"
        for a, b in ((s.strategy.P, d.strategy.P), (s.strategy.alpha, d.strategy.alpha),
                     (s.x_mean, d.x_mean), (s.risk_cost, d.risk_cost)):
            assert rel(a, b) < TOL
        # the bound of the same pass against the dense-pattern pass (no structure used)
        p = riccati_pass(game, bound=True, structure="dense")
        np.testing.assert_allclose(s.info["theta_max"], p.theta_max, rtol=1e-8)
        np.testing.assert_allclose(s.info["theta_min"], p.theta_min, rtol=1e-8)
        assert np.all(game.theta < p.theta_max) and np.all(game.theta > p.theta_min)


def test_structure_cache_tells_time_varying_dynamics_apart(rng):
    """Two games with the same first step of A but a different later step: the cache (keyed on
    the first step of time-invariant dynamics) must give each its own structure."""
    const = planner_structured_game(rng, 3, 12, [0.1, -0.1, 0.0])
    varying = planner_structured_game(rng, 3, 12, [0.1, -0.1, 0.0], time_varying_step=7)
    s_const, s_var = cached_structure(const), cached_structure(varying)
    np.testing.assert_array_equal(s_var.values, game_structure(varying).values)
    assert not np.array_equal(s_const.values, s_var.values)
    assert rel(solve_riccati(varying, structure="structured").strategy.P,
               solve_riccati(varying, structure="dense").strategy.P) < TOL
