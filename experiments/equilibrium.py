"""The merge in the paper's setting: two agents that both follow the feedback equilibrium of the
risk-sensitive game, with the game's noise sampled (Chandra et al. 2022, claims 3-5; Wang et al.
2020, Sec. VI).

No SUMO driver model: agent 1 (``ego``) comes up the acceleration lane and must merge into lane 0,
agent 2 (``h0``) drives in lane 0. Every 0.1 s step, each agent solves the game of the scene with
the planner's own pipeline (``planner.core.plan_step``: the same costs, constraints, bounds and
theta scale as the planner service) and applies the first control of *its own* equilibrium
strategy; then each agent's unmodelled acceleration ``a ~ N(0, diag(s_x^2, s_y^2))`` (the game's
noise model, ``models.dynamics.velocity_noise``) is sampled and the double integrator steps:

    p' = p + v dt + 1/2 (u + a) dt^2,    v' = v + (u + a) dt

Agent i's game is the scene seen from agent i: its own costs and the other's, its own theta and
its belief about the other's theta. In claims 3-4 both beliefs are the truth (one shared game, as
in the paper); in claim 5 agent 1 believes the human's theta is 0 (Wang et al.'s neutral baseline)
or the true one, while the human plays its true theta.

Pure and deterministic: a function of its arguments and seed (the solver runs on iteration
limits, its wall-clock budget off); no files.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from riskgame.models.dynamics import NU
from riskgame.models.road import RoadModel
from riskgame.models.scene import HumanEstimate, VehicleState, WorldState
from riskgame.models.spacing import box_distance, bumper_gap, lateral_clearance
from riskgame.planner.core import PlannerConfig, WarmStart, plan_step

EGO, HUMAN = "ego", "h0"


@dataclass(frozen=True)
class MergeSetup:
    """Initial conditions of the two-agent merge (units in the comments)."""

    ego_x: float = 420.0  # [m] agent 1's start on the acceleration lane
    ego_speed: float = 20.0  # [m/s]
    human_speed: float = 22.0  # [m/s] agent 2 in lane 0
    human_offset_m: float = 0.0  # [m] agent 2's start relative to agent 1 (positive: ahead)
    duration_s: float = 9.0  # [s] simulated
    dt: float = 0.1  # [s]
    length: float = 5.0  # [m] both cars
    width: float = 1.8  # [m]


@dataclass(frozen=True)
class MergeOutcome:
    """What one sampled run of the merge did."""

    min_box_distance_m: float  # smallest box-to-box distance over the run
    min_gap_m: float  # smallest bumper gap while the cars overlap across the road (nan: never)
    agent1_yields: bool  # agent 2 passed the merge point (the acceleration lane's end) first
    agent1_merged: bool  # agent 1 reached lane 0 before the acceleration lane ended
    contact: bool  # the boxes overlapped at some step
    expected_min_box_distance_m: float  # agent 1's own prediction at the start (its game)
    fallback_steps: int  # steps at which a solve failed (that agent braked)
    shrunk_steps: int  # steps at which a theta was shrunk for breakdown
    steps: int


def _vehicle(vid: str, role: str, p: np.ndarray, v: np.ndarray, road: RoadModel, setup: MergeSetup) -> VehicleState:
    speed = float(math.hypot(v[0], v[1]))
    heading = float(math.atan2(v[1], v[0])) if speed > 1e-3 else 0.0
    return VehicleState(id=vid, role=role, x=float(p[0]), y=float(p[1]), speed=speed, heading=heading,
                        lane_index=road.nearest_lane(float(p[1])), length=setup.length, width=setup.width)


def _world(step: int, pos: dict, vel: dict, road: RoadModel, setup: MergeSetup, ego_role: str) -> WorldState:
    vehicles = tuple(_vehicle(vid, "ego" if vid == ego_role else "human", pos[vid], vel[vid], road, setup)
                     for vid in (EGO, HUMAN))
    return WorldState(world="equilibrium", step=step, time=step * setup.dt, dt=setup.dt, vehicles=vehicles)


def _first_control(outcome, me: str, U_prev: np.ndarray) -> tuple[np.ndarray, bool]:
    """Agent ``me``'s first control from its solve (the braking fallback when it failed)."""
    result, spec = outcome.result, outcome.spec
    if result is None or spec is None or outcome.plan.solver.fallback:
        first = outcome.plan.trajectory[0]
        return np.array([first.accel, 0.0]), True
    k = spec.ids.index(me)
    return np.array(result.U[0, NU * k:NU * k + NU]), False


