"""riskgame.sumo_scenarios: SUMO scenarios, the human driver population and the co-simulation bridge.

Importing this package needs neither SUMO_HOME nor a running SUMO: executables are located (and
libsumo imported) only when a net is built or a simulation starts.

Public API
----------
Scenarios: :func:`make_scenario`, :data:`SCENARIOS`, :class:`Scenario`, :class:`VehicleSpec`,
:class:`ScenarioFiles`, :class:`ScenarioGeometry`, :class:`RampGeometry`.
Population: :func:`driver_params`, :class:`DriverParams`, :data:`CONSERVATIVE`, :data:`AGGRESSIVE`.
Bridge: :class:`CoSimulation`, :class:`BridgeConfig`, :class:`BridgeCounters`, :func:`run_loop`,
:func:`run_headless`, :class:`RunResult`.
Logs: :func:`read_trajectory_log`, :class:`TrajectoryTable`, :func:`read_events`, :class:`Event`,
:func:`read_collisions`, :class:`Collision`, :func:`read_ssm`, :class:`SsmConflict`, :func:`read_run_json`.
"""

from .binaries import SumoNotFoundError, find_netconvert, find_sumo
from .bridge import (BridgeConfig, BridgeCounters, Controller, CoSimulation, NoDisplayError, RunResult, run_headless,
                     run_loop, sumo_command)
from .geometry import RampGeometry, ScenarioGeometry
from .netbuild import NetBuildError, cache_dir
from .population import AGGRESSIVE, CONSERVATIVE, DriverParams, driver_params
from .runlog import (Collision, Event, SsmConflict, TrajectoryTable, read_collisions, read_events, read_run_json,
                     read_ssm, read_trajectory_log)
from .scenarios import SCENARIOS, Scenario, ScenarioFiles, ScenarioSpec, VehicleSpec, make_scenario

__all__ = [
    "AGGRESSIVE",
    "BridgeConfig",
    "BridgeCounters",
    "CONSERVATIVE",
    "CoSimulation",
    "Collision",
    "Controller",
    "DriverParams",
    "Event",
    "NetBuildError",
    "NoDisplayError",
    "RampGeometry",
    "RunResult",
    "SCENARIOS",
    "Scenario",
    "ScenarioFiles",
    "ScenarioGeometry",
    "ScenarioSpec",
    "SsmConflict",
    "SumoNotFoundError",
    "TrajectoryTable",
    "VehicleSpec",
    "cache_dir",
    "driver_params",
    "find_netconvert",
    "find_sumo",
    "make_scenario",
    "read_collisions",
    "read_events",
    "read_run_json",
    "read_ssm",
    "read_trajectory_log",
    "run_headless",
    "run_loop",
    "sumo_command",
]
