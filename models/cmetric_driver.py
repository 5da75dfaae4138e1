r"""CMetric, ``definition="driver"``: indicators of the driver, not of its lane or its place in view.

The paper-exact CMetric (``models/cmetric.py``, ``definition="paper"``) takes closeness over the
whole connected group of vehicles in view; on dense multi-lane traffic it then measures how fast a
car's lane flows and where the car sits in the observed area. This definition keeps the paper's
idea (the driving styles overspeeding, overtaking, sudden lane change and weaving, read from a
proximity graph per frame, combined onto [3, 8]) but takes the graph locally, measures every style
against the car's own lane and its surroundings, weights each frame by how much of the car's
neighbourhood was observed, and says how much context the estimate rests on (``confidence``).

Definition
----------
Window of ``F`` frames of period ``dt``; vehicle ``i`` at frame ``t``: position ``p_i`` [m], speed
``v_i`` [m/s], lane index ``l_i`` and road code ``r_i`` (``models.trajectory``).

1. Direction of travel ``u_i(t)``: the unit vector of ``p_i(t + h) - p_i(t - h)``, ``h =
   direction_s / dt`` frames, both ends clipped to the window and replaced by ``p_i(t)`` where the
   vehicle is absent there (unit ``+x`` if it did not move).
   For a pair, ``u_ij = unit(u_i + u_j)``; longitudinal offset ``s_ij = (p_j - p_i) . u_ij`` (> 0:
   ``j`` ahead of ``i``), lateral offset ``d_ij = |(p_j - p_i) x u_ij|``.

2. Local graph ``N_i(t)``: the ``k`` nearest vehicles closer than ``mu`` (``radius``; default 8
   within 50 m), not the connected group. Lane mates ``M_i(t)``: the vehicles with ``|s_ij| < flow_radius``
   (125 m) in ``i``'s lane: same lane index where the two lane indices are comparable (same road
   code, or both roads unknown, and both lanes known), else ``d_ij < lane_width / 2``. Lane leader:
   the nearest vehicle ahead in ``i``'s lane (the same test) with ``s_ij < leader_radius`` (250 m).

3. Edge weight (how much of the neighbourhood was observed). ``e`` the window's mean direction of
   travel, ``[a(t), b(t)]`` the extent of all present vehicles along ``e`` in frame ``t``::

       w_i(t) = |[x_i - mu, x_i + mu] intersect [a(t), b(t)]| / (2 mu),     x_i = p_i . e

   Every frame-mean below is weighted by ``w`` (a car at the limit of the observed area counts
   half), and the confidence falls with it.

4. Per-frame signals.

   * Speed against the own lane's flow: ``dv_i(t) = v_i - mean_{j in M_i} v_j`` [m/s]; without a
     lane mate, against the surroundings (every vehicle closer than ``flow_radius``, any lane);
     undefined without either. (The mean speed of the whole observed lane instead of the lane
     mates was tried: worse on the tuning runs, rho 0.38 against 0.55, and it ranked the fast lane
     of the fast-lane scene aggressive, AUC 0.77.)
   * Time gap to the lane leader (centre distance ``s``; up to ``leader_radius``, so that a
     free-flowing car whose leader is 100-250 m ahead has a long time gap rather than none):
     ``h_i(t) = max(s - standstill, min_gap) / v_i`` [s], ``standstill`` (7 m) the centre distance
     of two stopped cars (a car length and a minimum gap), so that a driver keeping a constant time
     gap has the same ``h`` at any speed (undefined without a leader or below
     ``min_direction_speed``). Closeness to the leader ``c_i(t) = min(1 / h_i, closeness_cap)``
     [1/s], taken against the lane's: ``cbar_i(t) = c_i - mean c_j`` over the lane mates that have
     a leader (else over the surroundings; undefined without either). Without this, a fast lane
     reads closer (SUMO's car following keeps a gap that grows more slowly than the speed).
   * Lane changes: a frame whose lane index differs from the last known one on the same road (as
     in the paper definition); direction = sign of the index change. Measured on the lane, so a
     3.7 m change registers the same in dense and in sparse traffic.
   * Overtakes, net of the lane's flow. ``i`` overtakes ``j`` at frame ``t`` when ``s_ij`` changes
     sign from ahead (> 0) to behind (<= 0) between consecutive frames *and* either ``j`` was ahead
     of ``i`` in ``i``'s lane at an earlier frame of the window (``i`` had to go round ``j``) or
     ``dv_i > speed_eps`` (1 m/s) then (``i`` is faster than its own lane). Passing the cars of a
     slower lane at one's lane's speed, never having been behind them, is not an overtake.
     ``o_i`` = overtakes made minus overtakes suffered (``j`` going round ``i``) in the window. A
     sign change is looked for only where ``|s_ij| < pass_band`` (5 m) at both frames: relative speeds below
     ``pass_band / dt`` (50 m/s at 10 Hz).

5. Indicators per window (``mean_w``: the ``w``-weighted frame mean over the frames where the
   signal is defined, 0 if none), one per driving style:

   ====================== ========================================================= ==========
   style                  indicator                                                 unit
   ====================== ========================================================= ==========
   overspeeding           ``speed_vs_lane = mean_w dv_i``                            m/s
   closing in (closeness) ``closeness_to_leader = mean_w cbar_i``                     1/s
   overtaking             ``net_overtakes = o_i``                                    vehicles
   sudden lane change     ``lane_changes = m``, lane changes in the window            -
   weaving                ``reversals = q``, lane changes reversing the previous one  -
   gap acceptance         ``cut_in = mean over the lane changes of max(0, g - h)``    s
   ====================== ========================================================= ==========

   ``cut_in``: at each lane change, how far the time gap ``h`` to the new lane leader in the frame
   of the change falls short of ``cut_in_gap`` ``g`` (4 s); no leader within ``leader_radius``
   counts 0, and so does a window without a lane change. A driver who cuts in accepts a short gap.

   A style that cannot be observed (no lane mate, no leader) contributes 0, the value of a driver
   that does not express it. The closeness to the lane leader is the local form of the paper's
   closeness centrality: the inverse time gap to the one neighbour the driver is closing in on.

6. CMetric: a weighted sum of the indicators, squashed onto the paper's range::

       S    = w_speed speed_vs_lane + w_closeness closeness_to_leader + w_overtake net_overtakes
              + w_lane_change lane_changes + w_reversal reversals + w_cut_in cut_in
       zeta = zeta_min + (zeta_max - zeta_min) / (1 + exp(-(S - s_center) / s_scale))

   Defaults ``w = (1 s/m, 4 s, 6, 0.3, 10, 2 /s)``, ``s_center = 0.3``, ``s_scale = 1``, ``[3, 8]``:
   the first five round values of a logistic regression of "more aggressive than the median of its
   run" on the indicators of SUMO tuning runs (seeds 200-211 of ``highway`` and ``merge``, never used
   for validation; docs/cmetric_validation.md); ``s_center`` is about the mean ``S`` of those drivers.
   ``w_cut_in``, ``flow_radius`` and ``leader_radius`` were chosen on tuning runs too (SUMO seeds
   200-247, highway-env seeds 1000-1035, fast-lane scenes 10-17; docs/cmetric_validation.md, "What
   changed on 2026-12-16").

7. Confidence in [0, 1]::

       confidence = min(1, n / F) * mean_t [ w_i(t) * min(1, |N_i(t)| / min_neighbours) ]

   ``n`` the frames in which ``i`` is present, the mean over those frames. Below
   ``min_confidence`` (0.5) the planner uses the neutral theta and says "not enough context". A
   car alone on the road has confidence 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._cmetric_kernels import directions_and_weight, pair_signals, window_means
from .trajectory import TrajectoryWindow

__all__ = ["INDICATORS", "DriverSignals", "driver_signals", "driver_scores", "context_confidence", "cut_in"]


@dataclass(frozen=True)
class DriverSignals:
    """Per-frame signals of the driver definition (module docstring, steps 1-4).

    Attributes
    ----------
    weight : [F, V] float
        Edge weight ``w_i(t)`` in [0, 1] (0 where absent).
    neighbours : [F, V] int
        ``|N_i(t)|``, the size of the local graph neighbourhood.
    dv : [F, V] float
        Speed against the own lane's flow [m/s], NaN where undefined.
    headway : [F, V] float
        Time gap to the lane leader [s] (step 4), NaN where undefined.
    closeness : [F, V] float
        Closeness to the leader against the lane's [1/s] (step 4), NaN where undefined.
    net_overtakes : [V] float
        Overtakes made minus overtakes suffered in the window.
    """

    weight: np.ndarray
    neighbours: np.ndarray
    dv: np.ndarray
    headway: np.ndarray
    closeness: np.ndarray
    net_overtakes: np.ndarray


def driver_signals(window: TrajectoryWindow, params) -> DriverSignals:
    """The per-frame signals of ``window`` (module docstring, steps 1-4). ``params``: CMetricParams.

    Compiled (``models/_cmetric_kernels.py``): steps 1 and 3 in one pass, the pair signals of steps
    2 and 4 in one pass per frame.
    """
    xy, present = window.xy, window.present
    speed = np.where(present, window.speed, np.nan)
    xy = np.ascontiguousarray(xy, np.float64)
    # 1. direction of travel; 3. edge weight along the window's mean direction
    u, weight = directions_and_weight(xy, np.ascontiguousarray(present),
                                      max(int(round(params.direction_s / window.dt)), 1), float(params.radius))
    neighbours, dv, headway, rel_close, net = pair_signals(
        xy, np.ascontiguousarray(present), np.ascontiguousarray(speed, np.float64),
        u, np.ascontiguousarray(window.lane, np.int64),
        np.ascontiguousarray(window.road, np.int64), float(params.radius), float(max(params.radius, params.flow_radius, params.leader_radius)),
        int(params.k_nearest), float(params.flow_radius), float(params.leader_radius), 0.5 * float(params.lane_width),
        float(params.min_direction_speed), float(params.standstill), float(params.min_gap), float(params.closeness_cap),
        float(params.pass_band), float(params.speed_eps))
    return DriverSignals(weight, neighbours, dv, headway, rel_close, net)


INDICATORS = ("speed_vs_lane", "closeness_to_leader", "net_overtakes", "lane_changes", "reversals", "cut_in")
"""Per-window indicators of the driver definition, in the order of ``driver_scores``' rows (units in the docstring)."""


