"""The planner-path regression fixture: world states recorded in lock-step runs of the bench_loop
highway scene (``benchmarks.profile_plan``) and the plans the planner made for them, so a
performance change of the solver path can be checked to leave every plan as it was.

``write_fixture(states_by_humans, path)`` plans the states with :func:`make_loop` (the service's
settings for the scene, iteration caps binding, never the clock) and writes states and plans;
``replan(case)`` plans a case's states again with the code as it is now.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np

FIXTURE = Path(__file__).resolve().parent / "data" / "plan_regression.json"
#: (humans in the game, first step, states) of each case: a cold start and a later stretch
SEGMENTS = ((3, 0, 15), (6, 0, 15), (6, 100, 15))


def make_loop(humans: int):
    """The loop ``riskgame serve --scenario highway --lanes 3 --max-humans k --radius 150
    --theta-human 0.5`` runs, with the iteration caps binding instead of the clock."""
    from riskgame.planner.core import PlannerConfig
    from riskgame.planner.estimates import FixedTheta
    from riskgame.planner.loop import PlannerLoop
    from riskgame.sumo_scenarios.roads import road_for_scenario

    cfg = PlannerConfig(max_humans=humans, radius_m=150.0)
    cfg = replace(cfg, ileq=replace(cfg.ileq, time_budget_s=3600.0))
    return PlannerLoop("ego", road_for_scenario("highway", 3), cfg, FixedTheta(0.5), history_s=5.0)


def _rounded(v):
    return round(v, 6) if isinstance(v, float) else v


def _state_dict(ws) -> dict:
    """The state with its numbers rounded to 1e-6 (the fixture plans the rounded states)."""
    return {"world": ws.world, "step": ws.step, "time": ws.time, "dt": ws.dt,
            "vehicles": [{k: _rounded(x) for k, x in dataclasses.asdict(v).items()} for v in ws.vehicles]}


def state_from(d: dict):
    from riskgame.models.scene import VehicleState, WorldState

    return WorldState(d["world"], d["step"], d["time"], d["dt"], tuple(VehicleState(**v) for v in d["vehicles"]))


def plan_summary(plan) -> dict:
    """What the check compares: the ego's trajectory [T, 5] (x, y, speed, heading, accel), each
    prediction's positions [T, 2], the solver's and the shield's report."""
    traj = [[p.x, p.y, p.speed, p.heading, p.accel] for p in plan.trajectory]
    preds = {h: [[p.x, p.y] for p in pts] for h, pts in plan.predictions.items()}
    s, sh = plan.solver, plan.shield
    return {"trajectory": traj, "predictions": preds, "iterations": s.iterations, "converged": s.converged,
            "fallback": s.fallback, "shrunk": list(s.breakdown_clamped),
            "theta_game": s.theta_game, "shield_rule": sh.rule if sh and sh.intervened else None}


def replan(case: dict) -> list[dict]:
    loop = make_loop(case["humans"])
    return [plan_summary(loop.step(state_from(d)).plan) for d in case["states"]]


def write_fixture(states_by_humans: dict, path: Path = FIXTURE) -> None:
    cases = []
    for humans, first, count in SEGMENTS:
        states = [s for s in states_by_humans[humans] if first <= s.step < first + count]
        case = {"humans": humans, "states": [_state_dict(s) for s in states]}
        case["plans"] = json.loads(json.dumps(replan(case)), parse_float=lambda x: round(float(x), 9))
        cases.append(case)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"cases": cases}, separators=(",", ":")) + "\n")


def largest_difference(ref: dict, new: dict) -> float:
    """Largest absolute difference of the compared numbers ([m], [m/s], [rad], [m/s2]); inf when
    the plans differ in shape or in a discrete outcome."""
    for key in ("iterations", "converged", "fallback", "shrunk", "shield_rule"):
        if ref[key] != new[key]:
            return math.inf
    if set(ref["predictions"]) != set(new["predictions"]) or set(ref["theta_game"]) != set(new["theta_game"]):
        return math.inf
    a = [np.asarray(ref["trajectory"])] + [np.asarray(ref["predictions"][h]) for h in sorted(ref["predictions"])]
    b = [np.asarray(new["trajectory"])] + [np.asarray(new["predictions"][h]) for h in sorted(ref["predictions"])]
    if any(x.shape != y.shape for x, y in zip(a, b)):
        return math.inf
    d = max(float(np.max(np.abs(x - y))) if x.size else 0.0 for x, y in zip(a, b))
    th = max((abs(ref["theta_game"][k] - new["theta_game"][k]) for k in ref["theta_game"]), default=0.0)
    return max(d, th)
