"""riskgame: a risk-aware game-theoretic planner for an autonomous vehicle among human drivers.

The entry points, imported on first use (``import riskgame`` itself loads nothing heavy)::

    import riskgame
    road = riskgame.road_for_scenario("merge")
    config = riskgame.PlannerConfig(target_lane=0)
    outcome = riskgame.plan_step(world_state, "ego", road, config, estimates={})

Planning: :class:`PlannerConfig`, :func:`plan_step`, :class:`PlannerLoop` (history, thetas, warm
start: the one planning loop), :class:`CMetricTheta`, :class:`FixedTheta`, :func:`load_config`.
Scenarios and co-simulation: :func:`make_scenario`, :func:`road_for_scenario`,
:class:`CoSimulation`, :func:`run_loop`, :func:`run_headless`.
Solvers: :class:`LQGame`, :func:`solve_riccati`, :func:`solve_ileq`, :func:`iterated_best_response`,
:func:`nash_gap`. Behaviour model: :func:`cmetric`. The command line: :func:`main`.
"""

from __future__ import annotations

import importlib
from importlib import metadata as _metadata

try:
    __version__ = _metadata.version("riskgame")
except _metadata.PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0+unknown"

_EXPORTS = {
    "PlannerConfig": "riskgame.planner.core",
    "plan_step": "riskgame.planner.core",
    "PlanOutcome": "riskgame.planner.core",
    "load_config": "riskgame.planner.config",
    "PlannerLoop": "riskgame.planner.loop",
    "CMetricTheta": "riskgame.planner.cmetric_source",
    "FixedTheta": "riskgame.planner.estimates",
    "run_headless": "riskgame.sumo_scenarios",
    "make_scenario": "riskgame.sumo_scenarios",
    "CoSimulation": "riskgame.sumo_scenarios",
    "run_loop": "riskgame.sumo_scenarios",
    "road_for_scenario": "riskgame.sumo_scenarios.roads",
    "LQGame": "riskgame.solvers.lq_game",
    "solve_riccati": "riskgame.solvers.riccati",
    "solve_ileq": "riskgame.solvers.ileq",
    "iterated_best_response": "riskgame.solvers.ibr",
    "nash_gap": "riskgame.solvers.ibr",
    "cmetric": "riskgame.models.cmetric",
    "WorldState": "riskgame.models.scene",
    "VehicleState": "riskgame.models.scene",
    "main": "riskgame.service.cli",
}

__all__ = sorted(_EXPORTS) + ["__version__"]


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'riskgame' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return __all__
