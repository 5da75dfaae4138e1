"""Spacing between two cars on a straight road along x: the one bumper-to-bumper gap every
report, constraint and check uses, and the speed-dependent spacing a follower must keep.

Positions are vehicle centres (``riskgame.state/1``); lengths and widths in metres. All functions
are vectorised over numpy arrays (broadcasting) and pure.

The required spacing of a follower f behind a leader l (the safety issue's constraint; cf. the
IDM desired gap ``s0 + v T``, Treiber et al. 2000, plus the braking-distance difference of RSS,
Shalev-Shwartz et al. 2017, with equal braking)::

    s_req = s0 + T_h v_f + max(0, (v_f^2 - v_l^2) / (2 b))
    g     = s_req - gap  <= 0
"""

from __future__ import annotations

import numpy as np


def bumper_gap(x_front, x_rear, len_front, len_rear):
    """Gap [m] from the rear car's front bumper to the front car's rear bumper (negative when the
    boxes overlap along x): ``(x_front - x_rear) - (len_front + len_rear) / 2``."""
    return (np.asarray(x_front) - np.asarray(x_rear)) - 0.5 * (np.asarray(len_front) + np.asarray(len_rear))


def lateral_clearance(y_a, y_b, width_a, width_b):
    """Side-to-side clearance [m] between two boxes across the road (negative: they overlap
    laterally): ``|y_a - y_b| - (width_a + width_b) / 2``."""
    return np.abs(np.asarray(y_a) - np.asarray(y_b)) - 0.5 * (np.asarray(width_a) + np.asarray(width_b))


def box_distance(x_a, y_a, len_a, wid_a, x_b, y_b, len_b, wid_b):
    """Euclidean distance [m] between two axis-aligned vehicle boxes (0 when they touch or
    overlap): the one "distance between two cars" of the run reports."""
    dx = np.maximum(0.0, np.abs(np.asarray(x_a) - np.asarray(x_b)) - 0.5 * (np.asarray(len_a) + np.asarray(len_b)))
    dy = np.maximum(0.0, np.abs(np.asarray(y_a) - np.asarray(y_b)) - 0.5 * (np.asarray(wid_a) + np.asarray(wid_b)))
    return np.hypot(dx, dy)


def required_gap(v_follower, v_leader, s0: float, time_headway: float, decel: float):
    """Speed-dependent spacing [m] the follower must keep: ``s0 + T_h v_f + max(0, (v_f^2 -
    v_l^2) / (2 b))`` with s0 [m], T_h [s], b [m/s2] > 0; speeds [m/s] clipped at 0."""
    vf = np.maximum(np.asarray(v_follower, dtype=float), 0.0)
    vl = np.maximum(np.asarray(v_leader, dtype=float), 0.0)
    return s0 + time_headway * vf + np.maximum(0.0, (vf * vf - vl * vl) / (2.0 * decel))


def time_headway(gap, v_follower):
    """Time headway [s] = gap / v_f (inf when the follower stands still)."""
    gap = np.asarray(gap, dtype=float)
    vf = np.asarray(v_follower, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(vf > 1e-6, gap / np.maximum(vf, 1e-6), np.inf)
