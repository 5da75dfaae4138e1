"""One run of an experiment: a SUMO scenario, the planner driving the ego in lock-step, metrics out.

The batch adapter over the planning core (the Zenoh service is the other): no Zenoh, no wall
clock. ``run_closed_loop(params)`` and ``run_sumo_only(params)`` take a JSON-able ``params`` dict
(the sweep's cell) and return a JSON-able metrics dict; the run's files live in a temporary folder
removed afterwards. Call them in a process without another libsumo simulation (``cells.execute``
makes sure).

Closed-loop ``params``
----------------------
``scenario``, ``seed``, ``scenario_params``
    ``make_scenario(scenario, seed, **scenario_params)``; the seed also seeds SUMO.
``theta_ego``
    The ego's theta.
``humans_theta``
    ``{"kind": "fixed", "theta": t}`` (every human: ``planner.estimates.FixedTheta``) or
    ``{"kind": "cmetric", "map": spec}`` (online estimate, ``planner.cmetric_source.CMetricTheta``
    with the risk map of ``spec``, ``experiments.truth.risk_map_spec``: the map is part of the cell).
``target_lane``, ``v_ref``
    ``PlannerConfig`` fields (``None``: keep the lane / the road's limit).
``lane_choice``
    ``None``/absent: no lane choice; a dict: ``planner.lane_choice.LaneChooser`` with these keyword
    arguments (e.g. ``{"decide_every": 5, "decision_horizon": 60}``) picks the ego's lane
    (``target_lane`` ignored). The settings are part of the cell, so its cache key changes with them.
``pair``
    A human id: pair metrics of (ego, it) (``experiments.metrics``), and who was ahead at the merge.
``trajectories_every``
    Keep every k-th step of every vehicle's path in the result (0: none).
``tag``
    Free text naming the cell within its experiment (e.g. a baseline variant); not read here.

The planner's iteration budget is its iteration cap only (``time_budget_s`` is set out of reach),
so a run does not depend on the machine's load: the same cell gives the same numbers anywhere.
"""

from __future__ import annotations

import math
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from riskgame.models.scene import HumanEstimate, WorldState
from riskgame.models.cmetric import NOT_ENOUGH_CONTEXT
from riskgame.planner.cmetric_source import NOT_ENOUGH, CMetricTheta
from riskgame.planner.core import PlannerConfig, WarmStart, plan_step
from riskgame.planner.estimates import FixedTheta
from riskgame.planner.history import History
from riskgame.planner.lane_choice import LaneChooser
from riskgame.sumo_scenarios.roads import road_from_geometry
from riskgame.experiments.run_report import summarize_run
from riskgame.solvers.ileq import IleqSettings
from riskgame.sumo_scenarios import CoSimulation, make_scenario, read_events, read_trajectory_log, run_loop

from . import metrics
from .truth import risk_map_from_spec

EGO = "ego"
HISTORY_S = 5.0  # [s] the CMetric window (as the planner service keeps)
ILEQ = IleqSettings(time_budget_s=3600.0)  # the iteration cap binds, never the clock


def _theta_source(spec: dict):
    if spec["kind"] == "fixed":
        return FixedTheta(float(spec["theta"]))
    if spec["kind"] == "cmetric":
        return CMetricTheta(risk_map_from_spec(spec["map"]))
    raise ValueError(f"humans_theta kind must be 'fixed' or 'cmetric', got {spec['kind']!r}")


@dataclass
class PlannerController:
    """``controller(WorldState) -> {ego: Plan}`` for ``run_loop``, recording what the planner did."""

    road: object
    config: PlannerConfig
    source: object
    chooser: LaneChooser | None = None
    history: History = field(default_factory=lambda: History(int(round(HISTORY_S / 0.1)) + 1))
    warm: WarmStart | None = None
    plans: int = 0
    fallback_plans: int = 0
    ego_shrinks: int = 0  # plans in which the ego's theta was shrunk (breakdown)
    theta_ego_used: list = field(default_factory=list)  # the ego's theta after any shrinking, per plan
    leader_theta: list = field(default_factory=list)  # estimated theta of the human ahead in the lane
    last_estimates: dict = field(default_factory=dict)

    def __call__(self, ws: WorldState) -> dict:
        vehicles = ws.by_id()
        if EGO not in vehicles:
            return {}
        self.history.push(ws)
        humans = [v.id for v in ws.vehicles if v.id != EGO]
        est = self.source(self.history, humans)
        warm = self.warm if self.warm is not None and self.warm.step == ws.step - 1 else None
        if self.chooser is not None:
            out = self.chooser(ws, est)  # it keeps its own warm starts, per candidate lane
        else:
            out = plan_step(ws, EGO, self.road, self.config, est, warm)
        self.warm = out.warm
        s = out.plan.solver
        self.plans += 1
        self.fallback_plans += int(s.fallback)
        self.ego_shrinks += int(EGO in s.breakdown_clamped)
        self.theta_ego_used.append(out.plan.theta_ego)
        self._record_leader(ws, vehicles, est)
        self.last_estimates = est
        return {EGO: out.plan}

    def _record_leader(self, ws: WorldState, vehicles: dict, est: dict[str, HumanEstimate]) -> None:
        ego = vehicles[EGO]
        half = 0.5 * self.road.lane_width
        ahead = [(v.x - ego.x, v.id) for v in ws.vehicles
                 if v.id != EGO and abs(v.y - ego.y) < half and 0 < v.x - ego.x <= self.config.radius_m]
        if ahead:
            e = est.get(min(ahead)[1])
            if e is not None and e.cls not in (NOT_ENOUGH, NOT_ENOUGH_CONTEXT):
                self.leader_theta.append(e.theta)


