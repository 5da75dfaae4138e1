"""Compiled (numba) kernels of the LEQ game recursions.

Small dense linear algebra is written out by hand (Cholesky, LU with partial pivoting) so that a
failure is a status code rather than an exception inside compiled code, and so that the tiny
matrices of a game step (n, M <= ~30) do not pay LAPACK call overhead.

Status codes returned by the kernels: 0 ok, 1 breakdown (player, step), 2 singular coupled gain
system (step). Step -1 is the initial-state covariance (x0_cov) term.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from riskgame.models._cost_kernels import _fmax, _fmin  # NaN-propagating scalar max/min, one definition

OK, BREAKDOWN, SINGULAR = 0, 1, 2


@njit(cache=True)
def constant_in_time(X):
    """True when every X[t] equals X[0] (X [T, ...]; stops at the first difference, allocates
    nothing: the per-call structure lookup of ``riccati.cached_structure``)."""
    T = X.shape[0]
    if T <= 1:
        return True
    F = X.reshape((T, -1)) if X.flags.c_contiguous else np.ascontiguousarray(X).reshape((T, -1))
    k = F.shape[1]
    x0 = F[0]
    for t in range(1, T):
        ft = F[t]
        diff = 0
        for j in range(k):  # no early exit inside a step: the loop vectorises
            diff += ft[j] != x0[j]
        if diff:
            return False
    return True


@njit(cache=True, inline="always")
def _mm(a, b):
    """a b for small dense matrices (loops beat BLAS dispatch at these sizes)."""
    p, q = a.shape
    r = b.shape[1]
    out = np.zeros((p, r))
    for i in range(p):
        for k in range(q):
            aik = a[i, k]
            if aik != 0.0:
                for j in range(r):
                    out[i, j] += aik * b[k, j]
    return out


@njit(cache=True, inline="always")
def _tm(a, b):
    """a' b."""
    q, p = a.shape
    r = b.shape[1]
    out = np.zeros((p, r))
    for k in range(q):
        for i in range(p):
            aki = a[k, i]
            if aki != 0.0:
                for j in range(r):
                    out[i, j] += aki * b[k, j]
    return out


@njit(cache=True, inline="always")
def _mv(a, v):
    """a v."""
    p, q = a.shape
    out = np.zeros(p)
    for i in range(p):
        s = 0.0
        for k in range(q):
            s += a[i, k] * v[k]
        out[i] = s
    return out


@njit(cache=True, inline="always")
def _tv(a, v):
    """a' v."""
    q, p = a.shape
    out = np.zeros(p)
    for k in range(q):
        vk = v[k]
        if vk != 0.0:
            for i in range(p):
                out[i] += a[k, i] * vk
    return out


@njit(cache=True, inline="always")
def _dot(a, b):
    s = 0.0
    for k in range(a.shape[0]):
        s += a[k] * b[k]
    return s


