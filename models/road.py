"""A straight road along +x as the planner sees it: lane centres, edges, an optional on-ramp.

The co-simulation's scenarios describe their geometry with this (``sumo_scenarios`` fills it
from the network); the planner's lane and bound costs read it. Units [m], [m/s].
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class RoadModel:
    """lane_y: centre y of each through lane, index 0 the rightmost (SUMO's lane index);
    lane_width; ramp_y / ramp_end_x: centre of a parallel acceleration lane right of lane 0 that
    ends at ramp_end_x (None when there is no ramp); ramp_shape: the on-ramp's centre line
    ((x, y) points, increasing x) up to where the acceleration lane starts, at ``ramp_shape[-1]``;
    speed_limit."""

    lane_y: tuple[float, ...]
    lane_width: float = 3.2
    ramp_y: float | None = None
    ramp_end_x: float | None = None
    speed_limit: float = 30.0
    ramp_shape: tuple[tuple[float, float], ...] = ()
    ramp_speed_limit: float | None = None  # [m/s] on the ramp (before the acceleration lane)

    def __post_init__(self):
        ys = tuple(float(y) for y in self.lane_y)
        if not ys:
            raise ValueError("lane_y: at least one lane")
        if any(b <= a for a, b in zip(ys, ys[1:])):
            raise ValueError("lane_y: lane 0 is the rightmost; centres must increase with the index")
        object.__setattr__(self, "lane_y", ys)
        shape = tuple((float(x), float(y)) for x, y in self.ramp_shape)
        if any(b[0] <= a[0] for a, b in zip(shape, shape[1:])):
            raise ValueError("ramp_shape: x must increase along the ramp")
        object.__setattr__(self, "ramp_shape", shape)

    @property
    def acc_start_x(self) -> float | None:
        """Where the acceleration lane begins (the ramp's last point), if there is a ramp."""
        return self.ramp_shape[-1][0] if self.ramp_shape else None

    def on_ramp_side(self, y: float) -> bool:
        """Is y right of the main carriageway (on the ramp or its acceleration lane)?"""
        return self.ramp_y is not None and y < self.y_min

    @property
    def y_max(self) -> float:
        """Left edge of the leftmost lane."""
        return self.lane_y[-1] + 0.5 * self.lane_width

    @property
    def y_min(self) -> float:
        """Right edge of lane 0 (the ramp, where there is one, lies below it)."""
        return self.lane_y[0] - 0.5 * self.lane_width

    @property
    def ramp_y_min(self) -> float | None:
        return None if self.ramp_y is None else self.ramp_y - 0.5 * self.lane_width

    def nearest_lane(self, y: float) -> int:
        """Index of the through lane whose centre is nearest to y (-1 for the ramp)."""
        cands = list(self.lane_y) + ([self.ramp_y] if self.ramp_y is not None else [])
        d = [abs(y - c) for c in cands]
        k = min(range(len(d)), key=d.__getitem__)  # the first of equals, as argmin (0 for a NaN y)
        return -1 if k == len(self.lane_y) else k

    def across_ramp(self, x, y) -> np.ndarray:
        """y as on the ramp laid straight along its acceleration lane [m]: on the ramp proper
        (right of the carriageway, x before ``acc_start_x``) the offset from the ramp's centre
        line (``ramp_shape``) at x plus ``ramp_y``, elsewhere y itself (continuous where the ramp
        meets its acceleration lane). Two cars on the ramp's slope are this far apart across it;
        in y they are also apart by the slope times their distance. Arrays broadcast."""
        x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
        xs, shift = self.ramp_shift()
        if xs.size == 0:
            return y + 0.0 * x
        proper = (y < self.y_min) & (x < xs[-1])
        return np.where(proper, y - np.interp(x, xs, shift), y)

    def ramp_shift(self) -> tuple[np.ndarray, np.ndarray]:
        """The lateral shift that lays the on-ramp straight along its acceleration lane: (x [P],
        s [P]) with s = ramp centre line - ``ramp_y`` at the points of ``ramp_shape`` (0 at its
        last point, where the acceleration lane begins), so y - s(x) is ``across_ramp``'s y for
        a car on the ramp; empty without a ramp shape."""
        if self.ramp_y is None or len(self.ramp_shape) < 2:
            return np.zeros(0), np.zeros(0)
        xs, ys = (np.array(c, dtype=float) for c in zip(*self.ramp_shape))
        return xs, ys - self.ramp_y

    def ramp_path(self, a_lat: float, step: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
        """The on-ramp's centre line as a car drives it at the ramp's speed limit v (the road's
        where the ramp has none) within ``a_lat`` [m/s2] across its path: ``ramp_shape`` with
        every corner rounded to an arc of radius v^2 / a_lat (``fillet``), as (x [P], y [P])
        read-only arrays; empty without a ramp shape. (A SUMO ramp is a polyline: its corners ask
        for an instant turn, which no lateral bound can follow; the car would leave the lane on
        the outside.)"""
        if not a_lat > 0:
            raise ValueError("ramp path: a_lat must be positive")
        v = self.ramp_speed_limit if self.ramp_speed_limit is not None else self.speed_limit
        return _ramp_path(self.ramp_shape, max(float(v), 1.0) ** 2 / float(a_lat), float(step))


def fillet(points, radius: float, step: float = 2.0) -> np.ndarray:
    """The polyline ``points`` [P, 2] [m] with each interior vertex replaced by a circular arc
    tangent to both of its segments, of ``radius`` [m] or smaller where a segment is short (each
    tangent point stays within the half of its segment next to the vertex), sampled every
    ``step`` [m] of arc or finer; [Q, 2]. A polyline's corner asks for an instant turn: at speed v
    the arc needs ``v^2 / radius`` of lateral acceleration, and it passes inside the vertex by
    ``r (1 / cos(phi / 2) - 1)`` (phi the turn, r the arc's radius)."""
    P = np.asarray(points, dtype=float).reshape(-1, 2)
    if not (radius > 0 and step > 0):
        raise ValueError("fillet: radius and step must be positive")
    if len(P) < 3:
        return P.copy()
    out = [P[0]]
    for a, b, c in zip(P, P[1:], P[2:]):
        la, lc = float(np.hypot(*(b - a))), float(np.hypot(*(c - b)))
        if la == 0.0 or lc == 0.0:
            out.append(b)
            continue
        u, v = (b - a) / la, (c - b) / lc
        phi = math.atan2(u[0] * v[1] - u[1] * v[0], float(u @ v))  # the turn, + to the left
        if abs(phi) < 1e-9:
            out.append(b)
            continue
        half = math.tan(0.5 * abs(phi))
        t = min(radius * half, 0.5 * la, 0.5 * lc)
        r = t / half
        p0 = b - t * u
        sgn = math.copysign(1.0, phi)
        centre = p0 + sgn * r * np.array([-u[1], u[0]])
        h0 = math.atan2(u[1], u[0])
        k = max(2, math.ceil(r * abs(phi) / step))
        h = h0 + phi * np.linspace(0.0, 1.0, k + 1)
        out.extend(centre + sgn * r * np.stack([np.sin(h), -np.cos(h)], axis=1))
    out.append(P[-1])
    Q = np.array(out)
    keep = np.concatenate([[True], np.hypot(*np.diff(Q, axis=0).T) > 1e-9])  # tangent points on a vertex
    return Q[keep]


@functools.lru_cache(maxsize=64)
def _ramp_path(shape: tuple, radius: float, step: float) -> tuple[np.ndarray, np.ndarray]:
    Q = fillet(shape, radius, step) if shape else np.zeros((0, 2))
    xs, ys = Q[:, 0].copy(), Q[:, 1].copy()
    xs.setflags(write=False)
    ys.setflags(write=False)
    return xs, ys
