"""The road model's ramp geometry: the driven centre line (corners rounded) and the frame across
the ramp laid straight."""

import math

import numpy as np
import pytest

from riskgame.models.road import RoadModel, fillet

# the merge scenario's ramp: a 0.188 rad slope, a corner of 0.148 rad at x = 360
RAMP = ((200.0, -36.8), (360.0, -6.4), (398.48, -4.86), (401.48, -4.8))
ROAD = RoadModel(lane_y=(-1.6, 1.6), lane_width=3.2, ramp_y=-4.8, ramp_end_x=596.0, speed_limit=25.0,
                 ramp_shape=RAMP, ramp_speed_limit=20.0)


def _headings(Q):
    d = np.diff(Q, axis=0)
    return np.arctan2(d[:, 1], d[:, 0])


def test_fillet_rounds_each_corner_with_an_arc_of_the_radius_tangent_to_both_segments():
    P = np.array([(0.0, 0.0), (100.0, 0.0), (200.0, 20.0)])
    phi = math.atan2(20.0, 100.0)
    R = 150.0
    Q = fillet(P, R, step=0.5)
    assert np.all(np.diff(Q[:, 0]) > 0) and tuple(Q[0]) == (0.0, 0.0) and tuple(Q[-1]) == (200.0, 20.0)
    t = R * math.tan(phi / 2)  # the tangent points, t from the corner along each segment
    arc = Q[(Q[:, 0] > 100.0 - t + 1e-6) & (Q[:, 0] < 100.0 + t * math.cos(phi) - 1e-6)]
    centre = np.array([100.0 - t, R])  # left turn: the centre is left of the first segment
    assert np.allclose(np.hypot(*(arc - centre).T), R, atol=1e-9)
    h = _headings(Q)
    assert np.all(np.diff(h) >= -1e-12) and np.max(np.diff(h)) <= 0.5 / R + 1e-9  # turns steadily, at 1/R
    # it passes inside the corner by R (1 / cos(phi / 2) - 1), the closest point to the corner
    inside = np.min(np.hypot(Q[:, 0] - 100.0, Q[:, 1]))
    assert inside == pytest.approx(R * (1.0 / math.cos(phi / 2) - 1.0), rel=1e-3)


def test_fillet_shrinks_the_radius_where_a_segment_is_short():
    P = np.array([(0.0, 0.0), (10.0, 0.0), (12.0, 1.0), (40.0, 1.0)])
    Q = fillet(P, 500.0)
    assert np.all(np.diff(Q[:, 0]) > 0)
    h = _headings(Q)
    assert h[0] == pytest.approx(0.0) and h[-1] == pytest.approx(0.0, abs=1e-12)
    # within half of each segment of its corner: the first segment's first half is untouched
    assert np.all(Q[Q[:, 0] <= 5.0, 1] == 0.0)
    with pytest.raises(ValueError):
        fillet(P, 0.0)


def test_the_driven_ramp_needs_at_most_the_lateral_acceleration_asked_at_the_ramp_s_speed():
    xs, ys = ROAD.ramp_path(2.0)
    Q = np.stack([xs, ys], axis=1)
    s = np.r_[0.0, np.cumsum(np.hypot(*np.diff(Q, axis=0).T))]
    h = _headings(Q)
    # over any 1 s at 20 m/s (the ramp's limit) it turns by at most 20 m / R, R = 20^2 / 2 = 200 m
    for s0 in np.arange(0.0, s[-1] - 20.0, 1.0):
        window = (s[:-1] < s0 + 20.0) & (s[1:] > s0)  # the segments overlapping it
        assert np.ptp(h[window]) <= (20.0 + 2 * 2.0) / 200.0 + 1e-9  # + the two 2 m chords it touches
    assert np.ptp(h) == pytest.approx(np.ptp(_headings(np.array(RAMP))), abs=1e-9)  # the ramp's whole turn, kept
    assert np.max(np.abs(ys - np.interp(xs, *zip(*RAMP)))) < 0.6  # within the 3.2 m lane of a 1.8 m car
    assert not xs.flags.writeable and xs[-1] == RAMP[-1][0]


def test_two_cars_on_the_ramp_s_slope_are_apart_across_the_ramp_not_in_y():
    """A follower 25 m behind on the 0.19 slope is 4.7 m lower in y, a lane and a half away, but
    in the same lane: across the ramp their offset is 0."""
    x_e, x_f = 340.0, 315.0
    y_e, y_f = np.interp([x_e, x_f], *zip(*RAMP))
    assert y_e - y_f > 4.5
    assert ROAD.across_ramp(x_e, y_e) - ROAD.across_ramp(x_f, y_f) == pytest.approx(0.0, abs=1e-9)
    assert ROAD.across_ramp(x_e, y_e + 0.5) == pytest.approx(-4.8 + 0.5)
    # the acceleration lane and the carriageway keep their y; the ramp meets its lane continuously
    assert ROAD.across_ramp(np.array([420.0, 340.0]), np.array([-4.3, -1.6])).tolist() == [-4.3, -1.6]
    assert ROAD.across_ramp(401.47, -4.8) == pytest.approx(ROAD.across_ramp(401.49, -4.8), abs=1e-3)
    assert RoadModel(lane_y=(-1.6, 1.6)).across_ramp(0.0, -10.0) == -10.0
