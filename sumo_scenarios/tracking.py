"""The ego's plan-following controller: where the car can get to in one step along its plan.

The bridge drives a planned ego by placing it at the plan's point for the end of the step
(``moveToXY`` and ``setSpeed``). When the plan answers the step just observed (lock step), that
point continues the car's motion, and placing the car there is the ideal controller. A plan that
answers an older state (real time, the planner slower than the step) does not: between the state
it answers and now the car drove the previous plan, so the new plan's point for the end of this
step can lie metres from where the car can be, at another speed. Placing the car there is a
teleport, and the acceleration the next state reports (the speed's change) is then tens of m/s2,
which the next plan takes as the car's current acceleration. Measured before this module (10
egos, 100 humans, real time, 2 cores): jumps growing from 0.3 to 7 m and 20 m within 15 s, 13
contacts of one ego with two humans.

A point within reach is taken as it is; otherwise the car follows the plan's *path* the way a
tracking controller would:

1. Reach test, from the car's state ``(p, v, h)`` at the start of the step and the plan's point
   ``(p*, v*, h*)`` for its end (``dt`` later): the point is within reach when
   ``|p* - p - dt/2 (v u(h) + v* u(h*))| <= tol_m`` (the trapezoid of the two velocities; the
   planner's own double integrator steps exactly so: about 1e-3 m in lock step, from the logged
   precision) and ``-decel <= (v* - v) / dt <= accel`` (slack ``accel_slack``: a heading change
   moves the speed by up to the lateral acceleration times the heading).
2. Otherwise: project ``p`` onto the plan's polyline (arc length ``s0``, signed lateral offset
   ``d0``, left positive) and read the plan's speed ``v_s`` and acceleration ``a_s`` where the car
   will be (``s0 + v dt``). The car's acceleration is the plan's there plus a speed correction,
   ``a_s + (v_s - v) / speed_time_s``, changed from the car's current acceleration by at most
   ``jerk dt`` and kept within ``[-decel, accel]`` (the car's SUMO vType: ``accel``,
   ``emergencyDecel``). The car advances ``ds = dt (v + v1) / 2`` along the path and closes the
   lateral offset by at most ``lateral_speed * dt``; the heading is the path's there. Beyond the
   path's ends the path extends straight along its end headings.

So the car never moves faster, brakes harder or changes its acceleration faster than a car can,
and a late plan is followed where the planner meant the car to drive, at the speed it meant there
(a time-indexed catch-up would chase a point metres ahead). A dead-beat speed correction (the
whole speed error in one step) was tried first: on 10 egos in real time it switched between full
throttle and emergency braking from step to step, and the state sent back carried that.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from riskgame.models.scene import TrajectoryPoint

__all__ = ["TrackingLimits", "track_step"]


@dataclass(frozen=True)
class TrackingLimits:
    """Limits of the plan-following controller of one ego."""

    accel: float  # [m/s2] largest forward acceleration (SUMO vType ``accel``)
    decel: float  # [m/s2] largest braking (SUMO vType ``emergencyDecel``), positive
    tol_m: float = 0.2  # [m] a plan point this close to the kinematic continuation is within reach
    accel_slack: float = 1.5  # [m/s2] on the speed's change in the reach test (heading changes)
    lateral_speed: float = 1.0  # [m/s] largest lateral correction towards the plan's path
    jerk: float = 10.0  # [m/s3] largest change of the acceleration (models.vehicle: jerk_max)
    speed_time_s: float = 0.5  # [s] time constant of the speed correction towards the plan's

    def __post_init__(self):
        for name in ("accel", "decel", "tol_m", "lateral_speed", "jerk", "speed_time_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"tracking limits: {name} must be a positive number, got {v!r}")
        if not (math.isfinite(self.accel_slack) and self.accel_slack >= 0):
            raise ValueError(f"tracking limits: accel_slack must be >= 0, got {self.accel_slack!r}")


def _reach_error(x: float, y: float, v: float, h: float, pt: TrajectoryPoint, dt: float) -> float:
    """|p* - (p + dt/2 (v u(h) + v* u(h*)))| [m]."""
    xh = x + 0.5 * dt * (v * math.cos(h) + pt.speed * math.cos(pt.heading))
    yh = y + 0.5 * dt * (v * math.sin(h) + pt.speed * math.sin(pt.heading))
    return math.hypot(pt.x - xh, pt.y - yh)


def _segments(path: tuple[TrajectoryPoint, ...]) -> list[tuple[float, TrajectoryPoint, TrajectoryPoint, float]]:
    """(arc length at the start, a, b, length) of every segment of non-zero length."""
    out, s = [], 0.0
    for a, b in zip(path, path[1:]):
        L = math.hypot(b.x - a.x, b.y - a.y)
        if L > 1e-9:
            out.append((s, a, b, L))
            s += L
    return out


def _project(segs, x: float, y: float) -> tuple[float, float]:
    """(arc length, signed lateral offset, left positive) of (x, y) on the polyline; before the
    first and after the last segment along their straight extensions."""
    best = None
    for k, (s, a, b, L) in enumerate(segs):
        ux, uy = (b.x - a.x) / L, (b.y - a.y) / L
        along = (x - a.x) * ux + (y - a.y) * uy
        lat = -(x - a.x) * uy + (y - a.y) * ux
        if k > 0:
            along = max(along, 0.0)
        if k < len(segs) - 1:
            along = min(along, L)
        px, py = a.x + along * ux, a.y + along * uy
        d2 = (x - px) ** 2 + (y - py) ** 2
        if best is None or d2 < best[0]:
            best = (d2, s + along, lat)
    return best[1], best[2]


def _at(segs, s: float) -> tuple[float, float, float, float, float]:
    """(x, y, heading, speed, acceleration) on the polyline at arc length s (extended straight
    past the ends; speed and acceleration held there)."""
    k = 0
    while k < len(segs) - 1 and s > segs[k][0] + segs[k][3]:
        k += 1
    s0, a, b, L = segs[k]
    w = (s - s0) / L
    wc = min(max(w, 0.0), 1.0)
    x = a.x + w * (b.x - a.x)
    y = a.y + w * (b.y - a.y)
    return (x, y, math.atan2(b.y - a.y, b.x - a.x), a.speed + wc * (b.speed - a.speed),
            a.accel + wc * (b.accel - a.accel))


def _acceleration(a_cmd: float, a_now: float, dt: float, limits: TrackingLimits) -> float:
    """``a_cmd`` within ``jerk dt`` of ``a_now`` and within ``[-decel, accel]``."""
    da = limits.jerk * dt
    a = max(a_now - da, min(a_now + da, a_cmd))
    return max(-limits.decel, min(limits.accel, a))


def track_step(x: float, y: float, v: float, h: float, a_now: float, pt: TrajectoryPoint,
               path: tuple[TrajectoryPoint, ...], dt: float, limits: TrackingLimits) -> tuple[TrajectoryPoint, float]:
    """The car's state at the end of one step of ``dt`` [s] following its plan.

    ``(x, y, v, h, a_now)``: the car's centre [m], speed [m/s], heading [rad] and acceleration
    [m/s2] now (non-finite: 0); ``pt``: the plan's
    point for the end of the step; ``path``: the plan's points in time order (the polyline it
    drives). Returns ``(point, error)``: ``pt`` itself when it is within reach (module
    docstring), else the tracked point; ``error`` [m] is the distance of ``pt`` from the
    kinematic continuation (the jump placing the car at ``pt`` would make).
    """
    err = _reach_error(x, y, v, h, pt, dt)
    a_need = (pt.speed - v) / dt
    if err <= limits.tol_m and -limits.decel - limits.accel_slack <= a_need <= limits.accel + limits.accel_slack:
        return pt, err
    a_now = a_now if math.isfinite(a_now) else 0.0
    segs = _segments(path)
    if not segs:  # the plan stands still at one point: brake towards it along the heading
        v1 = max(0.0, v + _acceleration(-v / limits.speed_time_s, a_now, dt, limits) * dt)
        ds = 0.5 * (v + v1) * dt
        return TrajectoryPoint(t=pt.t, x=x + ds * math.cos(h), y=y + ds * math.sin(h), speed=v1, heading=h,
                               accel=(v1 - v) / dt), err
    s0, d0 = _project(segs, x, y)
    _, _, _, v_s, a_s = _at(segs, s0 + v * dt)
    v1 = max(0.0, v + _acceleration(a_s + (v_s - v) / limits.speed_time_s, a_now, dt, limits) * dt)
    s1 = s0 + 0.5 * (v + v1) * dt
    step = limits.lateral_speed * dt
    d1 = d0 - max(-step, min(step, d0))
    px, py, ph, _, _ = _at(segs, s1)
    return TrajectoryPoint(t=pt.t, x=px - d1 * math.sin(ph), y=py + d1 * math.cos(ph), speed=v1, heading=ph,
                           accel=(v1 - v) / dt), err