def _trajectories(table, every: int) -> dict:
    out = {}
    for vid in table.ids():
        v = table.vehicle(vid)
        keep = v.step % every == 0
        a = v.aggressiveness[0]
        out[vid] = {"t": v.time[keep].round(2).tolist(), "x": v.x[keep].round(2).tolist(),
                    "y": v.y[keep].round(2).tolist(), "speed": v.speed[keep].round(2).tolist(),
                    "aggressiveness": None if math.isnan(a) else float(a)}
    return out


def run_closed_loop(params: dict) -> dict:
    """Run one closed-loop cell (module docstring) and return its metrics."""
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="riskgame-cell-") as tmp:
        log_dir = Path(tmp)
        sc = make_scenario(params["scenario"], int(params["seed"]), out_dir=log_dir, **params.get("scenario_params", {}))
        road = road_from_geometry(sc.geometry)
        cfg = PlannerConfig(theta_ego=float(params["theta_ego"]), target_lane=params.get("target_lane"),
                            v_ref=params.get("v_ref"), ileq=ILEQ)
        lane_choice = params.get("lane_choice")
        chooser = LaneChooser(EGO, road, cfg, **lane_choice) if lane_choice else None
        ctrl = PlannerController(road, cfg, _theta_source(params["humans_theta"]), chooser)
        with CoSimulation(sc, log_dir) as sim:
            counters = run_loop(sim, ctrl, sc.steps)
        table = read_trajectory_log(log_dir)
        summary = summarize_run(log_dir, [], ego=EGO)
        ego_collisions = sum(1 for e in read_events(log_dir) if e.kind == "collision" and EGO in e.detail.split()[:3])
        ego = table.vehicle(EGO)
        res = {
            "steps": counters.steps,
            "collisions": counters.collisions,
            "ego_collisions": ego_collisions,
            "fallback_steps": counters.fallback_steps,
            "plans": ctrl.plans,
            "fallback_plans": ctrl.fallback_plans,
            "ego_shrink_plans": ctrl.ego_shrinks,
            "theta_ego_used_mean": float(np.mean(ctrl.theta_ego_used)) if ctrl.theta_ego_used else math.nan,
            "merged": summary["merged"],
            "merge_time_s": summary["merge_time_s"],
            "merge_before_ramp_end": summary["merge_before_ramp_end"],
            "lane_changes": metrics.lane_changes(ego.y, road.lane_y),
            "lane_switches": 0 if chooser is None else chooser.lane_changes,
            "leader_theta_mean": float(np.mean(ctrl.leader_theta)) if ctrl.leader_theta else math.nan,
            "leader_steps": len(ctrl.leader_theta),
            "ego_distance_m": float(ego.x[-1] - ego.x[0]) if len(ego) else math.nan,
        }
        pair = params.get("pair")
        if pair:
            other = table.vehicle(pair)
            res.update(metrics.pair_metrics(ego, other))
            res["other_ahead_at_merge"] = (None if summary["merge_time_s"] is None
                                           else metrics.ahead_at(ego, other, summary["merge_time_s"]))
            e = ctrl.last_estimates.get(pair)
            res["estimate_theta"] = None if e is None else e.theta
            res["estimate_cmetric"] = None if e is None else e.cmetric
            res["true_aggressiveness"] = sc.true_aggressiveness()[pair]
        every = int(params.get("trajectories_every", 0))
        if every > 0:
            res["trajectories"] = _trajectories(table, every)
            res["road"] = {"lane_y": list(road.lane_y), "lane_width": road.lane_width,
                           "ramp_shape": [list(p) for p in road.ramp_shape], "ramp_y": road.ramp_y,
                           "ramp_end_x": road.ramp_end_x}
    res["wall_s"] = time.perf_counter() - t0
    return res


def run_sumo_only(params: dict) -> dict:
    """A run without a planner (``scenario``, ``seed``, ``scenario_params``), every human scored by
    CMetric over its whole log (``models.cmetric.score_log``: windows of ``window_s``, stride
    ``stride_s``, the CMetric ``definition``, default "paper": give the risk map's, as the planner
    uses). Returns ``{"humans": {id: {"aggressiveness", "cmetric", "windows"}}}``."""
    from riskgame.models.cmetric import CMetricParams, score_log
    from riskgame.models.trajectory_io import read_trajectories
    from riskgame.sumo_scenarios import run_headless

    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="riskgame-cell-") as tmp:
        run = run_headless(params["scenario"], None, int(params["seed"]), tmp, None,
                           scenario_params=params.get("scenario_params", {}))
        log = read_trajectories(Path(tmp) / "trajectories.csv", "log")
        scores = score_log(log, CMetricParams(definition=params.get("definition", "paper")),
                           window_s=float(params.get("window_s", 5.0)), stride_s=float(params.get("stride_s", 1.0)))
        truth = run.scenario.true_aggressiveness()
    humans = {vid: {"aggressiveness": truth[vid], "cmetric": s.zeta, "windows": s.windows}
              for vid, s in sorted(scores.items()) if vid in truth}
    return {"humans": humans, "collisions": run.counters.collisions, "wall_s": time.perf_counter() - t0}