def context_confidence(window: TrajectoryWindow, sig: DriverSignals, params) -> np.ndarray:
    """[V] confidence in [0, 1] (module docstring, step 7)."""
    ctx = window_means(sig.dv, sig.closeness, sig.weight, sig.neighbours, window.present, float(params.min_neighbours))[2]
    return _confidence(window, ctx)


def _confidence(window: TrajectoryWindow, ctx: np.ndarray) -> np.ndarray:
    """[V] ``min(1, n / F)`` times the context term ``ctx`` [V] (step 7)."""
    return np.minimum(1.0, window.present.sum(axis=0) / max(window.n_frames, 1)) * ctx


def cut_in(headway: np.ndarray, changed: np.ndarray, gap: float) -> np.ndarray:
    """[V] cut-in tightness (module docstring, step 5): the mean over the window's lane changes of
    ``max(0, gap - h)`` [s], ``h`` the time gap to the new lane leader in the frame of the change
    (``headway`` [F, V] s, NaN without a leader: contributes 0); 0 without a lane change.
    ``changed`` [F, V] bool: the frames of a lane change; ``gap`` [s]."""
    short = np.where(changed & np.isfinite(headway), np.maximum(gap - np.nan_to_num(headway, nan=gap), 0.0), 0.0)
    n = changed.sum(axis=0)
    return np.where(n > 0, short.sum(axis=0) / np.maximum(n, 1), 0.0)


