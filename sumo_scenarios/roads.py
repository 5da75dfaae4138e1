"""The planner's road model of a registered scenario, read from its built SUMO network."""

from __future__ import annotations

from riskgame.models.road import RoadModel


def road_from_geometry(geom) -> RoadModel:
    """``sumo_scenarios.geometry.ScenarioGeometry`` -> ``RoadModel``."""
    ramp = geom.ramp
    return RoadModel(lane_y=tuple(geom.lane_centers_y), lane_width=geom.lane_width,
                     ramp_y=None if ramp is None else ramp.acc_lane_y,
                     ramp_end_x=None if ramp is None else ramp.acc_lane_end_x,
                     speed_limit=geom.speed_limit,
                     ramp_speed_limit=None if ramp is None else ramp.speed_limit,
                     ramp_shape=() if ramp is None else tuple(ramp.shape[:-1]) + ((ramp.acc_lane_start_x, ramp.acc_lane_y),))


def road_for_scenario(name: str, lanes: int | None = None) -> RoadModel:
    """The road of scenario ``name`` (ValueError naming the problem for an unknown name or bad lanes)."""
    import tempfile

    from .scenarios import make_scenario

    params = {} if lanes is None else {"lanes": lanes}
    try:
        with tempfile.TemporaryDirectory(prefix="riskgame-road-") as tmp:
            from pathlib import Path
            scenario = make_scenario(name, 0, out_dir=Path(tmp), **params)
    except (ValueError, TypeError) as exc:
        raise ValueError(str(exc)) from None
    return road_from_geometry(scenario.geometry)
