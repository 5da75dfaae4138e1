"""Scenario geometry for the planner's lane model, read from the built SUMO net.

Both scenarios are straight roads along +x, so a lane is a line ``y = const``. The values are
read from the lane shapes of the net netconvert built (the XML sources are the single source of
truth) with SUMO's own reader, ``sumolib.net.readNet``, and returned in a small frozen
:class:`ScenarioGeometry`.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

Point = tuple[float, float]


@dataclass(frozen=True)
class RampGeometry:
    """An on-ramp feeding an acceleration lane parallel to the main road (``merge``)."""

    edge: str  # SUMO edge id of the ramp
    shape: tuple[Point, ...]  # [m] centre line of the ramp lane, from its start to its end
    speed_limit: float  # [m/s] on the ramp
    acc_edge: str  # SUMO edge holding the acceleration lane (as its lane 0)
    acc_lane_y: float  # [m] centre line of the acceleration lane
    acc_lane_start_x: float  # [m] where the acceleration lane begins
    acc_lane_end_x: float  # [m] where it ends; the ego must be in the main road's lane 0 by here

    @property
    def start(self) -> Point:
        return self.shape[0]

    @property
    def end(self) -> Point:
        return self.shape[-1]


@dataclass(frozen=True)
class ScenarioGeometry:
    """Main-road lane model of a straight scenario (all values in the net's x/y, SI units).

    ``lane_centers_y[i]`` is the centre of main-road lane ``i``, counted from the right (0 =
    rightmost, as SUMO counts on the main road's edges). On a section with an extra
    acceleration lane SUMO's ``lane_index`` is shifted by one (the acceleration lane is index 0
    there), so a planner should use ``y``, not ``lane_index``, to tell lanes apart.
    """

    lane_centers_y: tuple[float, ...]  # [m] rightmost first
    lane_width: float  # [m]
    road_y_min: float  # [m] right edge of the main carriageway (acceleration lane excluded)
    road_y_max: float  # [m] left edge
    x_min: float  # [m] start of the main road
    x_max: float  # [m] end of the main road
    speed_limit: float  # [m/s] on the main road
    merge_x: float | None = None  # [m] end of the acceleration lane (merge scenario), else None
    ramp: RampGeometry | None = None

    @property
    def lanes(self) -> int:
        return len(self.lane_centers_y)

    def nearest_lane(self, y: float) -> int:
        """Index of the main-road lane whose centre is closest to ``y``."""
        return min(range(self.lanes), key=lambda i: abs(self.lane_centers_y[i] - y))

    def to_dict(self) -> dict:
        return asdict(self)


def read_lanes(net_file: Path) -> dict[str, dict[int, dict]]:
    """edge id -> lane index -> ``{"shape", "width", "speed"}`` for the non-internal edges
    (``sumolib.net.readNet``; shapes as (x, y) tuples in the net's coordinates)."""
    import sumolib

    net = sumolib.net.readNet(str(net_file), withInternal=False)
    edges: dict[str, dict[int, dict]] = {}
    for edge in net.getEdges():
        edges[edge.getID()] = {
            lane.getIndex(): {
                "shape": tuple((float(x), float(y)) for x, y, *_ in lane.getShape()),
                "width": float(lane.getWidth()),
                "speed": float(lane.getSpeed()),
            }
            for lane in edge.getLanes()
        }
    return edges


def straight_road_geometry(net_file: Path, main_edges: tuple[str, ...]) -> ScenarioGeometry:
    """Geometry of a straight road made of ``main_edges`` (in driving order, same lane count)."""
    lanes = read_lanes(net_file)
    first = lanes[main_edges[0]]
    centers = tuple(first[i]["shape"][0][1] for i in sorted(first))
    width = first[0]["width"]
    return ScenarioGeometry(
        lane_centers_y=centers,
        lane_width=width,
        road_y_min=min(centers) - width / 2,
        road_y_max=max(centers) + width / 2,
        x_min=first[0]["shape"][0][0],
        x_max=lanes[main_edges[-1]][0]["shape"][-1][0],
        speed_limit=first[0]["speed"],
    )


def merge_geometry(net_file: Path, main_edges: tuple[str, ...], ramp_edge: str, acc_edge: str) -> ScenarioGeometry:
    """Geometry of a straight road with an on-ramp into an acceleration lane (lane 0 of ``acc_edge``)."""
    base = straight_road_geometry(net_file, main_edges)
    lanes = read_lanes(net_file)
    acc = lanes[acc_edge][0]["shape"]
    ramp_lane = lanes[ramp_edge][0]
    ramp = RampGeometry(
        edge=ramp_edge,
        shape=ramp_lane["shape"],
        speed_limit=ramp_lane["speed"],
        acc_edge=acc_edge,
        acc_lane_y=acc[0][1],
        acc_lane_start_x=acc[0][0],
        acc_lane_end_x=acc[-1][0],
    )
    return ScenarioGeometry(
        lane_centers_y=base.lane_centers_y,
        lane_width=base.lane_width,
        road_y_min=base.road_y_min,
        road_y_max=base.road_y_max,
        x_min=base.x_min,
        x_max=base.x_max,
        speed_limit=base.speed_limit,
        merge_x=ramp.acc_lane_end_x,
        ramp=ramp,
    )