def driver_scores(window: TrajectoryWindow, params, lane_changes: np.ndarray, reversals: np.ndarray):
    """zeta [V], indicators [6, V] (``INDICATORS``) and confidence [V] of every vehicle of ``window``.

    ``lane_changes`` [F, V]: direction of each lane change (0 = none), ``reversals`` [V]
    (``models.cmetric``); ``params``: CMetricParams. Module docstring, steps 5-7.
    """
    sig = driver_signals(window, params)
    m_dv, m_close, ctx = window_means(sig.dv, sig.closeness, sig.weight, sig.neighbours, window.present,
                                      float(params.min_neighbours))
    changed = lane_changes != 0
    ind = np.stack([m_dv, m_close, sig.net_overtakes, changed.sum(axis=0).astype(float),
                    np.asarray(reversals, float), cut_in(sig.headway, changed, params.cut_in_gap)])
    confidence = _confidence(window, ctx)
    weights = np.array([params.w_speed, params.w_closeness, params.w_overtake, params.w_lane_change,
                        params.w_reversal, params.w_cut_in])
    S = weights @ ind
    zeta = params.zeta_min + (params.zeta_max - params.zeta_min) / (1.0 + np.exp(-(S - params.s_center) / params.s_scale))
    return zeta, ind, confidence
