"""The SUMO merge with two egos (claims 3-4 in closed loop with both agents planned): agent 1
(``ego``) on the ramp, agent 2 (``ego2``) in the target lane in the human ``h0``'s place, each
planned by its own planner with its own theta and its estimate of the other's theta, in one SUMO
co-simulation in lock-step.

The two planners are two independent planning loops in this process (the batch adapter, as every
experiment here; the planner service runs the same ``plan_step`` over Zenoh): each sees the whole
world state, solves its own game, and only its own plan drives its car. Pure of clocks: the solver
runs on iteration limits only.
"""

from __future__ import annotations

import math
import tempfile
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

from riskgame.models.scene import HumanEstimate, WorldState
from riskgame.planner.core import PlannerConfig, WarmStart, plan_step
from riskgame.sumo_scenarios import CoSimulation, make_scenario, read_events, read_trajectory_log, run_loop
from riskgame.sumo_scenarios.roads import road_from_geometry

from . import metrics
from .run_report import summarize_run

AGENT_1, AGENT_2 = "ego", "ego2"


@dataclass
class TwoEgoController:
    """``controller(WorldState) -> {ego: Plan}`` planning both egos, each with its own game."""

    road: object
    configs: dict  # ego id -> PlannerConfig (its own theta)
    beliefs: dict  # ego id -> {other id: theta it assumes}
    warm: dict = field(default_factory=dict)
    plans: int = 0
    fallback_plans: int = 0
    shrunk_plans: int = 0

    def __call__(self, ws: WorldState) -> dict:
        present = ws.by_id()
        out = {}
        for ego, cfg in self.configs.items():
            if ego not in present:
                continue
            est = {h: HumanEstimate(cmetric=None, theta=t, cls="given") for h, t in self.beliefs[ego].items()}
            warm = self.warm.get(ego)
            warm = warm if warm is not None and warm.step == ws.step - 1 else None
            res = plan_step(ws, ego, self.road, cfg, est, warm)
            self.warm[ego] = res.warm if isinstance(res.warm, WarmStart) else None
            self.plans += 1
            self.fallback_plans += int(res.plan.solver.fallback)
            self.shrunk_plans += int(bool(res.plan.solver.breakdown_clamped))
            out[ego] = res.plan
        return out


def _given(belief, truth: float) -> float:
    return truth if belief is None else float(belief)


def run_two_egos(params: dict) -> dict:
    """One cell: ``theta_1``, ``theta_2``, ``seed``, ``human_offset_m`` (agent 2's start),
    ``duration_s``, ``humans`` (background count + 1, as ``merge``'s), and optionally ``belief_1``
    (what agent 2 assumes of agent 1) and ``belief_2`` (what agent 1 assumes of agent 2; default:
    the truth)."""
    t0 = time.perf_counter()
    t1, t2 = float(params["theta_1"]), float(params["theta_2"])
    with tempfile.TemporaryDirectory(prefix="riskgame-two-egos-") as tmp:
        log_dir = Path(tmp)
        sc = make_scenario("merge", int(params["seed"]), out_dir=log_dir, lane_ego=AGENT_2,
                           humans=int(params.get("humans", 1)), human_offset_m=float(params["human_offset_m"]),
                           duration_s=float(params["duration_s"]))
        road = road_from_geometry(sc.geometry)
        base = PlannerConfig(target_lane=0)
        base = replace(base, ileq=replace(base.ileq, time_budget_s=math.inf))
        ctrl = TwoEgoController(
            road, {AGENT_1: replace(base, theta_ego=t1), AGENT_2: replace(base, theta_ego=t2)},
            {AGENT_1: {AGENT_2: _given(params.get("belief_2"), t2)}, AGENT_2: {AGENT_1: _given(params.get("belief_1"), t1)}})
        with CoSimulation(sc, log_dir) as sim:
            counters = run_loop(sim, ctrl, sc.steps)
        table = read_trajectory_log(log_dir)
        summary = summarize_run(log_dir, [], ego=AGENT_1)
        a, b = table.vehicle(AGENT_1), table.vehicle(AGENT_2)
        pair = metrics.pair_metrics(a, b)
        merged = bool(summary["merged"])
        ahead = None if summary["merge_time_s"] is None else metrics.ahead_at(a, b, summary["merge_time_s"])
        collisions = [e for e in read_events(log_dir) if e.kind == "collision"]
        between = sum(1 for e in collisions if AGENT_1 in e.detail and AGENT_2 in e.detail)
    return {"min_box_distance_m": pair["min_box_distance_m"], "min_gap_m": pair["min_gap_m"],
            "agent1_yields": True if not merged else bool(ahead), "agent1_merged": merged,
            "contact": between > 0, "collisions": counters.collisions, "collisions_between_egos": between,
            "fallback_steps": counters.fallback_steps, "shrunk_steps": ctrl.shrunk_plans, "plans": ctrl.plans,
            "fallback_plans": ctrl.fallback_plans, "steps": counters.steps, "wall_s": round(time.perf_counter() - t0, 3)}
