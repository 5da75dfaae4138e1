"""The driver definition's pair signals vectorised in numpy (KD-tree pairs, bincount sums): the
independent route the compiled kernel (``models/_cmetric_kernels.py``) is checked against.

This was the implementation before the kernels; ``driver_signals_numpy(window, params)`` returns the
same ``DriverSignals`` (directions and edge weight included), ``window_means_numpy`` the window
means and the confidence's context term.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from riskgame.models.cmetric_driver import DriverSignals
from riskgame.models.trajectory import TrajectoryWindow


def _unit(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = np.hypot(v[..., 0], v[..., 1])
    ok = np.isfinite(n) & (n > 1e-9)
    out = np.where(ok[..., None], v / np.where(ok, n, 1.0)[..., None], np.array([1.0, 0.0]))
    return out, ok


def _directions(xy: np.ndarray, present: np.ndarray, h: int) -> np.ndarray:
    """[F, V, 2] unit direction of travel (module docstring, step 1)."""
    F = present.shape[0]
    idx = np.arange(F)
    # the frames t - h and t + h, clipped to the window
    pos_b = np.take(xy, np.clip(idx - h, 0, F - 1), axis=0)
    pos_f = np.take(xy, np.clip(idx + h, 0, F - 1), axis=0)
    # where the clipped end is absent (other run), fall back to the frame itself
    pos_b = np.where(np.isfinite(pos_b), pos_b, xy)
    pos_f = np.where(np.isfinite(pos_f), pos_f, xy)
    u, _ = _unit(pos_f - pos_b)
    return u


def driver_signals_numpy(window: TrajectoryWindow, params) -> DriverSignals:
    """The per-frame signals of ``window`` (module docstring, steps 1-4). ``params``: CMetricParams."""
    xy, present = window.xy, window.present
    F, V = present.shape
    speed = np.where(present, window.speed, np.nan)
    u = _directions(xy, present, max(int(round(params.direction_s / window.dt)), 1))
    # 3. edge weight along the window's mean direction
    e, ok = _unit(np.nansum(np.where(present[..., None], u, 0.0), axis=(0, 1)))
    x = np.where(present, xy[..., 0] * e[0] + xy[..., 1] * e[1], np.nan)
    weight = np.zeros((F, V))
    neighbours = np.zeros((F, V), np.int64)
    dv = np.full((F, V), np.nan)
    headway = np.full((F, V), np.nan)
    net = np.zeros(V)
    if present.sum() == 0:
        return DriverSignals(weight, neighbours, dv, headway, np.full((F, V), np.nan), net)
    with np.errstate(invalid="ignore"):
        lo = np.nanmin(np.where(present, x, np.inf), axis=1, keepdims=True)
        hi = np.nanmax(np.where(present, x, -np.inf), axis=1, keepdims=True)
        mu = params.radius
        weight = np.clip((np.minimum(x + mu, hi) - np.maximum(x - mu, lo)) / (2 * mu), 0.0, 1.0)
    weight = np.where(present, weight, 0.0)
    nodes = np.flatnonzero(present.ravel())
    pts = xy.reshape(-1, 2)[nodes]
    reach = max(mu, params.flow_radius, params.leader_radius)
    shift = (nodes // V) * (np.ptp(pts[:, 0]) + 4.0 * reach)
    tree = cKDTree(np.column_stack([pts[:, 0] + shift, pts[:, 1]]), balanced_tree=False)
    # every pair within max(mu, flow_radius, leader_radius), per frame
    pairs = tree.query_pairs(reach, output_type="ndarray")
    if pairs.size == 0:
        return DriverSignals(weight, neighbours, dv, headway, np.full((F, V), np.nan), net)
    # (np.take: several times faster than fancy indexing for these gathers)
    a, b = np.take(nodes, pairs[:, 0]), np.take(nodes, pairs[:, 1])  # flat [F * V], same frame, vehicle(a) < vehicle(b)
    f, i = np.divmod(a, V)
    j = b - f * V
    rel = np.take(pts, pairs[:, 1], axis=0) - np.take(pts, pairs[:, 0], axis=0)
    # 2. local graph: the k nearest within mu, so |N_i| = min(k, vehicles within mu)
    near = (np.einsum("ij,ij->i", rel, rel) < mu * mu).astype(float)
    within = np.bincount(a, near, F * V) + np.bincount(b, near, F * V)
    neighbours = np.minimum(within, params.k_nearest).astype(np.int64).reshape(F, V)
    U = u.reshape(-1, 2)
    uij = np.take(U, a, axis=0) + np.take(U, b, axis=0)
    norm = np.sqrt(np.einsum("ij,ij->i", uij, uij))
    uij /= np.maximum(norm, 1e-9)[:, None]
    uij[norm <= 1e-9] = (1.0, 0.0)  # opposite directions: no common one
    s = np.einsum("ij,ij->i", rel, uij)  # > 0: j ahead of i
    d = np.abs(rel[:, 0] * uij[:, 1] - rel[:, 1] * uij[:, 0])
    lane, road = window.lane.ravel(), window.road.ravel()
    li, lj, ri, rj = np.take(lane, a), np.take(lane, b), np.take(road, a), np.take(road, b)
    comparable = (li >= 0) & (lj >= 0) & (ri == rj)
    lane_pair = np.where(comparable, li == lj, d < 0.5 * params.lane_width)
    same = lane_pair & (np.abs(s) < params.flow_radius)  # lane mates
    ahead_same = lane_pair & (np.abs(s) < params.leader_radius)  # candidates for the lane leader
    around_pair = np.einsum("ij,ij->i", rel, rel) < params.flow_radius ** 2  # the surroundings
    # 4a. lane flow: mean speed of the lane mates
    fi, fj = a, b
    sm = same.astype(float)
    cnt = np.bincount(fi, sm, F * V) + np.bincount(fj, sm, F * V)
    sp_i, sp_j = np.take(speed.ravel(), fi), np.take(speed.ravel(), fj)
    tot = np.bincount(fi, sm * sp_j, F * V) + np.bincount(fj, sm * sp_i, F * V)
    with np.errstate(invalid="ignore", divide="ignore"):
        flow = np.where(cnt > 0, tot / np.maximum(cnt, 1), np.nan).reshape(F, V)
    # no lane mate: the surroundings (every vehicle within flow_radius, any lane)
    am = around_pair.astype(float)
    cnt_all = np.bincount(fi, am, F * V) + np.bincount(fj, am, F * V)
    tot_all = np.bincount(fi, am * sp_j, F * V) + np.bincount(fj, am * sp_i, F * V)
    with np.errstate(invalid="ignore", divide="ignore"):
        around = np.where(cnt_all > 0, tot_all / np.maximum(cnt_all, 1), np.nan).reshape(F, V)
    flow = np.where(np.isfinite(flow), flow, around)
    dv = np.where(present, speed - flow, np.nan)
    # 4b. headway to the lane leader: smallest positive s among lane mates ahead
    gap_i = np.where(ahead_same & (s > 0), s, np.inf)  # j ahead of i
    gap_j = np.where(ahead_same & (s < 0), -s, np.inf)  # i ahead of j
    lead = np.full(F * V, np.inf)
    np.minimum.at(lead, fi, gap_i)
    np.minimum.at(lead, fj, gap_j)
    lead = lead.reshape(F, V)
    moving = speed > params.min_direction_speed
    with np.errstate(invalid="ignore", divide="ignore"):
        gap = np.maximum(lead - params.standstill, params.min_gap)  # bumper gap beyond the standstill distance
        headway = np.where(np.isfinite(lead) & moving, gap / np.where(moving, speed, 1.0), np.nan)
    # 4c. closeness to the leader, against the lane mates' (else the surroundings') closeness
    with np.errstate(divide="ignore", invalid="ignore"):
        close = np.minimum(1.0 / headway, params.closeness_cap)  # NaN without a leader
    cf = np.where(np.isfinite(close), close, 0.0).ravel()
    has = np.isfinite(close).ravel().astype(float)
    rel_close = np.full((F, V), np.nan)
    has_i, has_j, cf_i, cf_j = np.take(has, fi), np.take(has, fj), np.take(cf, fi), np.take(cf, fj)
    for mask in (sm, am):  # lane mates first, then the surroundings where no lane mate has a leader
        hi_, hj_, ci_, cj_ = mask * has_i, mask * has_j, mask * cf_i, mask * cf_j
        n_c = np.bincount(fi, hj_, F * V) + np.bincount(fj, hi_, F * V)
        t_c = np.bincount(fi, cj_, F * V) + np.bincount(fj, ci_, F * V)
        with np.errstate(invalid="ignore", divide="ignore"):
            ref = np.where(n_c > 0, t_c / np.maximum(n_c, 1), np.nan).reshape(F, V)
        rel_close = np.where(np.isfinite(rel_close), rel_close, close - ref)
    # 4d. overtakes: sign changes of s between consecutive frames of a pair. The first frame at
    # which j was ahead of i in i's lane (i ahead of j in j's lane), per pair:
    key = i * V + j
    first_j_ahead = np.full(V * V, F, np.int64)
    first_i_ahead = np.full(V * V, F, np.int64)
    np.minimum.at(first_j_ahead, key[same & (s > 0)], f[same & (s > 0)])
    np.minimum.at(first_i_ahead, key[same & (s < 0)], f[same & (s < 0)])
    # a sign change needs |s| < pass_band at both frames (relative speed below pass_band / dt)
    # (pairs more than flow_radius apart that are not lane mates: only lane-leader candidates)
    cand = np.flatnonzero((np.abs(s) < params.pass_band) & (same | around_pair))
    order = cand[np.argsort(key[cand] * F + f[cand], kind="stable")]
    k_s, f_s, s_s = key[order], f[order], s[order]
    cont = (k_s[1:] == k_s[:-1]) & (f_s[1:] == f_s[:-1] + 1)
    vi, vj, fr = k_s[1:] // V, k_s[1:] % V, f_s[1:]
    with np.errstate(invalid="ignore"):
        fast_i = np.take(dv.ravel(), fr * V + vi) > params.speed_eps  # faster than its own lane
        fast_j = np.take(dv.ravel(), fr * V + vj) > params.speed_eps
    i_passes = cont & (s_s[:-1] > 0) & (s_s[1:] <= 0) & ((first_j_ahead[k_s[1:]] < fr) | fast_i)
    j_passes = cont & (s_s[:-1] < 0) & (s_s[1:] >= 0) & ((first_i_ahead[k_s[1:]] < fr) | fast_j)
    net = (np.bincount(vi[i_passes], minlength=V) - np.bincount(vj[i_passes], minlength=V)
           + np.bincount(vj[j_passes], minlength=V) - np.bincount(vi[j_passes], minlength=V)).astype(float)
    return DriverSignals(weight, neighbours, dv, headway, rel_close, net)


def window_means_numpy(sig: DriverSignals, present: np.ndarray, min_neighbours: float):
    """[V] each: the ``w``-weighted means of ``dv`` and ``closeness`` (0 where none) and the context
    term of the confidence."""
    def wmean(x, w):
        ok = np.isfinite(x) & (w > 0)
        ws = np.where(ok, w, 0.0).sum(axis=0)
        return np.where(ws > 0, np.where(ok, x * w, 0.0).sum(axis=0) / np.maximum(ws, 1e-300), 0.0)

    n = present.sum(axis=0)
    ctx = (sig.weight * np.minimum(1.0, sig.neighbours / min_neighbours)).sum(axis=0) / np.maximum(n, 1)
    return wmean(sig.dv, sig.weight), wmean(sig.closeness, sig.weight), ctx
