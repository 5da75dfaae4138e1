"""Plausibility of a world state: the bounds a real traffic scene stays within.

The codec (``service.codec``) checks a state's *form*: types, finite numbers, unique ids, a
positive ``dt``. A well-formed state can still hold a number no vehicle can have (a human at
``y = 1e308``, a speed of ``1e9`` m/s, a step an age after the last one); once such a frame is in
the planner's history every later CMetric window and game would carry it. :func:`state_problem`
names the first value outside :class:`StateLimits`, so that the state is refused before anything
keeps it. The bounds and their reasons are listed in ``docs/contracts/messages.md``.

Positions are checked against the planner's road (:meth:`StateLimits.for_road`): its lanes, ramp
and on-ramp give the extent across the road, plus a margin. The road model is a straight road
along +x without an end, so along x (and wherever no road is given) a configured bound applies.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from riskgame.models.road import RoadModel
from riskgame.models.scene import WorldState

POSITION_BOUND_M = 1e6  # [m] |x|, |y| anywhere without a road (a network 2000 km across)


@dataclass(frozen=True)
class StateLimits:
    """Plausibility bounds of one ``WorldState`` (units in the comments; ranges are closed)."""

    x_range: tuple[float, float] = (-POSITION_BOUND_M, POSITION_BOUND_M)  # [m] vehicle centre x
    y_range: tuple[float, float] = (-POSITION_BOUND_M, POSITION_BOUND_M)  # [m] vehicle centre y
    lane_pos_max: float = POSITION_BOUND_M  # [m] |lane_pos| (a lane is no longer than the network)
    lateral_offset_max: float = 50.0  # [m] |lateral_offset| from the lane's centre line
    speed_max: float = 100.0  # [m/s] |speed|: 360 km/h, above any road vehicle
    accel_max: float = 50.0  # [m/s2] |accel|: 5 g, beyond any car's braking (SUMO's emergency: 9)
    heading_max: float = 2.0 * math.pi  # [rad] |heading| (the bridge wraps it to (-pi, pi])
    length_max: float = 60.0  # [m] vehicle length (a road train is about 53 m)
    width_max: float = 5.0  # [m] vehicle width (an oversize load is about 4.5 m)
    lane_index_max: int = 64  # lanes of one edge, counted from 0
    dt_range: tuple[float, float] = (1e-3, 10.0)  # [s] the step period
    time_max: float = 1e9  # [s] simulation time (about 31 years)
    time_tol_steps: float = 0.5  # [steps] |time - step * dt| allowed, in units of dt
    max_vehicles: int = 1000  # vehicles in one state (the CMetric window grows with them)

    def __post_init__(self):
        for name in ("x_range", "y_range", "dt_range"):
            lo, hi = getattr(self, name)
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise ValueError(f"state limits: {name} must be a finite (low, high) with low < high")
        for name in ("lane_pos_max", "lateral_offset_max", "speed_max", "accel_max", "heading_max",
                     "length_max", "width_max", "time_max", "time_tol_steps"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"state limits: {name} must be a positive finite number, got {value!r}")
        if self.lane_index_max < 0 or self.max_vehicles < 1:
            raise ValueError("state limits: lane_index_max >= 0 and max_vehicles >= 1")

    @classmethod
    def for_road(cls, road: RoadModel, margin_m: float = 50.0, x_range: tuple[float, float] | None = None,
                 **limits) -> "StateLimits":
        """Limits for a planner on ``road``: y within the road's extent (its lanes, the ramp and
        the on-ramp's centre line, half a lane wide each side) plus ``margin_m`` [m]; x within
        ``x_range`` [m] (None: the configured bound ``POSITION_BOUND_M``). Other fields: ``limits``."""
        if not (math.isfinite(margin_m) and margin_m >= 0):
            raise ValueError(f"margin_m must be a non-negative finite number, got {margin_m!r}")
        half = 0.5 * road.lane_width
        ys = [road.y_min, road.y_max] + [y + s * half for _, y in road.ramp_shape for s in (-1, 1)]
        if road.ramp_y is not None:
            ys.append(road.ramp_y - half)
        base = cls(**limits)
        return replace(base, y_range=(min(ys) - margin_m, max(ys) + margin_m),
                       x_range=base.x_range if x_range is None else (float(x_range[0]), float(x_range[1])))


def _outside(where: str, value: float, lo: float, hi: float, what: str) -> str | None:
    if lo <= value <= hi:
        return None
    return f"{where}: {value!r} outside [{lo:g}, {hi:g}] ({what})"


def state_problem(state: WorldState, limits: StateLimits) -> str | None:
    """One line naming the first value of ``state`` outside ``limits`` (None: plausible).

    ``state`` must be well-formed (decoded by the codec, or built from finite floats)."""
    dt_lo, dt_hi = limits.dt_range
    problem = _outside("dt", state.dt, dt_lo, dt_hi, "step period [s]")
    if problem:
        return problem
    problem = _outside("time", state.time, -limits.time_tol_steps * state.dt, limits.time_max, "simulation time [s]")
    if problem:
        return problem
    expected = state.step * state.dt
    if abs(state.time - expected) > limits.time_tol_steps * state.dt + 1e-9 * abs(expected):
        return (f"time: {state.time!r} is not step * dt = {state.step} * {state.dt!r} = {expected!r} "
                f"(within {limits.time_tol_steps:g} steps)")
    if len(state.vehicles) > limits.max_vehicles:
        return f"vehicles: {len(state.vehicles)} vehicles, more than {limits.max_vehicles} in one state"
    x_lo, x_hi = limits.x_range
    y_lo, y_hi = limits.y_range
    where = "position [m]: the road's extent plus margin, or the configured bound"
    checks = (
        ("x", x_lo, x_hi, where),
        ("y", y_lo, y_hi, where),
        ("speed", -limits.speed_max, limits.speed_max, "speed [m/s]"),
        ("accel", -limits.accel_max, limits.accel_max, "acceleration [m/s2]"),
        ("heading", -limits.heading_max, limits.heading_max, "heading [rad]"),
        ("length", 0.0, limits.length_max, "vehicle length [m]"),
        ("width", 0.0, limits.width_max, "vehicle width [m]"),
        ("lane_pos", -limits.lane_pos_max, limits.lane_pos_max, "position along the lane [m]"),
        ("lateral_offset", -limits.lateral_offset_max, limits.lateral_offset_max, "offset from the lane centre [m]"),
        ("lane_index", -1, limits.lane_index_max, "lane index, -1 off the road"),
    )
    vehicles = state.vehicles
    for name, lo, hi, what in checks:  # column by column: a NaN fails every comparison
        column = [getattr(v, name) for v in vehicles]
        bad = next((i for i, value in enumerate(column) if not lo <= value <= hi), None)
        if bad is not None:
            return _outside(f"vehicles[{bad}] ({vehicles[bad].id!r}).{name}", column[bad], lo, hi, what)
    return None
