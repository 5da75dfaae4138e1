"""The vehicle profile: defaults, validation, reading a SUMO vType."""

import math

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
