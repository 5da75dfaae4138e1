"""RSS safety shield speed: one ego and 20 vehicles on a 3-lane highway, a 30-step (3 s) plan.

Run: ``python -m benchmarks.bench_shield``; prints a table, writes ``benchmarks/results/shield.json``.
Each time is the median wall time of repeated ``shield_plan`` calls in this process (the check
alone on a safe plan, and the check plus the proper response when the shield intervenes), with
the mean CPU time and the machine's load average beside it (wall times on a shared machine
mostly measure the others' load).
"""

from __future__ import annotations

import json
import math
import os
import platform
import time
from pathlib import Path

import numpy as np
from riskgame.models.road import RoadModel
from riskgame.models.scene import Plan, TrajectoryPoint, VehicleState, WorldState
from riskgame.planner.shield import shield_plan

RESULTS = Path(__file__).resolve().parent / "results" / "shield.json"
ROAD = RoadModel(lane_y=(-3.2, 0.0, 3.2), speed_limit=30.0)
LANES = ROAD.lane_y
DT, T = 0.1, 30


def scene(seed: int = 0, leader_gap: float = 60.0, leader_accel: float = 0.0) -> WorldState:
    """The ego in the middle lane at 28 m/s; 20 humans spread over the three lanes within
    +-150 m (about 45 m apart per lane), one of them ``leader_gap`` m ahead of the ego."""
    rng = np.random.default_rng(seed)
    vs = [VehicleState("ego", "ego", 0.0, 0.0, 28.0, 0.0, lane_index=1)]
    vs.append(VehicleState("lead", "human", leader_gap, 0.0, 28.0, 0.0, accel=leader_accel, lane_index=1))
    for i in range(19):
        lane = (0, 2, 1)[i % 3]
        x = (i // 3 - 3) * 45.0 + rng.uniform(-5, 5) + (20.0 if lane != 1 else 0.0)
        if lane == 1 and abs(x) < 80.0:
            x += 160.0 * np.sign(x or 1.0)  # keep the ego's own lane to its leader
        vs.append(VehicleState(f"h{i}", "human", x, LANES[lane], rng.uniform(25, 31), 0.0, lane_index=lane))
    return WorldState("bench", 0, 0.0, DT, tuple(vs))


def cruise(v: float = 28.0, vy: float = 0.0) -> Plan:
    pts = tuple(TrajectoryPoint(t=(k + 1) * DT, x=v * (k + 1) * DT, y=vy * (k + 1) * DT, speed=math.hypot(v, vy),
                                heading=math.atan2(vy, v)) for k in range(T))
    return Plan(world="bench", ego="ego", step=0, time=0.0, dt=DT, trajectory=pts)


def median_time(fn, n: int = 2000, budget_s: float = 5.0) -> float:
    fn()
    times = []
    t_end = time.perf_counter() + budget_s
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
        if time.perf_counter() > t_end:
            break
    return float(np.median(times))


def cpu_time(fn, n: int = 1000) -> float:
    """Mean CPU time [s] of ``fn`` in this process (less sensitive than wall time to other load)."""
    t0 = time.process_time()
    for _ in range(n):
        fn()
    return (time.process_time() - t0) / n


def main(argv=None) -> dict:
    cases = [
        ("safe plan (check only)", scene(), cruise()),
        ("leader brakes 8 m/s2, 20 m ahead", scene(leader_gap=20.0, leader_accel=-8.0), cruise()),
        ("lane change into an occupied lane", scene(), cruise(vy=1.0)),
    ]
    out = {"machine": platform.platform(), "python": platform.python_version(), "vehicles": 20, "steps": T,
           "load_average_1min": os.getloadavg()[0], "cpus": os.cpu_count(), "cases": []}
    print("RSS shield, 1 ego + 20 vehicles, 30-step plan: median [us]")
    print(f"{'case':<36} {'median_us':>10} {'cpu_us':>8} {'intervened':>11} {'rule':>18}")
    for label, state, plan in cases:
        res = shield_plan(plan, state, ROAD)
        t = median_time(lambda plan=plan, state=state: shield_plan(plan, state, ROAD))
        c = cpu_time(lambda plan=plan, state=state: shield_plan(plan, state, ROAD))
        sh = res.shield
        out["cases"].append({"case": label, "median_us": t * 1e6, "cpu_us": c * 1e6, "intervened": sh.intervened,
                             "rule": sh.rule})
        print(f"{label:<36} {t * 1e6:10.1f} {c * 1e6:8.1f} {sh.intervened!s:>11} {sh.rule!s:>18}")
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(out, indent=2) + "\n")
    print(f"\nwrote {RESULTS}")
    return out


if __name__ == "__main__":
    main()
