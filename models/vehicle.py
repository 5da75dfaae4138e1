"""What a car can do: one vehicle profile for the game's bounds, the safety shield's braking
assumptions and the run reports' feasibility figures.

Defaults are a passenger car. Physical limits are what the car can do at all; comfort limits are
what a planner should stay within in normal driving. Sources:

* ``a_max`` 2.6 m/s2, ``b_max`` 4.5 m/s2, ``b_emergency`` 9.0 m/s2: SUMO's passenger-car vType
  defaults (``accel``, ``decel``, ``emergencyDecel``).
* ``b_comfort`` 3.5 m/s2 and ``jerk_comfort`` 2.5 m/s3: ISO 15622 (adaptive cruise control: mean
  deceleration at most 3.5 m/s2 over 2 s, jerk at most 2.5 m/s3).
* ``a_lat_comfort`` 2.0 m/s2: comfort studies of lane changes (about 1-2 m/s2).
* ``a_lat_max`` 4.0 m/s2: well inside a car's tyre limit (about 8 m/s2 on dry asphalt) for lane
  keeping and lane changes on a highway.
* ``heading_max`` 0.35 rad (20 deg): a highway lane change turns the car by a few degrees; the
  merge's on-ramp meets the road at 11 deg. Bounding ``|v_y| <= tan(heading_max) v_x`` keeps a
  point-mass plan from moving a car sideways at standstill (its box would turn across a lane).
* ``jerk_max`` 10 m/s3: a firm brake application (emergency braking builds up within about
  0.5-1 s); longer rises are a comfort question, not a physical one.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

RELEASE_MARGIN = 0.8  # the brake release uses 80 % of the jerk bound: the rest absorbs the steps


@dataclass(frozen=True)
class VehicleProfile:
    """Limits of one vehicle (units in the comments); every value positive."""

    a_max: float = 2.6  # [m/s2] largest forward acceleration
    b_max: float = 4.5  # [m/s2] braking a driver applies when it must (SUMO ``decel``)
    b_emergency: float = 9.0  # [m/s2] largest braking the car can do at all
    b_comfort: float = 3.5  # [m/s2] comfortable braking (ISO 15622)
    jerk_max: float = 10.0  # [m/s3] largest change of acceleration the car can make
    jerk_comfort: float = 2.5  # [m/s3] comfortable jerk (ISO 15622)
    a_lat_max: float = 4.0  # [m/s2] largest lateral acceleration planned at all
    a_lat_comfort: float = 2.0  # [m/s2] comfortable lateral acceleration
    v_max: float = 50.0  # [m/s] top speed planned
    heading_max: float = 0.35  # [rad] about 20 deg: largest heading against the road's x (the merge's
    #                            on-ramp runs at 11 deg); a car moves sideways only while moving forward
    length: float = 5.0  # [m]
    width: float = 1.8  # [m]

    def __post_init__(self):
        for name, value in self.__dict__.items():
            if not (isinstance(value, (int, float)) and value > 0 and value == value and value != float("inf")):
                raise ValueError(f"vehicle profile: {name} must be a positive finite number, got {value!r}")
        if self.b_comfort > self.b_max or self.b_max > self.b_emergency:
            raise ValueError("vehicle profile: need b_comfort <= b_max <= b_emergency")
        if self.jerk_comfort > self.jerk_max or self.a_lat_comfort > self.a_lat_max:
            raise ValueError("vehicle profile: comfort limits must not exceed the physical ones")

    @classmethod
    def from_sumo_vtype(cls, accel: float | None = None, decel: float | None = None,
                        emergency_decel: float | None = None, max_speed: float | None = None,
                        length: float | None = None, width: float | None = None,
                        base: "VehicleProfile | None" = None) -> "VehicleProfile":
        """The profile of a SUMO vType (``accel``, ``decel``, ``emergencyDecel``, ``maxSpeed``,
        ``length``, ``width``); values not given keep ``base`` (the passenger car)."""
        p = base or cls()
        given = {"a_max": accel, "b_max": decel, "b_emergency": emergency_decel, "v_max": max_speed,
                 "length": length, "width": width}
        values = {k: float(v) for k, v in given.items() if v is not None}
        b_max = values.get("b_max", p.b_max)
        values["b_comfort"] = min(p.b_comfort, b_max)
        return replace(p, **values)


def release_decel(v, dt: float, jerk: float):
    """The largest deceleration [m/s2] at speed ``v`` [m/s] from which a car, releasing its brake
    by ``RELEASE_MARGIN * jerk * dt`` per step of ``dt`` [s], stands still with zero acceleration.

    Braking at d and releasing it by J dt per step loses ``d^2 / (2 J) + d dt / 2`` of speed
    before the acceleration is back at 0, and one step at d loses ``d dt``; so
    ``d = min(v / dt, J (sqrt(dt^2 / 4 + 2 v / J) - dt / 2))`` with ``J = RELEASE_MARGIN * jerk``.
    Bounding the braking by it keeps the stop itself within the jerk bound (without it, the
    braking ends in one step when the speed reaches 0: a jerk of b / dt, 45 m/s3 from 4.5 m/s2).
    Arrays broadcast; ``v`` <= 0 gives 0.
    """
    v = np.maximum(np.asarray(v, dtype=float), 0.0)
    J = RELEASE_MARGIN * jerk
    d = np.minimum(v / dt, J * (np.sqrt(0.25 * dt * dt + 2.0 * v / J) - 0.5 * dt))
    return float(d) if d.ndim == 0 else d


def release_extra_distance(b, jerk: float):
    """Extra stopping distance [m] of a stop from braking ``b`` [m/s2] whose brake is released at
    ``RELEASE_MARGIN * jerk`` [m/s3] before standstill (``release_decel``), over braking at ``b``
    to the stop: ``b^3 / (24 J^2)`` (the release ramp covers ``b^3 / (6 J^2)``, constant braking
    over the same speed ``b^3 / (8 J^2)``). 0.3 m from 9 m/s2 at 10 m/s3 with the margin."""
    J = RELEASE_MARGIN * jerk
    b = np.maximum(np.asarray(b, dtype=float), 0.0)
    e = b ** 3 / (24.0 * J * J)
    return float(e) if e.ndim == 0 else e


def stop_speed(d, b: float, jerk: float, a_now: float = 0.0):
    """The largest speed [m/s] from which a car stands within ``d`` [m] when it builds its braking
    up from ``a_now`` [m/s2] to ``b`` [m/s2] at ``jerk`` [m/s3], brakes at ``b`` and releases the
    brake before standstill (``release_decel``).

    The build-up takes ``tau = (b - c) / jerk`` (``c = min(max(-a_now, 0), b)``), loses
    ``dv = (c + b) tau / 2`` of speed and covers ``v tau - c tau^2 / 2 - jerk tau^3 / 6``; braking
    at ``b`` from ``w = v - dv`` covers ``w^2 / (2 b)``; the release adds
    ``release_extra_distance(b, jerk)``: ``w`` is the root of the quadratic those sum to ``d``.
    A distance shorter than that of a stop from ``dv`` (the car would stand before its braking
    reached ``b``) gives 0: hold. Arrays broadcast.
    """
    d = np.asarray(d, dtype=float)
    c = min(max(-a_now, 0.0), b)
    tau = (b - c) / jerk
    dv = 0.5 * (c + b) * tau
    c0 = dv * tau - 0.5 * c * tau * tau - jerk * tau ** 3 / 6.0 + release_extra_distance(b, jerk)
    w = b * (np.sqrt(np.maximum(tau * tau - 2.0 * (c0 - d) / b, 0.0)) - tau)
    v = np.where(d >= c0, w + dv, 0.0)
    return float(v) if v.ndim == 0 else v


__all__ = ["VehicleProfile", "release_decel", "release_extra_distance", "stop_speed", "RELEASE_MARGIN"]
