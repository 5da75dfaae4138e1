"""A straight road along +x as the planner sees it: lane centres, edges, an optional on-ramp.

The co-simulation's scenarios describe their geometry with this (``sumo_scenarios`` fills it
from the network); the planner's lane and bound costs read it. Units [m], [m/s].
"""

from __future__ import annotations

from dataclasses import dataclass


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
