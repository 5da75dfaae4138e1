"""Compiled (numba) kernel of the driver definition's per-frame pair signals (``models/cmetric_driver.py``).

One pass per frame over the pairs of vehicles closer than ``max(radius, flow_radius)``: the present
vehicles sorted along x, each pair found by a sweep (``|dx| <= R`` first, then the Euclidean test).
Per frame the pairs are visited three times: lane flow, lane leader and local-graph size; the
closeness of the lane mates; the overtakes (which need the frame's speed against the lane). The
definition is the docstring of ``models/cmetric_driver.py``, steps 2 and 4; this module only computes
it. Kernels are cached on disk like the solvers' (``NUMBA_CACHE_DIR``, default
``~/.cache/riskgame/numba``).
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
def pair_signals(xy, present, speed, u, lane, road, mu, reach, k_nearest, flow_radius, leader_radius, half_lane,
                 min_speed, standstill, min_gap, cap, pass_band, speed_eps):
    """Per-frame pair signals of ``models.cmetric_driver.driver_signals`` (its docstring, steps 2 and 4).

    ``xy`` [F, V, 2] m, ``present`` [F, V] bool, ``speed`` [F, V] m/s, ``u`` [F, V, 2] unit direction,
    ``lane``, ``road`` [F, V] int (-1 unknown); ``reach = max(mu, flow_radius, leader_radius)`` [m]:
    pairs at most this far apart. Returns ``neighbours`` [F, V] int, ``dv``, ``headway``, ``rel_close`` [F, V]
    (NaN where undefined) and ``net`` [V] net overtakes.
    """
    F, V = present.shape
    nan = np.nan
    neighbours = np.zeros((F, V), np.int64)
    dv = np.full((F, V), nan)
    headway = np.full((F, V), nan)
    rel_close = np.full((F, V), nan)
    net = np.zeros(V)
    first_j_ahead = np.full((V, V), F, np.int64)  # [i, j], i < j: first frame j was ahead of i in i's lane
    first_i_ahead = np.full((V, V), F, np.int64)
    cand_frame = np.full((V, V), -2, np.int64)  # last frame the pair had |s| < pass_band
    cand_s = np.zeros((V, V))
    n_max = V * (V - 1) // 2
    pa = np.empty(n_max, np.int64)
    pb = np.empty(n_max, np.int64)
    ps = np.empty(n_max)
    psame = np.empty(n_max, np.bool_)
    paround = np.empty(n_max, np.bool_)
    idx = np.empty(V, np.int64)
    xs = np.empty(V)
    within = np.zeros(V)
    cnt = np.zeros(V)
    tot = np.zeros(V)
    cnt_all = np.zeros(V)
    tot_all = np.zeros(V)
    lead = np.full(V, np.inf)
    close = np.full(V, nan)
    n_c = np.zeros(V)
    t_c = np.zeros(V)
    n_a = np.zeros(V)
    t_a = np.zeros(V)
    mu2, reach2, flow2 = mu * mu, reach * reach, flow_radius * flow_radius
    for f in range(F):
        n = 0
        for v in range(V):
            if present[f, v]:
                idx[n] = v
                xs[n] = xy[f, v, 0]
                n += 1
        if n == 0:
            continue
        order = np.argsort(xs[:n])
        for m in range(n):
            v = idx[m]
            within[v] = 0.0
            cnt[v] = 0.0
            tot[v] = 0.0
            cnt_all[v] = 0.0
            tot_all[v] = 0.0
            lead[v] = np.inf
            n_c[v] = 0.0
            t_c[v] = 0.0
            n_a[v] = 0.0
            t_a[v] = 0.0
        # the pairs, and pass 1: local graph size, lane flow, surroundings, lane leader
        npair = 0
        for m in range(n):
            a0 = idx[order[m]]
            x0 = xy[f, a0, 0]
            for q in range(m + 1, n):
                b0 = idx[order[q]]
                dx = xy[f, b0, 0] - x0
                if dx > reach:
                    break
                dy = xy[f, b0, 1] - xy[f, a0, 1]
                if dx * dx + dy * dy > reach2:
                    continue
                i, j = (a0, b0) if a0 < b0 else (b0, a0)
                rx = xy[f, j, 0] - xy[f, i, 0]
                ry = xy[f, j, 1] - xy[f, i, 1]
                if rx * rx + ry * ry < mu2:
                    within[i] += 1.0
                    within[j] += 1.0
                ux = u[f, i, 0] + u[f, j, 0]
                uy = u[f, i, 1] + u[f, j, 1]
                norm = np.sqrt(ux * ux + uy * uy)
                if norm <= 1e-9:  # opposite directions: no common one
                    ux, uy = 1.0, 0.0
                else:
                    ux /= norm
                    uy /= norm
                s = rx * ux + ry * uy  # > 0: j ahead of i
                d = abs(rx * uy - ry * ux)
                li, lj = lane[f, i], lane[f, j]
                if li >= 0 and lj >= 0 and road[f, i] == road[f, j]:
                    same = li == lj
                else:
                    same = d < half_lane
                ahead_same = same and abs(s) < leader_radius  # candidates for the lane leader
                same = same and abs(s) < flow_radius  # lane mates
                si, sj = speed[f, i], speed[f, j]
                if same:
                    cnt[i] += 1.0
                    cnt[j] += 1.0
                    tot[i] += sj
                    tot[j] += si
                if ahead_same:
                    if s > 0:
                        if s < lead[i]:
                            lead[i] = s
                    elif s < 0:
                        if -s < lead[j]:
                            lead[j] = -s
                around = rx * rx + ry * ry < flow2  # the surroundings: any lane, within flow_radius
                if not (same or around):  # only a lane-leader candidate: passes 2 and 3 do not need it
                    continue
                if around:
                    cnt_all[i] += 1.0
                    cnt_all[j] += 1.0
                    tot_all[i] += sj
                    tot_all[j] += si
                pa[npair] = i
                pb[npair] = j
                ps[npair] = s
                psame[npair] = same
                paround[npair] = around
                npair += 1
        # per vehicle: speed against the lane, time gap, closeness to the leader
        for m in range(n):
            v = idx[m]
            neighbours[f, v] = min(int(within[v]), k_nearest)
            if cnt[v] > 0:
                dv[f, v] = speed[f, v] - tot[v] / cnt[v]
            elif cnt_all[v] > 0:
                dv[f, v] = speed[f, v] - tot_all[v] / cnt_all[v]
            close[v] = nan
            if np.isfinite(lead[v]) and speed[f, v] > min_speed:
                h = max(lead[v] - standstill, min_gap) / speed[f, v]
                headway[f, v] = h
                close[v] = min(1.0 / h, cap)
        # pass 2: the closeness of the lane mates (else of the surroundings)
        for p in range(npair):
            i, j = pa[p], pb[p]
            ci, cj = close[i], close[j]
            hi, hj = np.isfinite(ci), np.isfinite(cj)
            if hj:
                if paround[p]:
                    n_a[i] += 1.0
                    t_a[i] += cj
                if psame[p]:
                    n_c[i] += 1.0
                    t_c[i] += cj
            if hi:
                if paround[p]:
                    n_a[j] += 1.0
                    t_a[j] += ci
                if psame[p]:
                    n_c[j] += 1.0
                    t_c[j] += ci
        for m in range(n):
            v = idx[m]
            if np.isfinite(close[v]):
                if n_c[v] > 0:
                    rel_close[f, v] = close[v] - t_c[v] / n_c[v]
                elif n_a[v] > 0:
                    rel_close[f, v] = close[v] - t_a[v] / n_a[v]
        # pass 3: overtakes (sign changes of s between consecutive frames, within +-pass_band)
        for p in range(npair):
            i, j, s = pa[p], pb[p], ps[p]
            if abs(s) < pass_band:
                if cand_frame[i, j] == f - 1:
                    s0 = cand_s[i, j]
                    if s0 > 0 and s <= 0 and (first_j_ahead[i, j] < f or dv[f, i] > speed_eps):
                        net[i] += 1.0
                        net[j] -= 1.0
                    if s0 < 0 and s >= 0 and (first_i_ahead[i, j] < f or dv[f, j] > speed_eps):
                        net[j] += 1.0
                        net[i] -= 1.0
                cand_frame[i, j] = f
                cand_s[i, j] = s
            if psame[p]:
                if s > 0 and first_j_ahead[i, j] == F:
                    first_j_ahead[i, j] = f
                elif s < 0 and first_i_ahead[i, j] == F:
                    first_i_ahead[i, j] = f
    return neighbours, dv, headway, rel_close, net


@njit(cache=True)
def directions_and_weight(xy, present, h, mu):
    """Direction of travel ``u`` [F, V, 2] and edge weight ``w`` [F, V] (``models/cmetric_driver.py``,
    steps 1 and 3). ``xy`` [F, V, 2] m (NaN where absent), ``present`` [F, V], ``h`` frames, ``mu`` [m]."""
    F, V = present.shape
    u = np.empty((F, V, 2))
    ex, ey = 0.0, 0.0
    for f in range(F):
        fb, ff = max(f - h, 0), min(f + h, F - 1)
        for v in range(V):
            bx, by = xy[fb, v, 0], xy[fb, v, 1]
            if not (np.isfinite(bx) and np.isfinite(by)):
                bx, by = xy[f, v, 0], xy[f, v, 1]
            fx, fy = xy[ff, v, 0], xy[ff, v, 1]
            if not (np.isfinite(fx) and np.isfinite(fy)):
                fx, fy = xy[f, v, 0], xy[f, v, 1]
            dx, dy = fx - bx, fy - by
            n = np.sqrt(dx * dx + dy * dy)
            if np.isfinite(n) and n > 1e-9:
                u[f, v, 0], u[f, v, 1] = dx / n, dy / n
            else:
                u[f, v, 0], u[f, v, 1] = 1.0, 0.0
            if present[f, v]:
                ex += u[f, v, 0]
                ey += u[f, v, 1]
    n = np.sqrt(ex * ex + ey * ey)
    if np.isfinite(n) and n > 1e-9:
        ex, ey = ex / n, ey / n
    else:
        ex, ey = 1.0, 0.0
    w = np.zeros((F, V))
    x = np.empty(V)
    for f in range(F):
        lo, hi = np.inf, -np.inf
        for v in range(V):
            if present[f, v]:
                x[v] = xy[f, v, 0] * ex + xy[f, v, 1] * ey
                lo = min(lo, x[v])
                hi = max(hi, x[v])
        for v in range(V):
            if present[f, v]:
                w[f, v] = min(max((min(x[v] + mu, hi) - max(x[v] - mu, lo)) / (2.0 * mu), 0.0), 1.0)
    return u, w


@njit(cache=True)
def window_means(dv, closeness, weight, neighbours, present, min_neighbours):
    """``w``-weighted frame means of ``dv`` and ``closeness`` over their finite entries (0 if none)
    and the context term of the confidence (``models/cmetric_driver.py``, steps 5 and 7), each [V]."""
    F, V = present.shape
    m_dv, m_cl, ctx = np.zeros(V), np.zeros(V), np.zeros(V)
    for v in range(V):
        s0 = w0 = s1 = w1 = c = 0.0
        n = 0
        for f in range(F):
            wt = weight[f, v]
            if wt > 0:
                if np.isfinite(dv[f, v]):
                    s0 += wt * dv[f, v]
                    w0 += wt
                if np.isfinite(closeness[f, v]):
                    s1 += wt * closeness[f, v]
                    w1 += wt
            if present[f, v]:
                n += 1
            c += wt * min(1.0, neighbours[f, v] / min_neighbours)
        m_dv[v] = s0 / w0 if w0 > 0 else 0.0
        m_cl[v] = s1 / w1 if w1 > 0 else 0.0
        ctx[v] = c / max(n, 1)
    return m_dv, m_cl, ctx
