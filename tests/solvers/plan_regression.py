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
#: (scenario, humans in the game, first step, states) of each case: cold starts and later stretches
SEGMENTS = (("highway", 3, 0, 15), ("highway", 6, 0, 15), ("highway", 6, 100, 15), ("merge", 3, 0, 10),
            ("merge", 3, 60, 15))


def make_loop(humans: int, scenario: str = "highway", **config_changes):
    """The loop ``riskgame serve --scenario highway --lanes 3 --max-humans k --radius 150
    --theta-human 0.5`` runs (``scenario="merge"``: ``riskgame serve --scenario merge --max-humans k
    --theta-human 0.5``, the ego merging into lane 0), with the iteration caps binding instead of
    the clock; ``config_changes``: PlannerConfig fields set over that."""
    from riskgame.planner.core import PlannerConfig
    from riskgame.planner.estimates import FixedTheta
    from riskgame.planner.loop import PlannerLoop
    from riskgame.sumo_scenarios.roads import road_for_scenario

    if scenario == "merge":
        cfg, road = PlannerConfig(max_humans=humans, target_lane=0), road_for_scenario("merge")
    else:
        cfg, road = PlannerConfig(max_humans=humans, radius_m=150.0), road_for_scenario("highway", 3)
    cfg = replace(cfg, ileq=replace(cfg.ileq, time_budget_s=3600.0), **config_changes)
    return PlannerLoop("ego", road, cfg, FixedTheta(0.5), history_s=5.0)


def record_merge(steps: int = 80, seed: int = 0) -> list:
    """World states the merge planner answered in a lock-step SUMO run (3 humans, the plans drive
    the ego; run in a process without another libsumo simulation)."""
    import tempfile

    from riskgame.planner.loop import StateRefused
    from riskgame.sumo_scenarios import CoSimulation, make_scenario, run_loop

    loop, states = make_loop(3, "merge"), []

    def controller(ws):
        if not loop.has_ego(ws):
            return {}
        try:
            out = loop.step(ws)
        except StateRefused:
            return {}
        states.append(ws)
        return {"ego": out.plan}

    with tempfile.TemporaryDirectory(prefix="riskgame-fixture-") as tmp:
        sc = make_scenario("merge", seed, out_dir=Path(tmp), humans=3)
        with CoSimulation(sc, Path(tmp), seed=seed) as sim:
            run_loop(sim, controller, min(steps, sc.steps))
    return states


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


def replan(case: dict, **config_changes) -> list[dict]:
    """The plans of ``case``'s states, warm starts chained (``make_loop``'s ``config_changes``)."""
    loop = make_loop(case["humans"], case.get("scenario", "highway"), **config_changes)
    return [plan_summary(loop.step(state_from(d)).plan) for d in case["states"]]


def write_fixture(states_by_case: dict, path: Path = FIXTURE) -> None:
    """``states_by_case``: (scenario, humans) -> recorded world states (``profile_plan.record``,
    :func:`record_merge`)."""
    cases = []
    for scenario, humans, first, count in SEGMENTS:
        states = [s for s in states_by_case[(scenario, humans)] if first <= s.step < first + count]
        case = {"scenario": scenario, "humans": humans, "states": [_state_dict(s) for s in states]}
        case["plans"] = json.loads(json.dumps(replan(case, converge_on_ego=False)), parse_float=lambda x: round(float(x), 9))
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
