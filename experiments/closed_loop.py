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
``ego_driver``
    ``"plan"`` (default, also when absent): the planner drives the ego; ``"sumo"``: the reference
    ego, driven by SUMO's own models on the same seed (no planner runs; ``BridgeConfig.ego_driver``).
``ssm``
    True: SUMO's SSM device on the ego (min TTC, conflicts in the result); absent/False: off.
``tag``
    Free text naming the cell within its experiment (e.g. a baseline variant); not read here.

Every result carries the safety and drivability figures of ``run_report.safety_figures``
(collisions split into ego-caused, into the ego and others; SSM; headway; |a_x|, |a_y|, jerk)
and ``shield_plans``: plans in which the planner's safety shield intervened (0 while the planner
reports no shield).

The planner's iteration budget is its iteration cap only (``time_budget_s`` is set out of reach),
so a run does not depend on the machine's load: the same cell gives the same numbers anywhere.
"""

from __future__ import annotations

import logging
import math
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from riskgame.models.scene import HumanEstimate, WorldState
from riskgame.planner.cmetric_source import CMetricTheta
from riskgame.planner.core import PlannerConfig
from riskgame.planner.estimates import FixedTheta, is_neutral_fallback
from riskgame.planner.lane_choice import LaneChooser
from riskgame.planner.loop import PlannerLoop, StateRefused
from riskgame.sumo_scenarios.roads import road_from_geometry
from riskgame.experiments.run_report import safety_figures, summarize_run
from riskgame.solvers.ileq import IleqSettings
from riskgame.sumo_scenarios import BridgeConfig, CoSimulation, make_scenario, read_trajectory_log, run_loop

from . import metrics
from .truth import risk_map_from_spec

EGO = "ego"
HISTORY_S = 5.0  # [s] the CMetric window (as the planner service keeps)
ILEQ = IleqSettings(time_budget_s=3600.0)  # the iteration cap binds, never the clock
_LOG = logging.getLogger(__name__)


def _theta_source(spec: dict):
    if spec["kind"] == "fixed":
        return FixedTheta(float(spec["theta"]))
    if spec["kind"] == "cmetric":
        return CMetricTheta(risk_map_from_spec(spec["map"]))
    raise ValueError(f"humans_theta kind must be 'fixed' or 'cmetric', got {spec['kind']!r}")


@dataclass
class PlannerController:
    """``controller(WorldState) -> {ego: Plan}`` for ``run_loop``, recording what the planner did.

    The planning itself is ``planner.loop.PlannerLoop`` (history, thetas, warm start); a state
    without the ego gets no plan, and so does an implausible one (logged, counted)."""

    road: object
    config: PlannerConfig
    source: object
    chooser: LaneChooser | None = None
    loop: PlannerLoop | None = None
    plans: int = 0
    fallback_plans: int = 0
    refused: int = 0  # implausible states (no plan: the ego drives as SUMO does)
    ego_shrinks: int = 0  # plans in which the ego's theta was shrunk (breakdown)
    rebound_plans: int = 0  # plans whose breakdown was mapped onto the bound of the game instead
    theta_ego_used: list = field(default_factory=list)  # the ego's theta after any shrinking, per plan
    leader_theta: list = field(default_factory=list)  # estimated theta of the human ahead in the lane
    last_estimates: dict = field(default_factory=dict)
    shield_plans: int = 0  # plans in which the safety shield intervened (if the planner reports one)
    shield_steps: list = field(default_factory=list)  # the steps of those plans

    def __post_init__(self):
        if self.loop is None:
            self.loop = PlannerLoop(EGO, self.road, self.config, self.source, history_s=HISTORY_S,
                                    chooser=self.chooser)

    def __call__(self, ws: WorldState) -> dict:
        if not self.loop.has_ego(ws):
            return {}
        try:
            out = self.loop.step(ws)
        except StateRefused as exc:
            self.refused += 1
            _LOG.warning("step %d: no plan: %s", ws.step, exc)
            return {}
        est = self.loop.estimates
        s = out.plan.solver
        self.plans += 1
        self.fallback_plans += int(s.fallback)
        self.ego_shrinks += int(EGO in s.breakdown_clamped)
        self.rebound_plans += int(getattr(s, "bound_rebounds", 0) > 0)
        if shield_intervened(out):
            self.shield_plans += 1
            self.shield_steps.append(ws.step)
        self.theta_ego_used.append(out.plan.theta_ego)
        self._record_leader(ws, ws.by_id(), est)
        self.last_estimates = est
        return {EGO: out.plan}

    def _record_leader(self, ws: WorldState, vehicles: dict, est: dict[str, HumanEstimate]) -> None:
        ego = vehicles[EGO]
        half = 0.5 * self.road.lane_width
        ahead = [(v.x - ego.x, v.id) for v in ws.vehicles
                 if v.id != EGO and abs(v.y - ego.y) < half and 0 < v.x - ego.x <= self.config.radius_m]
        if ahead:
            e = est.get(min(ahead)[1])
            if e is not None and not is_neutral_fallback(e):
                self.leader_theta.append(e.theta)


def shield_intervened(outcome) -> bool:
    """Did the planner's safety shield change this plan? Read defensively: the outcome's or the
    plan's ``shield`` (an object or dict with ``intervened``/``active``), False when there is none."""
    for owner in (outcome, getattr(outcome, "plan", None), getattr(getattr(outcome, "plan", None), "solver", None)):
        info = getattr(owner, "shield", None)
        if info is None:
            continue
        if isinstance(info, dict):
            return bool(info.get("intervened", info.get("active", False)))
        if isinstance(info, bool):
            return info
        return bool(getattr(info, "intervened", getattr(info, "active", False)))
    return False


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
        driver = params.get("ego_driver", "plan")
        if driver not in ("plan", "sumo"):
            raise ValueError(f"ego_driver must be 'plan' or 'sumo', got {driver!r}")
        ctrl = PlannerController(road, cfg, _theta_source(params["humans_theta"]), chooser)
        bridge = BridgeConfig(ego_driver=driver, ssm=bool(params.get("ssm", False)))
        with CoSimulation(sc, log_dir, bridge) as sim:
            counters = run_loop(sim, ctrl if driver == "plan" else None, sc.steps)
        table = read_trajectory_log(log_dir)
        summary = summarize_run(log_dir, [], ego=EGO)
        safety = safety_figures(log_dir, EGO, table, shield_steps=ctrl.shield_steps if driver == "plan" else None)
        ego = table.vehicle(EGO)
        res = {
            "steps": counters.steps,
            **{k: v for k, v in safety.items() if k != "collision_list"},  # collision_details: who hit whom
            "collisions": counters.collisions,
            "ego_collisions": safety["collisions_ego_caused"] + safety["collisions_into_ego"],
            "ego_driver": driver,
            "shield_plans": ctrl.shield_plans,
            "fallback_steps": counters.fallback_steps,
            "plans": ctrl.plans,
            "fallback_plans": ctrl.fallback_plans,
            "ego_shrink_plans": ctrl.ego_shrinks,
            "bound_rebound_plans": ctrl.rebound_plans,
            "theta_ego_used_mean": float(np.mean(ctrl.theta_ego_used)) if ctrl.theta_ego_used else math.nan,
            "merged": summary["merged"],
            "merge_time_s": summary["merge_time_s"],
            "merge_before_ramp_end": summary["merge_before_ramp_end"],
            "merge_speed_m_s": summary["merge_speed_m_s"],
            "lane_changes": metrics.lane_changes(ego.y, road.lane_y),
            "lane_change_gaps_m": [g if math.isfinite(g) else None for g in metrics.lane_change_gaps(table, EGO, road.lane_y)],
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
