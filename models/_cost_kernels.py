"""Compiled (numba) kernels of the Gauss-Newton cost models (``models/costs.py``) and the spacing
constraint (``models/constraints.py``); those modules define what is computed, this one only
computes it. Kernels are cached on disk like the solvers' (``NUMBA_CACHE_DIR``, default
``~/.cache/riskgame/numba``).

``gauss_newton_accumulate``: a player's stacked squared residuals touch a few state coordinates
each (1 to 6 of n); their model ``Q += 2 J'J``, ``l += 2 J'(r - J xbar)`` is summed entry by entry
over each residual's own coordinates, O(T c^2) per residual instead of the dense O(T K n^2).
"""

from __future__ import annotations

import os as _os
from pathlib import Path as _Path

_os.environ.setdefault(
    "NUMBA_CACHE_DIR",
    str(_Path(_os.environ.get("XDG_CACHE_HOME") or _Path.home() / ".cache") / "riskgame" / "numba"),
)

import numpy as np  # noqa: E402
from numba import njit  # noqa: E402


@njit(cache=True)
def gauss_newton_accumulate(r, Jv, ptr, col, sw, X, Q, l):
    """Q [T1, n, n] += 2 J'J and l [T1, n] += 2 J'(r - J X_t) of K residuals sw_k r_k, sw [K]
    their square-root weights, r [T1, K], whose unweighted Jacobian entries are Jv [T1, nnz],
    residual k's entries e in ptr[k]..ptr[k+1] at the state coordinates col[e] (no coordinate
    twice within a residual). Q stays exactly symmetric."""
    T1, K = r.shape
    for t in range(T1):
        for k in range(K):
            a, b = ptr[k], ptr[k + 1]
            w = sw[k]
            jx = 0.0
            for e in range(a, b):
                jx += (w * Jv[t, e]) * X[t, col[e]]
            res = 2.0 * (w * r[t, k] - jx)
            for e in range(a, b):
                je = w * Jv[t, e]
                if je == 0.0:
                    continue
                ce = col[e]
                l[t, ce] += je * res
                two_je = 2.0 * je
                for f in range(a, b):
                    Q[t, ce, col[f]] += two_je * (w * Jv[t, f])


@njit(cache=True, inline="always")
def _fmax(a, b):
    """max(a, b) propagating NaN as np.maximum does."""
    return a if (a >= b or a != a) else b


@njit(cache=True, inline="always")
def _fmin(a, b):
    """min(a, b) propagating NaN as np.minimum does."""
    return a if (a <= b or a != a) else b


@njit(cache=True)
def lateral_shift(sx, sy, x):
    """(s(x), s'(x)) of the piecewise-linear lateral shift through (sx, sy) [P], constant beyond
    its ends (``models.road.lateral_shift``; P = 0: no shift)."""
    P = sx.shape[0]
    if P == 0:
        return 0.0, 0.0
    if x <= sx[0]:
        return sy[0], 0.0
    if x >= sx[P - 1]:
        return sy[P - 1], 0.0
    i = np.searchsorted(sx, x) - 1
    slope = (sy[i + 1] - sy[i]) / (sx[i + 1] - sx[i])
    return sy[i] + slope * (x - sx[i]), slope


@njit(cache=True)
def spacing_evaluate(X, f, L, len_f, len_l, wid_f, wid_l, s0, time_headway, decel, gate, eps, slack,
                     has_slack, lateral_push, inactive, sx, sy, framed):
    """``models.constraints.Spacing.evaluate`` along X [T1, n] for the follower at x[f] and the
    leaders at x[L[k]]: (g [T1, K], dg/dx[cols] [T1, K, 6]); the formulas are that method's."""
    T1 = X.shape[0]
    K = L.shape[0]
    g = np.empty((T1, K))
    J = np.zeros((T1, K, 6))
    for t in range(T1):
        xf, yf, vf = X[t, f], X[t, f + 1], X[t, f + 2]
        sf, dsf = lateral_shift(sx, sy, xf)
        for k in range(K):
            j = L[k]
            xl, yl, vl = X[t, j], X[t, j + 1], X[t, j + 2]
            if t == 0 or not xf <= xl:
                g[t, k] = inactive
                continue
            gap = (xl - xf) - 0.5 * (len_f + len_l[k])
            z = (vf * vf - vl * vl) / (2.0 * decel)
            root = np.sqrt(z * z + eps * eps)
            smax = 0.5 * (z + root)
            dz = 0.5 * (1.0 + z / root)
            req = s0 + time_headway * vf + smax
            dreq_vf = time_headway + dz * vf / decel
            dreq_vl = -dz * vl / decel
            h = req - gap
            if has_slack:
                h = h - slack[t, k]
            dy = yf - yl
            sl, dsl = 0.0, 0.0
            if framed[k]:
                sl, dsl = lateral_shift(sx, sy, xl)
                dy = (yf - sf) - (yl - sl)
            half = 0.5 * (wid_f + wid_l[k])
            c = np.abs(dy) - half
            span = gate + half
            s = _fmin(_fmax((gate - c) / span, 0.0), 1.0)
            gam = s * s * (3.0 - 2.0 * s)
            if s > 0.0 and s < 1.0:
                dgam = -(6.0 * s * (1.0 - s)) * np.sign(dy) / span
            else:
                dgam = 0.0
            g[t, k] = gam * h
            lat = dgam * h if lateral_push else 0.0
            J[t, k, 0] = gam - (lat * dsf if framed[k] else 0.0)
            J[t, k, 1] = lat
            J[t, k, 2] = gam * dreq_vf
            J[t, k, 3] = -gam + (lat * dsl if framed[k] else 0.0)
            J[t, k, 4] = -lat
            J[t, k, 5] = gam * dreq_vl
    return g, J