def simulate_merge(theta_1: float, theta_2: float, seed: int, road: RoadModel, config: PlannerConfig,
                   setup: MergeSetup = MergeSetup(), belief_2: float | None = None) -> MergeOutcome:
    """One sampled run: agent 1 with ``theta_1`` believing agent 2's theta is ``belief_2``
    (default: the truth ``theta_2``), agent 2 with ``theta_2`` believing the truth about agent 1."""
    rng = np.random.default_rng(seed)
    belief_2 = theta_2 if belief_2 is None else belief_2
    pos = {EGO: np.array([setup.ego_x, road.ramp_y]),
           HUMAN: np.array([setup.ego_x + setup.human_offset_m, road.lane_y[0]])}
    vel = {EGO: np.array([setup.ego_speed, 0.0]), HUMAN: np.array([setup.human_speed, 0.0])}
    # iteration limits only, no wall-clock budget: a run is a function of its arguments and seed
    config = replace(config, ileq=replace(config.ileq, time_budget_s=math.inf))
    cfg = {EGO: replace(config, theta_ego=theta_1, target_lane=0),
           HUMAN: replace(config, theta_ego=theta_2, target_lane=0, v_ref=setup.human_speed)}
    beliefs = {EGO: {HUMAN: HumanEstimate(cmetric=None, theta=belief_2, cls="given")},
               HUMAN: {EGO: HumanEstimate(cmetric=None, theta=theta_1, cls="given")}}
    noise_std = {EGO: (config.accel_std, config.lat_accel_std),
                 HUMAN: (getattr(config, "human_accel_std", config.accel_std),
                         getattr(config, "human_lat_accel_std", config.lat_accel_std))}
    warm: dict[str, WarmStart | None] = {EGO: None, HUMAN: None}
    steps = int(round(setup.duration_s / setup.dt))
    dt = setup.dt
    min_box, min_gap, contact = math.inf, math.inf, False
    fallback = shrunk = 0
    passed: dict[str, int] = {}
    merged = False
    expected = math.nan
    U_prev = {EGO: np.zeros(NU), HUMAN: np.zeros(NU)}
    for k in range(steps):
        controls = {}
        for me in (EGO, HUMAN):
            ws = _world(k, pos, vel, road, setup, ego_role=me)
            out = plan_step(ws, me, road, cfg[me], beliefs[me], warm[me])
            warm[me] = out.warm
            u, failed = _first_control(out, me, U_prev[me])
            fallback += failed
            shrunk += bool(out.plan.solver.breakdown_clamped)
            controls[me] = u
            if k == 0 and me == EGO:
                expected = _predicted_min_distance(out, setup)
        for vid in (EGO, HUMAN):
            sx, sy = noise_std[vid]
            a = controls[vid] + rng.normal(0.0, [sx, sy])
            pos[vid] = pos[vid] + vel[vid] * dt + 0.5 * a * dt * dt
            vel[vid] = vel[vid] + a * dt
            vel[vid][0] = max(vel[vid][0], 0.0)  # cars do not reverse
            U_prev[vid] = controls[vid]
        pe, ph = pos[EGO], pos[HUMAN]
        d = float(box_distance(pe[0], pe[1], setup.length, setup.width, ph[0], ph[1], setup.length, setup.width))
        min_box = min(min_box, d)
        contact |= d <= 0.0
        if lateral_clearance(pe[1], ph[1], setup.width, setup.width) < 0:
            front, rear = (ph, pe) if ph[0] >= pe[0] else (pe, ph)
            min_gap = min(min_gap, float(bumper_gap(front[0], rear[0], setup.length, setup.length)))
        if road.nearest_lane(float(pe[1])) == 0 and road.ramp_end_x is not None and pe[0] < road.ramp_end_x:
            merged = True
        for vid in (EGO, HUMAN):
            if vid not in passed and road.ramp_end_x is not None and pos[vid][0] >= road.ramp_end_x:
                passed[vid] = k
    yields = _yields(passed, pos)
    return MergeOutcome(min_box_distance_m=min_box, min_gap_m=min_gap if math.isfinite(min_gap) else math.nan,
                        agent1_yields=yields, agent1_merged=merged, contact=contact,
                        expected_min_box_distance_m=expected, fallback_steps=fallback, shrunk_steps=shrunk,
                        steps=steps)


def _yields(passed: dict[str, int], pos: dict) -> bool:
    """Agent 1 yields when agent 2 passes the merge point first (or is ahead at the end when
    one of them never reached it)."""
    if EGO in passed and HUMAN in passed and passed[EGO] != passed[HUMAN]:
        return passed[HUMAN] < passed[EGO]
    if (EGO in passed) != (HUMAN in passed):
        return HUMAN in passed
    return bool(pos[HUMAN][0] > pos[EGO][0])


def _predicted_min_distance(outcome, setup: MergeSetup) -> float:
    """The smallest box distance between the two agents along agent 1's own equilibrium
    prediction (its plan and its prediction of agent 2)."""
    pred = outcome.plan.predictions.get(HUMAN)
    if not pred or outcome.plan.solver.fallback:
        return math.nan
    ego = outcome.plan.trajectory
    n = min(len(ego), len(pred))
    return float(min(box_distance(ego[s].x, ego[s].y, setup.length, setup.width,
                                  pred[s].x, pred[s].y, setup.length, setup.width) for s in range(n)))
