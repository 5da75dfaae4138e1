"""The one gap: bumper to bumper, lateral clearance, box distance, required spacing."""

import numpy as np

from riskgame.models.spacing import box_distance, bumper_gap, lateral_clearance, required_gap, time_headway


def test_bumper_gap_subtracts_half_lengths():
    assert bumper_gap(30.0, 0.0, 5.0, 4.0) == 30.0 - 4.5
    assert bumper_gap(3.0, 0.0, 5.0, 5.0) == -2.0  # overlapping boxes


def test_lateral_clearance_and_box_distance():
    assert np.isclose(lateral_clearance(3.2, 0.0, 1.8, 1.8), 1.4)
    # side by side in adjacent lanes: the distance is the lateral clearance
    assert np.isclose(box_distance(0, 0, 5, 1.8, 0, 3.2, 5, 1.8), 1.4)
    # same lane, 20 m centre to centre: 15 m bumper to bumper
    assert np.isclose(box_distance(0, 0, 5, 1.8, 20, 0, 5, 1.8), 15.0)
    assert box_distance(0, 0, 5, 1.8, 1, 0.5, 5, 1.8) == 0.0
    assert np.isclose(box_distance(0, 0, 5, 1.8, 8, 6.8, 5, 1.8), np.hypot(3, 5))


def test_required_gap_by_hand():
    # equal speeds: s0 + T v
    assert np.isclose(required_gap(30.0, 30.0, 2.0, 1.5, 4.5), 2.0 + 45.0)
    # closing at 30 -> 20 m/s with b = 5: + (900 - 400) / 10 = 50
    assert np.isclose(required_gap(30.0, 20.0, 2.0, 1.0, 5.0), 2.0 + 30.0 + 50.0)
    # a faster leader adds nothing; negative speeds count as 0
    assert np.isclose(required_gap(10.0, 20.0, 2.0, 1.0, 5.0), 12.0)
    assert np.isclose(required_gap(-1.0, 0.0, 2.0, 1.0, 5.0), 2.0)


def test_time_headway():
    assert np.isclose(time_headway(30.0, 30.0), 1.0)
    assert np.isinf(time_headway(5.0, 0.0))
