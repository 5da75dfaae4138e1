"""A second, independent driver population: highway-env (the simulator of Chandra et al.), written as NGSIM.

highway-env (``pip install riskgame[validation]``; Leurent, *An environment for autonomous driving
decision-making*, 2018) drives every vehicle with its own IDM car-following and MOBIL lane-change
model. Each vehicle gets a known aggressiveness ``a`` in [0, 1] that interpolates linearly between
two clearly different driver classes:

| parameter (highway-env name) | defensive, a = 0 | aggressive, a = 1 | meaning |
|---|---|---|---|
| ``target_speed`` | 22 | 34 | desired speed [m/s] |
| ``TIME_WANTED`` | 2.2 | 0.7 | IDM desired time headway [s] |
| ``DISTANCE_WANTED`` | 12 | 6 | IDM standstill distance, front to front [m] (length 5 m included) |
| ``COMFORT_ACC_MAX`` | 1.5 | 4.5 | IDM acceleration [m/s2] |
| ``COMFORT_ACC_MIN`` | -3 | -6 | IDM comfortable deceleration [m/s2] |
| ``POLITENESS`` | 0.8 | 0.0 | MOBIL politeness [-] |
| ``LANE_CHANGE_MIN_ACC_GAIN`` | 0.6 | 0.05 | MOBIL threshold [m/s2] |
| ``LANE_CHANGE_DELAY`` | 2.0 | 0.5 | time between lane-change decisions [s] |

The road is highway-env's straight multi-lane road (4 m lanes, speed limit 30 m/s); vehicles start
in a block at the given density with a random lane and a speed near their desired one, and the
scene is stepped at 10 Hz (``road.act(); road.step(0.1)``, as highway-env's ``simulation_frequency``).
Nothing here was tuned on the metric: the parameters were fixed from highway-env's defaults (its
``IDMVehicle`` sits between the two anchors) before any score was computed.

The trajectories are written in the NGSIM vehicle-trajectory format (feet, ft/s, 10 Hz; ``Local_X``
lateral, ``Local_Y`` longitudinal, ``Lane_ID`` 1-based) and read back through
``models.trajectory_io.read_ngsim``, so the scoring path is the one for real NGSIM data.
"""

from __future__ import annotations

import csv
import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from riskgame.models.trajectory_io import FEET

DT = 0.1  # [s] 10 Hz, NGSIM's frame period
SPEED_LIMIT = 30.0  # [m/s] highway-env's straight road default

DEFENSIVE = {"target_speed": 22.0, "TIME_WANTED": 2.2, "DISTANCE_WANTED": 12.0, "COMFORT_ACC_MAX": 1.5,
             "COMFORT_ACC_MIN": -3.0, "POLITENESS": 0.8, "LANE_CHANGE_MIN_ACC_GAIN": 0.6, "LANE_CHANGE_DELAY": 2.0}
AGGRESSIVE = {"target_speed": 34.0, "TIME_WANTED": 0.7, "DISTANCE_WANTED": 6.0, "COMFORT_ACC_MAX": 4.5,
              "COMFORT_ACC_MIN": -6.0, "POLITENESS": 0.0, "LANE_CHANGE_MIN_ACC_GAIN": 0.05, "LANE_CHANGE_DELAY": 0.5}


@dataclass(frozen=True, order=True)
class HighwayEnvRun:
    """One highway-env scene: lanes, density [veh/km/lane], vehicles, duration [s], seed."""

    seed: int
    lanes: int
    density: float
    vehicles: int = 24
    duration_s: float = 40.0

    @property
    def key(self) -> str:
        return f"highwayenv_lanes{self.lanes}_dens{self.density:g}_seed{self.seed}"


def driver_parameters(a: float) -> dict[str, float]:
    """highway-env IDM/MOBIL parameters of aggressiveness ``a`` in [0, 1] (linear between the anchors)."""
    if not 0.0 <= a <= 1.0:
        raise ValueError(f"aggressiveness must be in [0, 1], got {a}")
    return {k: (1.0 - a) * DEFENSIVE[k] + a * AGGRESSIVE[k] for k in DEFENSIVE}


def available() -> str | None:
    """None if highway-env can be imported, else the reason (one line)."""
    try:
        import highway_env  # noqa: F401
    except Exception as exc:  # ImportError, or a broken dependency (pygame, gymnasium)
        return f"highway-env is not importable ({type(exc).__name__}: {exc}); pip install 'riskgame[validation]'"
    return None


def simulate(run: HighwayEnvRun, path: str | Path) -> dict[str, float]:
    """Drive one scene and write it to ``path`` as NGSIM CSV; returns ``{vehicle id: aggressiveness}``."""
    from highway_env.road.road import Road, RoadNetwork
    from highway_env.vehicle.behavior import IDMVehicle

    rng = np.random.default_rng(np.random.SeedSequence([run.seed, run.lanes, int(run.density * 10)]))
    net = RoadNetwork.straight_road_network(run.lanes, length=20000.0, speed_limit=SPEED_LIMIT)
    road = Road(network=net, np_random=np.random.RandomState(run.seed), record_history=False)
    n = run.vehicles
    a = rng.uniform(0.0, 1.0, n)
    spacing = 1000.0 / run.density / run.lanes  # [m] between consecutive vehicles of the block
    order = rng.permutation(n)
    truth: dict[str, float] = {}
    for k in range(n):
        lane_id = int(rng.integers(run.lanes))
        s = 200.0 + order[k] * spacing + rng.uniform(-0.2, 0.2) * spacing
        lane = net.get_lane(("0", "1", lane_id))
        p = driver_parameters(float(a[k]))
        v = IDMVehicle(road, lane.position(s, 0.0), lane.heading_at(s), speed=min(p["target_speed"], 25.0),
                       target_speed=p["target_speed"], target_lane_index=("0", "1", lane_id))
        for name, value in p.items():
            if name != "target_speed":
                setattr(v, name, value)  # instance attributes shadow IDMVehicle's class-level defaults
        v.lane_index = ("0", "1", lane_id)
        v.lane = lane
        road.vehicles.append(v)
        truth[str(k + 1)] = float(a[k])
    steps = int(round(run.duration_s / DT))
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["Vehicle_ID", "Frame_ID", "Local_X", "Local_Y", "v_Vel", "Lane_ID"])
        for step in range(steps):
            for k, v in enumerate(road.vehicles):
                w.writerow([k + 1, step, f"{v.position[1] / FEET:.3f}", f"{v.position[0] / FEET:.3f}",
                            f"{v.speed / FEET:.3f}", int(v.lane_index[2]) + 1])
            road.act()
            road.step(DT)
    return truth


def run_to_ngsim(run: HighwayEnvRun, out_dir: str | Path) -> tuple[Path, dict[str, float]]:
    """Simulate ``run`` into ``out_dir/<key>.csv`` (and the truth beside it as JSON)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"{run.key}.csv"
    truth = simulate(run, path)
    (out_dir / f"{run.key}.truth.json").write_text(json.dumps({"run": asdict(run), "aggressiveness": truth}))
    return path, truth