@njit(cache=True)
def bound_evaluate(X, index, sign, bound, inactive):
    """``models.constraints.Bound.evaluate``'s g [T1, K] along X [T1, n]: sign_k (x[index_k] -
    bound_k), ``inactive`` at step 0."""
    T1 = X.shape[0]
    K = index.shape[0]
    g = np.empty((T1, K))
    for k in range(K if T1 > 0 else 0):
        g[0, k] = inactive
    for t in range(1, T1):
        for k in range(K):
            g[t, k] = sign[k] * (X[t, index[k]] - bound[k])
    return g


@njit(cache=True)
def proximity_residual(X, pi, J_idx, Lx, Ly, sx, sy, framed):
    """``models.costs.Proximity.residual`` along X [T1, n] for the agent at x[pi] and the others
    at x[J_idx[k]]: (r [T1, K], dr/d(pix, piy, pjx, pjy) [T1, K, 4]); the formulas are that method's."""
    T1 = X.shape[0]
    K = J_idx.shape[0]
    r = np.zeros((T1, K))
    J = np.zeros((T1, K, 4))
    Lx2, Ly2 = Lx ** 2, Ly ** 2
    for t in range(T1):
        si, dsi = lateral_shift(sx, sy, X[t, pi])
        for k in range(K):
            j = J_idx[k]
            dx = X[t, pi] - X[t, j]
            dy = X[t, pi + 1] - X[t, j + 1]
            sj, dsj = 0.0, 0.0
            if framed[k]:
                sj, dsj = lateral_shift(sx, sy, X[t, j])
                dy = dy - si + sj
            d = np.sqrt((dx / Lx) ** 2 + (dy / Ly) ** 2)
            if d < 1.0:
                ds = _fmax(d, 1e-9)
                gx = dx / (Lx2 * ds)
                gy = dy / (Ly2 * ds)
                r[t, k] = 1.0 - d
                J[t, k, 0] = -gx + (gy * dsi if framed[k] else 0.0)
                J[t, k, 1] = -gy
                J[t, k, 2] = gx - (gy * dsj if framed[k] else 0.0)
                J[t, k, 3] = gy
    return r, J


@njit(cache=True)
def penalty_residual(g, J, lam, mu):
    """``models.costs.Penalty.residual`` from the constraint's g [T1, K], J [T1, K, c]:
    z = g + lam / mu where z > 0 (else 0), and J there (else 0)."""
    T1, K = g.shape
    c = J.shape[2]
    r = np.zeros((T1, K))
    Jm = np.zeros((T1, K, c))
    for t in range(T1):
        for k in range(K):
            z = g[t, k] + lam[t, k] / mu
            if z > 0:
                r[t, k] = z
                for e in range(c):
                    Jm[t, k, e] = J[t, k, e]
    return r, Jm


@njit(cache=True)
def polyline_at(xs, ys, x):
    """(f(x), f'(x)) of ``models.costs.polyline``: the piecewise-linear y(x) through (xs, ys) [P],
    xs increasing, constant beyond its ends; f as ``np.interp`` computes it, f' of the segment
    left of x at a vertex (``np.searchsorted``), 0 outside [xs[0], xs[-1]] and for P = 1."""
    P = xs.shape[0]
    if x < xs[0]:
        return ys[0], 0.0
    if x > xs[P - 1]:
        return ys[P - 1], 0.0
    if P == 1:
        return ys[0], 0.0
    seg = min(max(np.searchsorted(xs, x) - 1, 0), P - 2)
    slope = (ys[seg + 1] - ys[seg]) / (xs[seg + 1] - xs[seg])
    if x == xs[P - 1]:
        return ys[P - 1], slope
    j = np.searchsorted(xs, x, side="right") - 1  # xs[j] <= x < xs[j + 1] (np.interp's segment)
    if xs[j] == x:
        return ys[j], slope
    return (ys[j + 1] - ys[j]) / (xs[j + 1] - xs[j]) * (x - xs[j]) + ys[j], slope


@njit(cache=True)
def path_residual(X, px, xs, ys, until_x):
    """``models.costs.Path.residual`` along X [T1, n]: (r [T1], dr/d(p_x, p_y) [T1, 2]), r = p_y -
    f(p_x) while p_x < until_x (0 from there on; until_x = inf: always)."""
    T1 = X.shape[0]
    r = np.zeros(T1)
    J = np.zeros((T1, 2))
    gated = until_x < np.inf
    for t in range(T1):
        x = X[t, px]
        if x != x:  # NaN: as numpy's where (gated) or its arithmetic
            if not gated:
                r[t] = np.nan
                J[t, 0] = np.nan
                J[t, 1] = 1.0
            continue
        if gated and not x < until_x:
            continue
        f, slope = polyline_at(xs, ys, x)
        r[t] = X[t, px + 1] - f
        J[t, 0] = -slope
        J[t, 1] = 1.0
    return r, J


@njit(cache=True)
def hinge_residual(X, index, sign, b0, b1, at_index, at_value):
    """``models.costs.Hinge.residual`` along X [T1, n]: (r [T1], dr/dx[index] [T1, 1])."""
    T1 = X.shape[0]
    r = np.zeros(T1)
    J = np.zeros((T1, 1))
    for t in range(T1):
        b = b0 if X[t, at_index] < at_value else b1
        z = sign * (X[t, index] - b)
        if z > 0:
            r[t] = z
            J[t, 0] = sign
    return r, J
