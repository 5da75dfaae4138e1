"""The vehicle profile: defaults, validation, reading a SUMO vType."""

import math

import numpy as np

import pytest

from riskgame.models.vehicle import VehicleProfile


def test_defaults_are_a_passenger_car():
    p = VehicleProfile()
    assert (p.a_max, p.b_max, p.b_emergency) == (2.6, 4.5, 9.0)
    assert p.b_comfort <= p.b_max <= p.b_emergency


@pytest.mark.parametrize("field,value", [("a_max", 0.0), ("b_max", -1.0), ("jerk_max", math.nan),
                                         ("v_max", math.inf)])
def test_rejects_non_positive_or_non_finite(field, value):
    with pytest.raises(ValueError, match=field):
        VehicleProfile(**{field: value})


def test_rejects_inconsistent_braking():
    with pytest.raises(ValueError, match="b_comfort <= b_max"):
        VehicleProfile(b_max=10.0, b_emergency=9.0)


def test_from_sumo_vtype_keeps_what_is_not_given():
    p = VehicleProfile.from_sumo_vtype(accel=3.0, decel=3.0, emergency_decel=7.5)
    assert (p.a_max, p.b_max, p.b_emergency, p.b_comfort) == (3.0, 3.0, 7.5, 3.0)
    assert p.jerk_comfort == VehicleProfile().jerk_comfort


def test_release_decel_and_its_extra_distance():
    from riskgame.models.vehicle import RELEASE_MARGIN, release_decel, release_extra_distance

    dt, J = 0.1, 10.0
    assert release_decel(0.0, dt, J) == 0.0 and release_decel(-1.0, dt, J) == 0.0
    assert release_decel(0.05, dt, J) == pytest.approx(0.5)  # one step to the stop: v / dt
    d = release_decel(4.0, dt, J)
    Jm = RELEASE_MARGIN * J
    assert d * d / (2 * Jm) + d * dt / 2 == pytest.approx(4.0)  # the speed the release needs
    assert np.all(np.diff(release_decel(np.linspace(0, 30, 50), dt, J)) > 0)
    assert release_extra_distance(9.0, J) == pytest.approx(9.0 ** 3 / (24 * Jm * Jm))


@pytest.mark.parametrize("d,a_now", [(5.0, 0.0), (40.0, 0.0), (40.0, -2.0), (120.0, -3.5), (2.0, -3.5)])
def test_stop_speed_stands_within_the_distance(d, a_now):
    """From stop_speed(d, ...), braking built up from a_now at the jerk, held at b and released
    as release_decel allows (simulated at 1 ms steps), the car stands after d to within 2 % (the
    release's extra distance is that of the continuous release)."""
    from riskgame.models.vehicle import release_decel, stop_speed

    b, jerk, dt = 3.5, 2.5, 0.001
    v = v0 = stop_speed(d, b, jerk, a_now)
    a, x = a_now, 0.0
    while v > 0:
        a = max(a - jerk * dt, -b, -release_decel(v, dt, jerk))
        v_next = max(v + a * dt, 0.0)
        x += 0.5 * (v + v_next) * dt
        v = v_next
    assert v0 > 0
    assert x == pytest.approx(d, rel=0.02, abs=0.02)
    assert stop_speed(0.0, b, jerk) == 0.0 and stop_speed(1.0, b, jerk) == 0.0  # too short to build up