@njit(cache=True)
def _cholesky(S, L):
    """Lower Cholesky factor of symmetric S into L; returns False if S is not positive definite."""
    r = S.shape[0]
    scale = 0.0
    for k in range(r):
        scale = max(scale, abs(S[k, k]))
    tiny = 1e-13 * max(scale, 1.0)
    for j in range(r):
        d = S[j, j]
        for k in range(j):
            d -= L[j, k] * L[j, k]
        if not d > tiny:  # also catches NaN
            return False
        L[j, j] = np.sqrt(d)
        for i in range(j + 1, r):
            s = S[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / L[j, j]
        for i in range(j):
            L[i, j] = 0.0
    return True


@njit(cache=True)
def _lu_solve(S, Bm, rtol):
    """Solve S X = Bm by LU with partial pivoting; returns (X, ok). ok is False when a pivot is
    below ``rtol`` times the largest entry of S (numerically singular)."""
    M = S.shape[0]
    a = S.copy()
    X = Bm.copy()
    k = X.shape[1]
    big = 0.0
    for i in range(M):
        for j in range(M):
            big = max(big, abs(a[i, j]))
    if not big > 0.0:
        return X, False
    for c in range(M):
        p = c
        for i in range(c + 1, M):
            if abs(a[i, c]) > abs(a[p, c]):
                p = i
        if not abs(a[p, c]) > rtol * big:
            return X, False
        if p != c:
            for j in range(M):
                tmp = a[c, j]
                a[c, j] = a[p, j]
                a[p, j] = tmp
            for j in range(k):
                tmp = X[c, j]
                X[c, j] = X[p, j]
                X[p, j] = tmp
        for i in range(c + 1, M):
            f = a[i, c] / a[c, c]
            if f != 0.0:
                for j in range(c + 1, M):
                    a[i, j] -= f * a[c, j]
                for j in range(k):
                    X[i, j] -= f * X[c, j]
    for c in range(M - 1, -1, -1):
        for j in range(k):
            s = X[c, j]
            for i in range(c + 1, M):
                s -= a[c, i] * X[i, j]
            X[c, j] = s / a[c, c]
    return X, True


@njit(cache=True)
def _chol_solve_inplace(L, X):
    """Solve (L L') Y = X, overwriting X ([r, k]) with Y."""
    r, k = X.shape
    for c in range(k):
        for i in range(r):
            s = X[i, c]
            for j in range(i):
                s -= L[i, j] * X[j, c]
            X[i, c] = s / L[i, i]
        for i in range(r - 1, -1, -1):
            s = X[i, c]
            for j in range(i + 1, r):
                s -= L[j, i] * X[j, c]
            X[i, c] = s / L[i, i]


@njit(cache=True)
def _risk_adjust(Z, z, G, theta, Zt, zt, ZG, S, L, X, g):
    """One risk-sensitive Gaussian step (contracts/lq_game.md; Wang et al. 2020, Lemma 4.1).

    For y = mu + G xi, xi ~ N(0, I_r):
    (1/theta) log E exp(theta (1/2 y'Zy + z'y)) = 1/2 mu'Zt mu + zt'mu + c, with
    S = I - theta G'ZG, Zt = Z + theta ZG S^-1 G'Z, zt = z + theta ZG S^-1 G'z and
    c = (theta/2) z'G S^-1 G'z - (1/(2 theta)) log det S  (-> 1/2 tr(G'ZG) as theta -> 0).

    Writes Zt [n,n] and zt [n]; ZG [n,r], S, L [r,r], X [r,n+1], g [r] are work buffers.
    Returns (c, ok); ok is False when S is not positive definite (neurotic breakdown).
    """
    n, r = G.shape
    Zt[:, :] = Z
    zt[:] = z
    if r == 0:
        return 0.0, True
    for a in range(n):
        for b in range(r):
            s = 0.0
            for k in range(n):
                s += Z[a, k] * G[k, b]
            ZG[a, b] = s
    for a in range(r):
        for b in range(a, r):
            s = 0.0
            for k in range(n):
                s += G[k, a] * ZG[k, b]
            S[a, b] = -theta * s
            S[b, a] = -theta * s
        S[a, a] += 1.0
    if theta == 0.0:
        c = 0.0
        for a in range(r):
            for k in range(n):
                c += 0.5 * G[k, a] * ZG[k, a]
        return c, True
    if not _cholesky(S, L):
        return 0.0, False
    for a in range(r):
        s = 0.0
        for k in range(n):
            X[a, k] = ZG[k, a]
            s += G[k, a] * z[k]
        g[a] = s
        X[a, n] = s
    _chol_solve_inplace(L, X)  # X = S^-1 [G'Z, G'z]
    for a in range(n):
        for b in range(a, n):
            s = 0.0
            for k in range(r):
                s += ZG[a, k] * X[k, b]
            v = 0.5 * (Zt[a, b] + Zt[b, a]) + theta * s
            Zt[a, b] = v
            Zt[b, a] = v
        s = 0.0
        for k in range(r):
            s += ZG[a, k] * X[k, n]
        zt[a] += theta * s
    quad = 0.0
    logdet = 0.0
    for a in range(r):
        quad += g[a] * X[a, n]
        logdet += 2.0 * np.log(L[a, a])
    return 0.5 * theta * quad - logdet / (2.0 * theta), True


@njit(cache=True)
def _risk_adjust_blas(Z, z, G, theta, Zt, zt, L):
    """``_risk_adjust`` with BLAS products (large n); the same identity, the same outputs."""
    n, r = G.shape
    if r == 0:
        Zt[:, :] = Z
        zt[:] = z
        return 0.0, True
    GT = np.ascontiguousarray(G.T)
    ZG = Z @ G
    H = GT @ ZG
    if theta == 0.0:
        Zt[:, :] = Z
        zt[:] = z
        return 0.5 * np.trace(H), True
    S = -theta * H
    for a in range(r):
        S[a, a] += 1.0
    if not _cholesky(S, L):
        Zt[:, :] = Z
        zt[:] = z
        return 0.0, False
    X = np.empty((r, n + 1))
    X[:, :n] = ZG.T
    g = GT @ z
    X[:, n] = g
    _chol_solve_inplace(L, X)  # X = S^-1 [G'Z, G'z]
    Xn = np.ascontiguousarray(X[:, :n])
    Zn = Z + theta * (ZG @ Xn)
    Zt[:, :] = 0.5 * (Zn + Zn.T)
    zt[:] = z + theta * (ZG @ np.ascontiguousarray(X[:, n]))
    logdet = 0.0
    for a in range(r):
        logdet += 2.0 * np.log(L[a, a])
    return 0.5 * theta * (g @ X[:, n]) - logdet / (2.0 * theta), True


@njit(cache=True)
def riccati_kernel(A, B, G, Q, l, R, theta, offsets, x0, L0, rtol, blas):
    """Feedback Nash equilibrium of the LEQ game by the coupled risk-adjusted Riccati recursion.

    Wang et al. 2020, Lemma 4.1 (Basar & Olsder Cor. 6.1 at theta = 0); the recursion is written
    out in ``contracts/lq_game.md``. Shapes: A [T,n,n], B [T,n,M], G [T,n,r] (W_t = G_t G_t'),
    Q [N,T+1,n,n], l [N,T+1,n], R [N,T,M,M], theta [N], offsets [N+1], x0 [n], L0 [n,r0]
    (x0_cov = L0 L0'); ``blas``: use BLAS products for the O(n^3) terms (faster from n ~ 16 on;
    hand-written loops below). Returns (P [T,M,n], alpha [T,M], J [N], status, player, step); J
    is the exact risk criterion of the equilibrium (value function plus accumulated constants).
    """
    T, n, M = B.shape
    N = theta.shape[0]
    r = G.shape[2]
    P = np.zeros((T, M, n))
    alpha = np.zeros((T, M))
    J = np.zeros(N)
    Z = np.empty((N, n, n))
    zeta = np.empty((N, n))
    const = np.zeros(N)
    for i in range(N):
        Z[i] = Q[i, T]
        zeta[i] = l[i, T]
    Zt = np.empty((N, n, n))
    zt = np.empty((N, n))
    rw = max(r, L0.shape[1])
    ZG = np.empty((n, rw))
    Sr = np.empty((rw, rw))
    Lr = np.zeros((rw, rw))
    Xr = np.empty((rw, n + 1))
    gr = np.empty(rw)
    S = np.empty((M, M))
    rhs = np.empty((M, n + 1))
    BZ = np.empty((M, n))
    F = np.empty((n, n))
    beta = np.empty(n)
    ZF = np.empty((n, n))
    Zb = np.empty(n)
    RP = np.empty((M, n))
    Ra = np.empty(M)
    for t in range(T - 1, -1, -1):
        for i in range(N):
            if blas:
                c, ok = _risk_adjust_blas(Z[i], zeta[i], G[t], theta[i], Zt[i], zt[i], Lr[:r, :r])
            else:
                c, ok = _risk_adjust(Z[i], zeta[i], G[t], theta[i], Zt[i], zt[i],
                                     ZG[:, :r], Sr[:r, :r], Lr[:r, :r], Xr[:r], gr[:r])
            if not ok:
                return P, alpha, J, BREAKDOWN, i, t
            const[i] += c
        # coupled system (Wang et al. 2020, eq. for P and alpha): row block i is
        # B^i' Zt^i [B | A | zt^i] plus R^ii on the diagonal block
        if blas:
            BtT = np.ascontiguousarray(B[t].T)
            for i in range(N):
                a0, a1 = offsets[i], offsets[i + 1]
                BZ[a0:a1] = BtT[a0:a1] @ Zt[i]
                rhs[a0:a1, n] = BtT[a0:a1] @ zt[i]
            S[:, :] = BZ @ B[t]
            rhs[:, :n] = BZ @ A[t]
        else:
            for i in range(N):
                for a in range(offsets[i], offsets[i + 1]):
                    for k in range(n):
                        s = 0.0
                        for p in range(n):
                            s += B[t, p, a] * Zt[i, p, k]
                        BZ[a, k] = s
                    s = 0.0
                    for p in range(n):
                        s += B[t, p, a] * zt[i, p]
                    rhs[a, n] = s
            for a in range(M):
                for b in range(M):
                    s = 0.0
                    for k in range(n):
                        s += BZ[a, k] * B[t, k, b]
                    S[a, b] = s
                for b in range(n):
                    s = 0.0
                    for k in range(n):
                        s += BZ[a, k] * A[t, k, b]
                    rhs[a, b] = s
        for i in range(N):
            for a in range(offsets[i], offsets[i + 1]):
                for b in range(offsets[i], offsets[i + 1]):
                    S[a, b] += R[i, t, a, b]
        X, ok = _lu_solve(S, rhs, rtol)
        if not ok:
            return P, alpha, J, SINGULAR, -1, t
        for a in range(M):
            for b in range(n):
                P[t, a, b] = X[a, b]
            alpha[t, a] = X[a, n]
        # closed loop F = A - B P, beta = -B alpha
        for a in range(n):
            s = 0.0
            for k in range(M):
                s -= B[t, a, k] * alpha[t, k]
            beta[a] = s
            for b in range(n):
                s = A[t, a, b]
                for k in range(M):
                    s -= B[t, a, k] * P[t, k, b]
                F[a, b] = s
        for i in range(N):
            # value update: Z = Q + P'R^i P + F'Zt F, zeta = l + P'R^i alpha + F'(zt + Zt beta)
            for a in range(M):
                for b in range(n):
                    s = 0.0
                    for k in range(M):
                        s += R[i, t, a, k] * P[t, k, b]
                    RP[a, b] = s
                s = 0.0
                for k in range(M):
                    s += R[i, t, a, k] * alpha[t, k]
                Ra[a] = s
            if blas:
                Zb[:] = Zt[i] @ beta
                ZF[:, :] = Zt[i] @ F
                Zi = Q[i, t] + np.ascontiguousarray(P[t].T) @ RP + np.ascontiguousarray(F.T) @ ZF
                Z[i] = 0.5 * (Zi + Zi.T)
            else:
                for a in range(n):
                    s = 0.0
                    for k in range(n):
                        s += Zt[i, a, k] * beta[k]
                    Zb[a] = s
                    for b in range(n):
                        s = 0.0
                        for k in range(n):
                            s += Zt[i, a, k] * F[k, b]
                        ZF[a, b] = s
                for a in range(n):
                    for b in range(a, n):
                        s = Q[i, t, a, b]
                        for k in range(M):
                            s += P[t, k, a] * RP[k, b]
                        for k in range(n):
                            s += F[k, a] * ZF[k, b]
                        Z[i, a, b] = s
                        Z[i, b, a] = s
            cst = 0.0
            for a in range(n):
                s = l[i, t, a]
                for k in range(M):
                    s += P[t, k, a] * Ra[k]
                for k in range(n):
                    s += F[k, a] * (zt[i, k] + Zb[k])
                zeta[i, a] = s
                cst += 0.5 * beta[a] * Zb[a] + zt[i, a] * beta[a]
            for a in range(M):
                cst += 0.5 * alpha[t, a] * Ra[a]
            const[i] += cst
    r0 = L0.shape[1]
    for i in range(N):
        c, ok = _risk_adjust(Z[i], zeta[i], L0, theta[i], Zt[i], zt[i],
                             ZG[:, :r0], Sr[:r0, :r0], Lr[:r0, :r0], Xr[:r0], gr[:r0])
        if not ok:
            return P, alpha, J, BREAKDOWN, i, -1
        J[i] = 0.5 * _dot(x0, _mv(Zt[i], x0)) + _dot(zt[i], x0) + c + const[i]
    return P, alpha, J, OK, -1, -1


@njit(cache=True)
def evaluate_kernel(A, B, G, Q, l, R, theta, P, alpha, x0, L0):
    """Exact risk cost of every player under given affine strategies (policy evaluation).

    Backward recursion of the closed-loop value V^i_t(x) = 1/2 x'S x + s'x + c with
    x_{t+1} = F_t x_t + beta_t + w_t, F = A - B P, beta = -B alpha, each step taking the exact
    risk of the quadratic V^i_{t+1} under the Gaussian w_t (``_risk_adjust``).
    Returns (J [N], status, player, step).
    """
    T, n, M = B.shape
    N = theta.shape[0]
    r = G.shape[2]
    r0 = L0.shape[1]
    rw = max(r, r0)
    ZG = np.empty((n, rw))
    Sr = np.empty((rw, rw))
    Lr = np.zeros((rw, rw))
    Xr = np.empty((rw, n + 1))
    gr = np.empty(rw)
    St = np.empty((n, n))
    st = np.empty(n)
    J = np.zeros(N)
    for i in range(N):
        S = Q[i, T].copy()
        s = l[i, T].copy()
        c = 0.0
        for t in range(T - 1, -1, -1):
            ct, ok = _risk_adjust(S, s, G[t], theta[i], St, st,
                                  ZG[:, :r], Sr[:r, :r], Lr[:r, :r], Xr[:r], gr[:r])
            if not ok:
                return J, BREAKDOWN, i, t
            F = A[t] - _mm(B[t], P[t])
            beta = -_mv(B[t], alpha[t])
            Ri = R[i, t]
            RP = _mm(Ri, P[t])
            Ra = _mv(Ri, alpha[t])
            S = Q[i, t] + _tm(P[t], RP) + _tm(F, _mm(St, F))
            S = 0.5 * (S + S.T)
            Sb = _mv(St, beta)
            s = l[i, t] + _tv(P[t], Ra) + _tv(F, st + Sb)
            c += ct + 0.5 * _dot(alpha[t], Ra) + 0.5 * _dot(beta, Sb) + _dot(st, beta)
        c0, ok = _risk_adjust(S, s, L0, theta[i], St, st,
                              ZG[:, :r0], Sr[:r0, :r0], Lr[:r0, :r0], Xr[:r0], gr[:r0])
        if not ok:
            return J, BREAKDOWN, i, -1
        J[i] = 0.5 * _dot(x0, _mv(St, x0)) + _dot(st, x0) + c0 + c
    return J, OK, -1, -1


@njit(cache=True)
def rollout_kernel(A, B, P, alpha, x0):
    """Mean path under u = -P x - alpha with w = 0: X [T+1,n], U [T,M]."""
    T, n, M = B.shape
    X = np.empty((T + 1, n))
    U = np.empty((T, M))
    X[0] = x0
    for t in range(T):
        u = -_mv(P[t], X[t]) - alpha[t]
        U[t] = u
        X[t + 1] = _mv(A[t], X[t]) + _mv(B[t], u)
    return X, U


# -- the structured recursion --------------------------------------------------------------------
#
# The joint dynamics of the planner's games are block diagonal per agent: A, each player's B^j and
# the factor G of a block-diagonal W have a few nonzero rows per column (the double integrator:
# 1 or 2 in A and B, 4 or 2 in G). Their columns are passed in compressed-column form (ptr [p+1],
# rows [nnz], values [T, nnz]) so that every product with them is a handful of row operations
# ("axpy": y += a x over n contiguous entries), O(n^2) per player and step instead of O(n^3).
# The products with the dense gains P, and the risk update Zt = Z + theta V'V, remain cubic and go
# to BLAS in a few large calls. The kernels are exact for any matrices whose entries outside the
# given patterns are zero; with full patterns they are a dense pass.
#
# The structured kernels are compiled with the fastmath flags ``_FM``: reassociation (so that
# LLVM vectorises the short dot products of the Cholesky factorisation and the row sums) and FMA
# contraction. Not "nnan"/"ninf": the breakdown and pivot tests rely on comparisons with NaN.
# Measured effect on the results: ~1e-15 relative (tests/solvers/test_structured.py, 1e-10).
#
# Work per player and step (n states, M controls, r noise columns; nnz(.) nonzeros of a matrix):
# G'Z O(nnz(G) n); H = G'ZG O(n r^2) (BLAS); the Cholesky of I - theta H O(r^3); Vt = L^-1 G'Z
# O(r^2 n); Vt'Vt O(n^2 r) (BLAS); Zt = Z + theta Vt'Vt O(n^2); Phi'Zt, its transpose and
# Phi'Zt Phi O(nnz(Phi) n + n (n + M)); per step, for all players: the coupled system O(M^3 +
# M^2 n), GP O(N M^2 n) and Y2 = P'[E^i]_i O(N n^2 M) (BLAS), Z^i and zeta^i O(N (n^2 + n M)).
# No product with A, B or G is cubic in n; what is cubic is the dense part of the recursion (the
# risk step's r-dimensional terms and the products with the dense gains P).
#
# Where the time goes (8 players x 4 states: n = 32, M = 16, r = 16, T = 50; 2.7-2.8 ms best on
# the shared 2-core machine, an rdtsc-instrumented copy of the kernel): G'Z and H 0.32 ms, the
# risk step (Cholesky 0.24, Vt 0.27, Vt'Vt 0.23, Zt 0.10) 0.83, Phi'Zt 0.22, its transpose and
# Phi'zt 0.29, Phi'Zt Phi 0.20; per step, the coupled system 0.17, GP 0.17, E 0.06, Y2 0.18, the
# Z^i rows 0.35 (of which ~0.1 streaming Q from memory), zeta^i 0.11. No part dominates. E^i'P
# read down the columns of Y2 instead of a second BLAS product: 0.94-0.99 of the time, same bits.
# Measured slower or no faster (kept out; old / new in one process, interleaved): H from the
# nonzeros of G by gathers (x1.25 for G'Z and H) or by row operations on the needed columns of
# G'Z (x1.0); the Cholesky and the forward substitution as one right-looking elimination of
# [S | G'Z | G'z] (x1.2 for the two); the forward substitution four rows at a time, the Cholesky
# with reciprocal pivots (x1.0); Phi'Zt Phi by gathers from padded columns (x1.9 for the three
# sandwich pieces), Zt Phi by a BLAS product with dense Phi (x1.5), Zt Phi written by columns or
# transposed in 8 x 8 tiles (x1.5-1.6); Q^i + A'Zt A written straight into Z^i (x1.1 overall);
# software prefetch of Q^i_t, R^i_t (x1.0); all players in one pass with the players innermost
# (every matrix [a, b*N + i], so that each scalar operation is one vector over the players:
# x1.75 even with N fixed at 8, as numba leaves the short per-player loops unvectorised);
# earlier: sums over the nonzeros of G and Phi as scalar gathers instead of the transpose and
# BLAS (x1.5), 2-D indexing instead of row views, a shared inlined or called row-combine helper
# (x1.3-1.5), fused while-loops over pairs of nonzeros (x1.3-1.7), one BLAS call for the H of
# all players, an up-looking Cholesky; neutral: error_model="numpy", one-pass rows for columns
# with two nonzeros (<= 5 %, within the machine's noise).

_FM = {"reassoc", "contract"}


@njit(cache=True, inline="always")
def _axpy(v, x, y):
    """y += v x for 1-D views (a helper of its own lets LLVM vectorize the loop)."""
    for b in range(y.shape[0]):
        y[b] += v * x[b]


@njit(cache=True, fastmath=_FM)
def _cholesky_rows(S, L):
    """``_cholesky`` (same tiny-pivot rule, False when S is not positive definite, NaN included)
    with the inner products over contiguous rows of L, so that they vectorise."""
    r = S.shape[0]
    scale = 0.0
    for k in range(r):
        scale = max(scale, abs(S[k, k]))
    tiny = 1e-13 * max(scale, 1.0)
    for j in range(r):
        Lj = L[j]
        d = S[j, j]
        for k in range(j):
            d -= Lj[k] * Lj[k]
        if not d > tiny:  # also catches NaN
            return False
        dj = np.sqrt(d)
        Lj[j] = dj
        for k in range(j + 1, r):
            Lj[k] = 0.0
        for i in range(j + 1, r):
            Li = L[i]
            s = S[i, j]
            for k in range(j):
                s -= Li[k] * Lj[k]
            Li[j] = s / dj
    return True


@njit(cache=True, fastmath=_FM)
def _lu_solve_rows(S, X, rtol):
    """``_lu_solve`` in place (S is overwritten by its factors, X [M, k] by the solution), with
    every update a contiguous row operation. Returns False when a pivot is below ``rtol`` times
    the largest entry of S (numerically singular)."""
    M = S.shape[0]
    k = X.shape[1]
    big = 0.0
    for i in range(M):
        for j in range(M):
            big = max(big, abs(S[i, j]))
    if not big > 0.0:
        return False
    for c in range(M):
        p = c
        for i in range(c + 1, M):
            if abs(S[i, c]) > abs(S[p, c]):
                p = i
        if not abs(S[p, c]) > rtol * big:
            return False
        if p != c:
            for j in range(M):
                tmp = S[c, j]
                S[c, j] = S[p, j]
                S[p, j] = tmp
            for j in range(k):
                tmp = X[c, j]
                X[c, j] = X[p, j]
                X[p, j] = tmp
        inv = 1.0 / S[c, c]
        for i in range(c + 1, M):
            f = S[i, c] * inv
            if f != 0.0:
                for j in range(c + 1, M):
                    S[i, j] -= f * S[c, j]
                for j in range(k):
                    X[i, j] -= f * X[c, j]
    for c in range(M - 1, -1, -1):
        for i in range(c + 1, M):
            f = S[c, i]
            if f != 0.0:
                for j in range(k):
                    X[c, j] -= f * X[i, j]
        inv = 1.0 / S[c, c]
        for j in range(k):
            X[c, j] *= inv
    return True


@njit(cache=True, fastmath=_FM)
def _noise_quadratic(Z, Gd, gp, gi, gv, Ut, H):
    """Ut = G'Z [r, n] (Z symmetric; row c from the nonzero rows of column c of G, O(nnz(G) n))
    and H = G'ZG = Ut G [r, r] (BLAS, O(n r^2)), exactly symmetric. Gd [n, r] dense G; gp, gi,
    gv its compressed columns."""
    r, n = Ut.shape
    for c in range(r):
        row = Ut[c]
        q0, q1 = gp[c], gp[c + 1]
        if q0 == q1:
            row[:] = 0.0
            continue
        v, src = gv[q0], Z[gi[q0]]
        for b in range(n):
            row[b] = v * src[b]
        for q in range(q0 + 1, q1):
            _axpy(gv[q], Z[gi[q]], row)
    np.dot(Ut, Gd, H)
    for c in range(r):
        for d in range(c + 1, r):
            v = 0.5 * (H[c, d] + H[d, c])
            H[c, d] = v
            H[d, c] = v


@njit(cache=True, fastmath=_FM)
def _risk_structured(Z, z, gp, gi, gv, theta, H, S, L, Vt, h, VV):
    """``_risk_adjust`` in place, from H = G'ZG and Vt = G'Z (``_noise_quadratic``): the same
    identity (contracts/lq_game.md; Wang et al. 2020, Lemma 4.1), S = I - theta H = L L',
    Vt <- L^-1 G'Z (forward substitution by rows), h = L^-1 G'z, Z <- Zt = Z + theta Vt'Vt,
    z <- zt = z + theta Vt'h, c = (theta/2) |h|^2 - sum_a log L_aa / theta (1/2 tr H, and Z, z
    unchanged, at theta = 0). O(r^3) for L, O(r^2 n) for Vt, O(n^2 r) for Vt'Vt (BLAS).

    S, L [r, r], h [r], VV [n, n] are work buffers; H is read only. Returns (c, ok); ok is False
    when S is not positive definite (breakdown; Z, z are then unchanged).
    """
    r, n = Vt.shape
    if theta == 0.0 or r == 0:
        c0 = 0.0
        for a in range(r):
            c0 += 0.5 * H[a, a]
        return c0, True
    for a in range(r):
        for b in range(r):
            S[a, b] = -theta * H[a, b]
        S[a, a] += 1.0
    if not _cholesky_rows(S, L):
        return 0.0, False
    for c in range(r):
        vc = Vt[c]
        s = 0.0
        for q in range(gp[c], gp[c + 1]):
            s += gv[q] * z[gi[q]]
        for k in range(c):
            _axpy(-L[c, k], Vt[k], vc)
            s -= L[c, k] * h[k]
        inv = 1.0 / L[c, c]
        for b in range(n):
            vc[b] *= inv
        h[c] = s * inv
    np.dot(Vt.T, Vt, VV)  # Z G S^-1 G'Z
    for a in range(n):
        za, va = Z[a], VV[a]
        for b in range(n):
            za[b] += theta * va[b]  # symmetric up to rounding; the uses need no more
    quad = 0.0
    logdet = 0.0
    for c in range(r):
        _axpy(theta * h[c], Vt[c], z)
        quad += h[c] * h[c]
        logdet += np.log(L[c, c])
    return 0.5 * theta * quad - logdet / theta, True


@njit(cache=True)
def _spd_shifted(H, shift, sign, S, L):
    """True when sign * H + shift I is positive definite (Cholesky; S, L work buffers)."""
    r = H.shape[0]
    for a in range(r):
        for b in range(r):
            S[a, b] = sign * H[a, b]
        S[a, a] += shift
    return _cholesky_rows(S, L)


@njit(cache=True)
def _gershgorin(H):
    """(upper bound of lambda_max(H), lower bound of lambda_min(H)) of symmetric H from its
    Gershgorin discs (every eigenvalue lies in a disc H_aa +- sum_b!=a |H_ab|)."""
    r = H.shape[0]
    up, down = -np.inf, np.inf
    for a in range(r):
        rad = 0.0
        for b in range(r):
            if b != a:
                rad += abs(H[a, b])
        up = max(up, H[a, a] + rad)
        down = min(down, H[a, a] - rad)
    return up, down


@njit(cache=True)
def _extreme_eigs(Hs, count, S, L):
    """(max_t lambda_max(H_t), min_t lambda_min(H_t)) over Hs[:count] ([*, r, r] symmetric).

    Exact without an eigen decomposition per step: steps are visited by decreasing largest
    diagonal entry; a step is skipped when its Gershgorin discs or else a Cholesky factorization
    prove its eigenvalues inside the extremes found so far (lambda_max(H) < best + delta and lambda_min(H) > min(best, 0) -
    delta, delta = 1e-11 max|H_aa| at that step: eigenvalues this close to the extremes, or to 0 on
    the negative side, are rounding); otherwise LAPACK's eigvalsh settles it.
    """
    hi, lo = -np.inf, np.inf
    if count == 0 or Hs.shape[1] == 0:
        return hi, lo
    r = Hs.shape[1]
    key = np.empty(count)
    for t in range(count):
        m = -np.inf
        for a in range(r):
            m = max(m, Hs[t, a, a])
        key[t] = -m
    order = np.argsort(key)
    for q in range(count):
        t = order[q]
        H = Hs[t]
        scale = 0.0
        for a in range(r):
            scale = max(scale, abs(H[a, a]))
        delta = 1e-11 * max(scale, 1e-300)
        need = True
        if hi > -np.inf:
            up, down = _gershgorin(H)
            ok_hi = up < hi + delta or _spd_shifted(H, hi + delta, -1.0, S, L)
            ok_lo = ok_hi and (down > min(lo, 0.0) - delta or _spd_shifted(H, delta - min(lo, 0.0), 1.0, S, L))
            need = not (ok_hi and ok_lo)
        if need:
            w = np.linalg.eigvalsh(H)
            hi = max(hi, w[r - 1])
            lo = min(lo, w[0])
    return hi, lo


@njit(cache=True)
def _bounds_from(Hs, count, H0, r0, S, L, S0, L0w):
    """(theta_max, theta_min) of one player from its stored G'Z_{t+1}G (and the x0 term H0):
    theta_max = 1/max lambda_max where positive (inf otherwise), theta_min = 1/min lambda_min
    where negative (-inf otherwise); eigenvalues within 1e-11 of 0 (relative) count as 0."""
    hi, lo = _extreme_eigs(Hs, count, S, L)
    if r0 > 0:
        h0, l0 = _extreme_eigs(H0.reshape((1, r0, r0)), 1, S0, L0w)
        hi = max(hi, h0)
        lo = min(lo, l0)
    tmax, tmin = np.inf, -np.inf
    if hi > 0.0:
        tmax = 1.0 / hi
    scale = max(abs(hi), abs(lo), 1e-300)
    if lo < -1e-11 * scale:
        tmin = 1.0 / lo
    return tmax, tmin


@njit(cache=True, fastmath=_FM)
def riccati_structured_kernel(cp, ci, cv, Gd, gp, gi, gv, Q, l, R, theta, offsets, x0, L0,
                              rtol, bound):
    """``riccati_kernel`` for structured dynamics, the same recursion (Wang et al. 2020,
    Lemma 4.1; contracts/lq_game.md) with Z = Q + P'R^i P + F'Zt F (F = A - BP) expanded so that
    A, B and G enter only through their nonzeros. The whole T-step pass is this one call.

    cp [n+M+1], ci, cv [T, nnz]: the compressed columns of Phi_t = [A_t | B_t]; Gd [T, n, r] the
    noise factor (W_t = G_t G_t') with compressed columns gp [r+1], gi, gv [T, gnnz]; Q, l, R,
    theta, offsets, x0, L0 as in ``riccati_kernel``. Per step and player:

        H = G'Z G, Zt = Z + theta Z G (I - theta H)^-1 G'Z, zt    (``_risk_structured``)
        Phi'Zt Phi = [[A'Zt A, .], [B'Zt A, B'Zt B]] and Phi'zt   (row operations, O(n^2))
        [row block i of D^i + R^ii | C^i | bz^i] -> P, alpha            (coupled system, once)
        E^i = 1/2 (D^i + R^i) P - C^i,  Z^i = Q^i + A'Zt A + P'E^i + E^i'P
        zeta^i = l^i + A'zt - C^i'alpha + P'((D^i + R^i) alpha - B'zt)
        const^i += 1/2 alpha'(D^i + R^i) alpha - bz^i'alpha

    with D = B'Zt B, C = B'Zt A, bz = B'zt; the products with P are two BLAS calls over all
    players (GP = [D^i + R^i]_i P, Y2 = P'[E^i]_i; E^i'P is the transpose of block i of Y2, read
    down its columns in the update of Z^i). The risk step works in place (Z^i becomes Zt^i: Z^i
    is not read again before its update). One call is the whole T-step pass, every buffer
    allocated once before the loop.
    ``bound``: also theta_max [N], theta_min [N] (``_bounds_from``) from the matrices
    G'Z^i_{t+1}G the pass forms anyway. Returns (P [T,M,n], alpha [T,M], J [N], status, player,
    step, theta_max, theta_min); on breakdown the bound covers the steps done.
    """
    T, n, r = Gd.shape
    M = cp.shape[0] - 1 - n
    nf = n + M
    N = theta.shape[0]
    r0 = L0.shape[1]
    P = np.zeros((T, M, n))
    alpha = np.zeros((T, M))
    J = np.zeros(N)
    tmax = np.full(N, np.inf)
    tmin = np.full(N, -np.inf)
    Z = np.empty((N, n, n))
    zeta = np.empty((N, n))
    const = np.zeros(N)
    for i in range(N):
        Z[i] = Q[i, T]
        zeta[i] = l[i, T]
    Hs = np.empty((N, T, r, r)) if bound else np.empty((N, 0, r, r))
    Ut = np.empty((r, n))  # G'Z, then L^-1 G'Z (Vt, in place)
    Vt = Ut
    H = np.empty((r, r))
    Sr = np.empty((r, r))
    Lr = np.zeros((r, r))
    Sb = np.empty((r, r))
    h = np.empty(r)
    PZ = np.empty((nf, n))  # Phi'Zt
    ZPf = np.empty(n * nf)
    ZP = ZPf.reshape((n, nf))  # Zt Phi = PZ'
    VV = ZPf[:n * n].reshape((n, n))  # Vt'Vt, in the buffer of ZP (free by then)
    HH = np.empty((N, nf, nf))  # Phi'Zt^i Phi (all but the A'Zt B block)
    pz = np.empty((N, nf))  # Phi'zt^i
    S = np.empty((M, M))
    rhs = np.empty((M, n + 1))
    Gm = np.empty((N * M, M))  # D^i + R^i, stacked over players
    GP = np.empty((N * M, n))
    E2 = np.empty((M, N * n))  # E^i side by side
    Y2 = np.empty((n, N * n))  # P'E^i side by side
    Pc = np.empty((M, n))
    ga = np.empty(M)
    done = 0  # steps whose G'ZG are stored
    status, bad_player, bad_step = OK, -1, -1
    for t in range(T - 1, -1, -1):
        cvt = cv[t]
        gvt = gv[t]
        Gt = Gd[t]
        for i in range(N):
            Zi = Z[i]
            zi = zeta[i]
            th = theta[i]
            # ``_noise_quadratic`` and ``_risk_structured`` written out (as calls they cost ~10 % at
            # 2 players): Ut = G'Z by rows (Z symmetric), H = G'ZG = Ut G (BLAS), exactly symmetric
            for c in range(r):
                row = Ut[c]
                q0, q1 = gp[c], gp[c + 1]
                if q0 == q1:
                    row[:] = 0.0
                    continue
                v, src = gvt[q0], Zi[gi[q0]]
                for b in range(n):
                    row[b] = v * src[b]
                for q in range(q0 + 1, q1):
                    v, src = gvt[q], Zi[gi[q]]
                    for b in range(n):
                        row[b] += v * src[b]
            np.dot(Ut, Gt, H)
            for c in range(r):
                for d in range(c + 1, r):
                    v = 0.5 * (H[c, d] + H[d, c])
                    H[c, d] = v
                    H[d, c] = v
            if bound:
                Hs[i, T - 1 - t] = H
            # the risk step, in place (Zi, zi <- Zt, zt): S = I - theta H = L L', Vt = L^-1 G'Z
            # (over Ut), h = L^-1 G'z, Zt = Z + theta Vt'Vt, zt = z + theta Vt'h
            if th == 0.0 or r == 0:
                c0 = 0.0
                for a in range(r):
                    c0 += 0.5 * H[a, a]
            else:
                for a in range(r):
                    for b in range(r):
                        Sr[a, b] = -th * H[a, b]
                    Sr[a, a] += 1.0
                if not _cholesky_rows(Sr, Lr):
                    status, bad_player, bad_step = BREAKDOWN, i, t
                    break
                for c in range(r):
                    vc = Vt[c]
                    s = 0.0
                    for q in range(gp[c], gp[c + 1]):
                        s += gvt[q] * zi[gi[q]]
                    for k in range(c):
                        _axpy(-Lr[c, k], Vt[k], vc)
                        s -= Lr[c, k] * h[k]
                    inv = 1.0 / Lr[c, c]
                    for b in range(n):
                        vc[b] *= inv
                    h[c] = s * inv
                np.dot(Vt.T, Vt, VV)
                for a in range(n):  # in place: Z^i is not needed again this step
                    za, va = Zi[a], VV[a]
                    for b in range(n):
                        za[b] += th * va[b]  # symmetric up to rounding; the uses need no more
                quad = 0.0
                logdet = 0.0
                for c in range(r):
                    _axpy(th * h[c], Vt[c], zi)
                    quad += h[c] * h[c]
                    logdet += np.log(Lr[c, c])
                c0 = 0.5 * th * quad - logdet / th
            const[i] += c0
            # Phi'Zt Phi and Phi'zt by row operations: PZ = Phi'Zt, ZP = PZ' = Zt Phi, then row a
            # of Phi'Zt Phi = sum over the nonzeros of column a of Phi of rows of ZP
            for a in range(nf):
                row = PZ[a]
                for b in range(n):
                    row[b] = 0.0
                for q in range(cp[a], cp[a + 1]):
                    v, src = cvt[q], Zi[ci[q]]
                    for b in range(n):
                        row[b] += v * src[b]
            for a in range(n):
                for b in range(nf):
                    ZP[a, b] = PZ[b, a]
            pzi = pz[i]
            for b in range(nf):
                s = 0.0
                for q in range(cp[b], cp[b + 1]):
                    s += cvt[q] * zi[ci[q]]
                pzi[b] = s
            Hi = HH[i]
            for a in range(nf):
                ha = Hi[a]
                b1 = n if a < n else nf  # A'Zt B (rows a < n, columns >= n) is never read
                q0, q1 = cp[a], cp[a + 1]
                if q0 == q1:
                    ha[:] = 0.0
                    continue
                v, src = cvt[q0], ZP[ci[q0]]
                for b in range(b1):
                    ha[b] = v * src[b]
                for q in range(q0 + 1, q1):
                    v, src = cvt[q], ZP[ci[q]]
                    for b in range(b1):
                        ha[b] += v * src[b]
        if status != OK:
            break
        done += 1
        # coupled system (Wang et al. 2020, eq. for P and alpha): row block i is
        # [B^i' Zt^i B | B^i' Zt^i A | B^i' zt^i] plus R^ii on the diagonal block
        for i in range(N):
            Hi = HH[i]
            for a in range(offsets[i], offsets[i + 1]):
                ha, sa, ra = Hi[n + a], S[a], rhs[a]
                for b in range(M):
                    sa[b] = ha[n + b]
                for b in range(offsets[i], offsets[i + 1]):
                    sa[b] += R[i, t, a, b]
                for b in range(n):
                    ra[b] = ha[b]
                ra[n] = pz[i, n + a]
        ok = _lu_solve_rows(S, rhs, rtol)
        if not ok:
            status, bad_step = SINGULAR, t
            break
        Pt = P[t]
        at = alpha[t]
        for a in range(M):
            for b in range(n):
                Pt[a, b] = rhs[a, b]
                Pc[a, b] = rhs[a, b]
            at[a] = rhs[a, n]
        # value update, all players in three BLAS products: GP = [D^i + R^i]_i P,
        # Y2 = P'[E^i]_i and Y2T = [E^i'P]_i
        for i in range(N):
            Hi = HH[i]
            Ri = R[i, t]
            for a in range(M):
                ha, ra, gma = Hi[n + a], Ri[a], Gm[i * M + a]
                for b in range(M):
                    gma[b] = ha[n + b] + ra[b]
        np.dot(Gm, Pc, GP)
        for i in range(N):
            Hi = HH[i]
            o = i * n
            for a in range(M):
                ea, gpa, ha = E2[a], GP[i * M + a], Hi[n + a]
                for b in range(n):
                    ea[o + b] = 0.5 * gpa[b] - ha[b]
        np.dot(Pc.T, E2, Y2)
        for i in range(N):
            cst = 0.0
            for a in range(M):
                s = -pz[i, n + a]
                gma = Gm[i * M + a]
                for k in range(M):
                    s += gma[k] * at[k]
                ga[a] = s
                cst += at[a] * 0.5 * (s - pz[i, n + a])
            const[i] += cst
            Zi = Z[i]
            Qi = Q[i, t]
            Hi = HH[i]
            o = i * n
            # Z^i = Q^i + A'Zt A + P'E^i + E^i'P, row by row; E^i'P is the transpose of block i
            # of Y2, read down its columns (a second product for it costs more)
            for a in range(n):
                za, qa, ha, ya = Zi[a], Qi[a], Hi[a], Y2[a]
                for b in range(n):
                    za[b] = qa[b] + ha[b] + ya[o + b] + Y2[b, o + a]
            zi = zeta[i]
            for a in range(n):
                zi[a] = l[i, t, a] + pz[i, a]
            for k in range(M):
                _axpy(ga[k], Pc[k], zi)
                _axpy(-at[k], Hi[n + k, :n], zi)
    H0 = np.zeros((N, r0, r0))
    if status == OK:
        gp0 = np.arange(r0 + 1) * n
        gi0 = np.empty(r0 * n, dtype=np.int64)
        gv0 = np.empty(r0 * n)
        L0c = np.ascontiguousarray(L0)
        for c in range(r0):
            for k in range(n):
                gi0[c * n + k] = k
                gv0[c * n + k] = L0c[k, c]
        Vt0, S0, L00, h0 = np.empty((r0, n)), np.empty((r0, r0)), np.zeros((r0, r0)), np.empty(r0)
        for i in range(N):
            _noise_quadratic(Z[i], L0c, gp0, gi0, gv0, Vt0, H0[i])
            c, ok = _risk_structured(Z[i], zeta[i], gp0, gi0, gv0, theta[i], H0[i], S0, L00, Vt0, h0,
                                     VV)
            if not ok:
                status, bad_player, bad_step = BREAKDOWN, i, -1
                break
            J[i] = 0.5 * _dot(x0, _mv(Z[i], x0)) + _dot(zeta[i], x0) + c + const[i]
    if bound:
        S0, L0w = np.empty((r0, r0)), np.zeros((r0, r0))
        for i in range(N):
            count = done + (1 if (status == BREAKDOWN and i <= bad_player) else 0)
            x0_term = r0 if (status == OK or (status == BREAKDOWN and bad_step == -1 and i <= bad_player)) else 0
            tmax[i], tmin[i] = _bounds_from(Hs[i], count, H0[i], x0_term, Sb, Lr, S0, L0w)
    return P, alpha, J, status, bad_player, bad_step, tmax, tmin


# -- the clamped rollout of the iterative LEQ loop -----------------------------------------------
#
# ``solvers.ileq``'s forward pass, step by step as ``ControlBounds.clamp`` (its reference, kept in
# Python) does it, in the same order: the rate band, the box, the
# brake release near standstill, the velocity bound, the heading bound, the acceleration across
# the path, the speed along it.


@njit(cache=True)
def clamped_rollout_kernel(A, B, x0, Xref, Uref, P, d, eps, feedback, bounded, lo, hi, rate, u_prev,
                           vel_row, v_lo, v_hi, lon_of, lat_row, path_prev, rate_max, lat_ratio, release_dt,
                           rel_jerk_margin,
                           rows, lat, stop):
    """x_{t+1} = A x_t + B u_t from x0 [n] with u_t = Uref_t - P_t (x_t - Xref_t) - eps d_t
    (``feedback``; else u_t = Uref_t), clamped to the bounds when ``bounded`` (the arrays of
    ``ControlBounds``; rows, lat, stop its index sets ``_rows``, ``_lat``, ``_stop``;
    rel_jerk_margin = ``models.vehicle.RELEASE_MARGIN``). Returns X [T+1, n], U [T, M]."""
    T, M = Uref.shape
    n = x0.shape[0]
    X = np.empty((T + 1, n))
    U = np.empty((T, M))
    X[0] = x0
    dx = np.empty(n)
    Ax = np.empty(n)
    for t in range(T):
        u = U[t]
        if feedback:
            for j in range(n):
                dx[j] = X[t, j] - Xref[t, j]
            for c in range(M):
                s = 0.0
                for j in range(n):
                    s += P[t, c, j] * dx[j]
                u[c] = Uref[t, c] - s - eps * d[t, c]
        else:
            for c in range(M):
                u[c] = Uref[t, c]
        for i in range(n):
            s = 0.0
            for j in range(n):
                s += A[i, j] * X[t, j]
            Ax[i] = s
        if bounded:
            for c in range(M):
                ub = u_prev[c] if t == 0 else U[t - 1, c]
                v = _fmin(_fmax(u[c], ub - rate[c]), ub + rate[c])
                u[c] = _fmin(_fmax(v, lo[c]), hi[c])
            for k in range(stop.shape[0]):  # models.vehicle.release_decel
                c = stop[k]
                v = _fmax(Ax[vel_row[c]], 0.0)
                J = rel_jerk_margin * (rate_max[c] / release_dt)
                dmax = _fmin(v / release_dt, J * (np.sqrt(0.25 * release_dt * release_dt + 2.0 * v / J)
                                                - 0.5 * release_dt))
                u[c] = _fmax(u[c], -dmax)
            for k in range(rows.shape[0]):
                c = rows[k]
                r = vel_row[c]
                b = B[r, c]
                u[c] = _fmin(_fmax(u[c], (v_lo[c] - Ax[r]) / b), (v_hi[c] - Ax[r]) / b)
            for k in range(lat.shape[0]):  # |v_y| <= lat_ratio max(v_x, 0) at t + 1
                cy = lat[k]
                cx = lon_of[cy]
                ry = lat_row[cy]
                rx = vel_row[cx]
                vmax = lat_ratio * _fmax(Ax[rx] + B[rx, cx] * u[cx], 0.0)
                b = B[ry, cy]
                u[cy] = _fmin(_fmax(u[cy], (-vmax - Ax[ry]) / b), (vmax - Ax[ry]) / b)
                # across the path: the normal acceleration within [lo, hi] of a_y (ControlBounds.clamp)
                vx = Ax[rx]
                vy = Ax[ry]
                bx = B[rx, cx]
                speed = np.hypot(vx, vy)
                if speed > 1e-6:
                    nx = -vy / speed
                    ny = vx / speed
                    a_n = nx * u[cx] + ny * u[cy]
                    over = a_n - _fmin(_fmax(a_n, lo[cy]), hi[cy])
                    u[cx] = u[cx] - over * nx
                    u[cy] = u[cy] - over * ny
                # along the path: |v_{t+1}| in the band of ControlBounds.clamp, v_{t+1} scaled
                ubx = u_prev[cx] if t == 0 else U[t - 1, cx]
                uby = u_prev[cy] if t == 0 else U[t - 1, cy]
                a_before = (speed - np.hypot(vx - bx * ubx, vy - b * uby)) / bx
                if t == 0 and np.isfinite(path_prev[cx]):
                    a_before = path_prev[cx]
                a_lo = _fmin(_fmax(a_before - rate[cx], lo[cx]), hi[cx])
                a_hi = _fmin(_fmax(a_before + rate[cx], lo[cx]), hi[cx])
                if np.isfinite(release_dt):  # the release at rate_max
                    vs = _fmax(speed, 0.0)
                    J = rel_jerk_margin * (rate_max[cx] / release_dt)
                    a_lo = _fmax(a_lo, -_fmin(vs / release_dt, J * (np.sqrt(0.25 * release_dt * release_dt
                                                                             + 2.0 * vs / J) - 0.5 * release_dt)))
                    a_hi = _fmax(a_hi, a_lo)
                s_hi = _fmin(speed + bx * a_hi, v_hi[cx])
                s_lo = _fmin(_fmax(speed + bx * a_lo, 0.0), s_hi)
                vx1 = vx + bx * u[cx]
                vy1 = vy + b * u[cy]
                s1 = np.hypot(vx1, vy1)
                target = _fmin(_fmax(s1, s_lo), s_hi)
                if target != s1:
                    if s1 > 1e-9:
                        dxv, dyv = vx1, vy1
                    elif speed > 1e-9:
                        dxv, dyv = vx, vy
                    else:
                        dxv, dyv = 1.0, 0.0
                    f = target / np.hypot(dxv, dyv)
                    u[cx] = (f * dxv - vx) / bx
                    u[cy] = (f * dyv - vy) / b
        for i in range(n):
            s = Ax[i]
            for c in range(M):
                s += B[i, c] * u[c]
            X[t + 1, i] = s
    return X, U
