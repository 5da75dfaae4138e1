"""Sample messages shared by the service tests (one valid message of each schema)."""

from __future__ import annotations

from riskgame.models.scene import (
    HumanEstimate,
    Plan,
    SolverReport,
    TrajectoryPoint,
    VehicleState,
    WorldState,
)
from riskgame.service.codec import VerifyReport


def make_state() -> WorldState:
    return WorldState(
        world="default",
        step=120,
        time=12.0,
        dt=0.1,
        vehicles=(
            VehicleState("ego", "ego", 412.3, -1.6, 24.1, 0.02, 0.4, "main1", 0, 212.3, 0.1, 5.0, 1.8),
            VehicleState("h3", "human", 430.0, 1.6, 27.0, -0.0, -1.25, ":j0_0#1", 1, 3.5, -0.2, 4.5, 1.7),
            # floats that a sloppy codec would not round-trip
            VehicleState("h.4-x_é", "human", 0.1 + 0.2, 5e-324, 1.7976931348623157e308, -3.141592653589793),
        ),
    )


def make_plan() -> Plan:
    return Plan(
        world="default",
        ego="ego",
        step=120,
        time=12.0,
        dt=0.1,
        trajectory=tuple(
            TrajectoryPoint(12.0 + 0.1 * k, 412.3 + 2.4 * k, -1.6, 24.1 + 0.05 * k, 0.02, 0.5)
            for k in range(1, 31)
        ),
        predictions={"h3": (TrajectoryPoint(12.1, 430.0, 1.6, 27.0), TrajectoryPoint(12.2, 432.7, 1.6, 27.0))},
        humans={
            "h3": HumanEstimate(6.2, -1.1, "aggressive", 5.0),
            "h5": HumanEstimate(None, 0.0, "neutral", 0.0),
        },
        theta_ego=0.5,
        solver=SolverReport("ileq", 7, True, 4.1, ("h3",), False, None),
    )


def make_verify() -> VerifyReport:
    return VerifyReport("default", "ego", 120, 3e-9, 1e-8, (1e-10, 2e-10), 6, 850.0)


def make_status() -> dict:
    return {
        "role": "planner",
        "world": "default",
        "id": "ego",
        "uptime_s": 12.5,
        "config": {"horizon": 30, "theta_ego": 0.5, "method": "ileq"},
        "counters": {"plans": 120, "rejected": {"not_json": 2}},
    }


def json_paths(obj: object, prefix: tuple = ()) -> list[tuple]:
    """Every path (keys and list indices) into the JSON value ``obj``, the root excluded."""
    out = [prefix] if prefix else []
    items = obj.items() if isinstance(obj, dict) else enumerate(obj) if isinstance(obj, list) else ()
    for key, value in items:
        out.extend(json_paths(value, prefix + (key,)))
    return out
