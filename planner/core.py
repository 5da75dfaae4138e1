"""The planning core: a scene in, the ego's plan out. Pure: no Zenoh, no clocks but the solver's
own time budget; the caller keeps the returned warm start for the next step.

``plan_step(state, ego_id, road, config, estimates, warm) -> PlanOutcome``; every plan it returns
(solved or fallback) has passed the RSS safety shield (``planner/shield.py``). A warm start may
carry a refresh of the risk bound that is due (``WarmStart.refresh``); an adapter computes it
after the plan is out (``refresh_bounds``), off the state -> plan path, and ``plan_step`` computes
it first if nobody did: the plans are the same either way.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from riskgame.models.dynamics import NU, NX, PX, PY, VX, VY
from riskgame.models.road import RoadModel
from riskgame.models.scene import HumanEstimate, Plan, ShieldReport, SolverReport, TrajectoryPoint, WorldState
from riskgame.models.vehicle import VehicleProfile, release_decel, stop_speed
from riskgame.solvers.constrained import ALSettings, ConstrainedResult, solve_constrained
from riskgame.solvers.ileq import IleqResult, IleqSettings
from riskgame.solvers.lq_game import LQGame

from .game_builder import GameSpec, GameWeights, SpacingSettings, build_game
from .merge_gap import GapChoice, MergeGapSettings, choose_gap, lane_change_left, merging
from .risk_scale import RiskScale, direction, game_theta, neutral_margin, scene_bound, user_theta
from .shield import ShieldConfig, rss_params, shield_plan


@dataclass(frozen=True)
class PlannerConfig:
    """Settings of one ego's planner (units in the comments)."""

    horizon: int = 30  # steps
    dt: float = 0.1  # [s]
    radius_m: float = 80.0  # humans farther than this are not in the game [m]
    max_humans: int = 3  # k nearest humans in the game
    theta_ego: float = 0.0  # the ego's own risk attitude
    target_lane: int | None = None  # lane the ego should drive in (merge: 0); None keeps its lane
    v_ref: float | None = None  # [m/s] ego reference speed; None: the road's limit
    accel_std: float = 0.5  # [m/s2] the ego's unmodelled longitudinal acceleration (the game's noise W)
    lat_accel_std: float = 0.1  # [m/s2] the ego's unmodelled lateral acceleration
    human_accel_std: float = 1.0  # [m/s2] a human's: the planner's uncertainty about it (twice the ego's)
    human_lat_accel_std: float = 0.2  # [m/s2] a human's lateral
    theta_min: float = -5.0  # human thetas are clamped to [theta_min, theta_max]
    theta_max: float = 5.0
    brake_decel: float = 3.0  # [m/s2] of the fallback braking profile
    weights: GameWeights = GameWeights()
    ileq: IleqSettings = IleqSettings()
    converge_on_ego: bool = True  # the iteration stops once the paths the ego's plan depends on have
    #   converged (``IleqSettings.focus`` = the ego: its interaction component); false: every player's
    spacing: SpacingSettings | None = SpacingSettings()  # spacing constraints (None: none)
    vehicle: VehicleProfile | None = VehicleProfile()  # every player's bounds (None: unbounded)
    al: ALSettings = ALSettings()  # augmented-Lagrangian outer loop of the constrained game
    comfort_jerk: bool = True  # every player plans within vehicle.jerk_comfort (a cut-in's deficit
    #   is closed along the comfort response; harder braking is the shield's); False: jerk_max
    comfort_lateral: bool = True  # every player's acceleration across its path within
    #   vehicle.a_lat_comfort (a lateral manoeuvre harder than that is the shield's); False: a_lat_max
    risk_scale: RiskScale = RiskScale()  # user theta [-5, 5] -> game theta relative to the bound
    shield: ShieldConfig = ShieldConfig()  # the RSS safety shield (planner/shield.py)
    merge_gap: MergeGapSettings = MergeGapSettings()  # which gap a merge goes for, and when (planner/merge_gap.py)


@dataclass(frozen=True)
class BoundRefresh:
    """A refresh of the carried risk bounds that is due (``planner/risk_scale.py``): the bound of
    the LQ game the plan solved (its constraint penalties included), never above ``cap``.

    lq: that LQ game; direction [N]: the thetas played as theta_game / (rho theta*)
    (``risk_scale.direction``, ``scene_bound(direction=...)``); cap [N]: the most each bound may be (the bound the plan used,
    after any breakdown shrink; a periodic refresh: RELAX times it)."""

    lq: LQGame
    direction: np.ndarray
    cap: np.ndarray


@dataclass(frozen=True)
class WarmStart:
    """What the next solve starts from, per agent id, already shifted by one step: controls
    [T, 2]; applied: [2], the controls of the step just executed (the jerk bound's u_{-1});
    multipliers: constraint key (agent ids) -> lambda [T+1]; bounds: the scene's breakdown bound
    theta* of that plan (planner/risk_scale.py)."""

    step: int
    controls: dict = field(default_factory=dict)
    applied: dict = field(default_factory=dict)
    multipliers: dict = field(default_factory=dict)
    bounds: dict = field(default_factory=dict)  # agent id -> theta*
    bounds_age: int = 0  # plans since the bounds were computed
    refresh: BoundRefresh | None = None  # a refresh of ``bounds`` that is due (``refresh_bounds``)
    merge_gap: tuple | None = None  # (follower id, leader id) of the gap the merge goes for
    merge_go: bool = False  # that plan started (or continued) the merge's lane change


def warm_start_for(warm: WarmStart | None, step: int, max_age: int = 20) -> WarmStart | None:
    """``warm`` (made at an earlier step) for a plan answering ``step``: itself when it answers
    ``step - 1``; shifted on by the steps skipped in between when it is older, up to ``max_age``
    steps (a real-time service skips the states it cannot plan in time: the last plan is still the
    best start, and the plans that follow one another stay close); None when older or newer.

    Shifted: each agent's controls by ``age - 1`` steps (the last held), ``applied`` and the
    multipliers dropped (they belong to the step the plan answered), ``bounds_age`` counted on."""
    if warm is None:
        return None
    age = step - warm.step  # 1: made at the previous step (already shifted by one)
    if age == 1:
        return warm
    if not 1 < age <= max_age:
        return None
    k = age - 1
    controls = {vid: np.vstack([u[k:], np.repeat(u[-1:], min(k, len(u)), axis=0)])[:len(u)]
                for vid, u in warm.controls.items()}
    return replace(warm, step=step - 1, controls=controls, applied={}, multipliers={}, bounds_age=warm.bounds_age + k)


@dataclass(frozen=True)
class PlanOutcome:
    plan: Plan
    warm: WarmStart | None
    result: IleqResult | None = None
    spec: GameSpec | None = None
    constrained: ConstrainedResult | None = None

    @property
    def shield(self) -> ShieldReport | None:
        """What the RSS shield did to this plan (``plan.shield``)."""
        return self.plan.shield


def _warm_controls(warm: WarmStart | None, spec: GameSpec, T: int) -> np.ndarray | None:
    if warm is None:
        return None
    U = np.zeros((T, NU * len(spec.ids)))
    for k, vid in enumerate(spec.ids):
        u = warm.controls.get(vid)
        if u is not None and u.shape == (T, NU):
            U[:, NU * k:NU * k + NU] = u
    return U


RELAX = 2.0  # a carried bound may rise by this factor per refresh (planner/risk_scale.py)


def _bound(lq, scale: RiskScale, direction: np.ndarray) -> np.ndarray:
    """theta* [N]: the all-averse bound and, where the thetas played have mixed signs, the
    tighter of it and the bound along them (``direction`` [N], ``risk_scale.direction``): a
    risk-seeking opponent can break an averse player down before an averse one does."""
    b0 = neutral_margin(lq)  # shared by both bisections
    b = scene_bound(lq, scale, margin=b0)
    d = np.nan_to_num(np.asarray(direction, dtype=float))
    if b0 is not None and np.any(d < 0) and np.any(d > 0):
        b = np.minimum(b, scene_bound(lq, scale, direction=d, margin=b0))
    return b


def _next_bounds(bounds: np.ndarray, age: int, mapped: np.ndarray, result: IleqResult,
                 scale: RiskScale) -> tuple[np.ndarray, BoundRefresh | None]:
    """The bounds carried to the next plan and the refresh of them that is due, if any. A player
    whose theta broke down in this solve gets its bound scaled by the shrink the solver applied
    (the next plan plays at most the theta that held). A bound just computed about the initial
    guess (``age`` 0) is refined on the game actually solved (its constraint penalties included),
    never raised above what broke down; every ``refresh_steps`` plans the bound is computed on the
    game solved again, and may rise by at most ``RELAX`` (a bound learnt from a breakdown recovers
    slowly)."""
    b = np.array(bounds, dtype=float)
    for k in result.shrunk:
        if mapped[k] != 0:
            b[k] *= max(abs(result.theta[k] / mapped[k]), 2.0 ** -8)
    if result.lq_game is None or not (age == 0 or age + 1 >= scale.refresh_steps):
        return b, None
    with np.errstate(divide="ignore", invalid="ignore"):
        d = np.where(np.isfinite(bounds) & (bounds > 0), mapped / (scale.rho * np.asarray(bounds, float)), 0.0)
    return b, BoundRefresh(lq=result.lq_game, direction=d, cap=b if age == 0 else RELAX * b)


def refresh_bounds(warm: WarmStart | None, scale: RiskScale) -> WarmStart | None:
    """``warm`` with its due bound refresh computed (``WarmStart.refresh``; a few Riccati passes,
    ``scene_bound``): adapters call it after the plan is out; unchanged if none is due."""
    if warm is None or warm.refresh is None:
        return warm
    r = warm.refresh
    b = np.minimum(r.cap, _bound(r.lq, scale, r.direction))
    ids = tuple(warm.bounds)
    return replace(warm, bounds=dict(zip(ids, b.tolist())), bounds_age=1, refresh=None)


def _shift(result: IleqResult, spec: GameSpec, step: int, multipliers: dict | None = None,
           bounds: np.ndarray | None = None, bounds_age: int = 0, gate: GapChoice | None = None,
           refresh: BoundRefresh | None = None) -> WarmStart:
    controls, applied = {}, {}
    for k, vid in enumerate(spec.ids):
        u = result.U[:, NU * k:NU * k + NU]
        controls[vid] = np.vstack([u[1:], u[-1:]])
        applied[vid] = u[0].copy()
    lam = {}
    if multipliers:  # every key's lambda [T+1] shifted at once (rows of one array)
        L = np.array(list(multipliers.values()), dtype=float)
        lam = dict(zip(multipliers, np.concatenate([L[:, 1:], L[:, -1:]], axis=1)))
    carried = {} if bounds is None or np.isnan(bounds).all() else dict(zip(spec.ids, bounds.tolist()))
    return WarmStart(step=step, controls=controls, applied=applied, multipliers=lam, bounds=carried,
                     bounds_age=bounds_age + 1, merge_gap=None if gate is None else gate.gap,
                     merge_go=gate is not None and gate.go, refresh=refresh if carried else None)


class _Rebound:
    """The solver's ``rebound`` (``solvers.ileq.solve_ileq``): when player i breaks down at the
    theta mapped on its carried bound, its bound in the LQ game that broke down (``_bound``, along
    the played thetas, never above the one used) and its user theta mapped onto that; the other
    players keep theirs. ``bounds`` [N], ``theta`` [N]: the bounds the thetas played were last
    mapped on, and those thetas."""

    def __init__(self, theta_user: np.ndarray, bounds: np.ndarray, theta: np.ndarray, scale: RiskScale):
        self.theta_user, self.scale = theta_user, scale
        self.bounds, self.theta = np.array(bounds, dtype=float), np.array(theta, dtype=float)

    def __call__(self, lq, player: int) -> np.ndarray | None:
        s, i = self.scale, player
        theta = np.asarray(lq.theta, float)
        b_i = min(self.bounds[i], float(_bound(lq, s, direction(self.theta_user, s))[i]))
        t_i = math.copysign(min(abs(float(game_theta(self.theta_user[i:i + 1], [b_i], s)[0])), abs(theta[i])), theta[i])
        if not abs(t_i) < abs(theta[i]):  # nothing lower: halving it is
            return None
        new = theta.copy()
        new[i] = t_i
        self.bounds[i], self.theta = b_i, new
        return new


def _scaled_game(game, ids: tuple, warm: WarmStart | None, scale: RiskScale, U0) -> tuple:
    """The game with the user's thetas mapped onto the scene's bound (``planner/risk_scale.py``),
    the bounds [N] used and their age: the previous plan's (refreshed on its solved game every
    ``refresh_steps`` plans, ``_next_bounds``). A human new to the game plays on the tightest
    carried human bound for one plan (age 0: the refresh on this plan's solved game is due);
    without a carried one (the first plan) all are computed about the initial guess
    (``scene_bound``; age 0)."""
    N = len(ids)
    if scale.mode == "raw":
        return game, np.full(N, np.nan), 0
    carried = warm.bounds if warm is not None else {}
    b = np.array([carried.get(vid, np.nan) for vid in ids], dtype=float)
    age = warm.bounds_age if warm is not None else 0
    new = np.isnan(b)
    if new.any() and not new[0] and not new[1:].all():
        # a human new to the game plays on the tightest bound of the humans carried (they share
        # the humans' noise model), for this plan only: its own comes with the refresh on the
        # game solved, due now (age 0), after the plan is out
        b[new] = np.nanmin(b[1:])
        age = 0
    elif new.any():
        X, _ = game.rollout(np.zeros((game.T, sum(game.m))) if U0 is None else U0)
        fresh = _bound(game.lq_approximation(X, np.zeros(N)), scale, direction(game.theta, scale))
        # a bound learnt from a breakdown rises again at most by RELAX per refresh
        b = np.where(np.isnan(b), fresh, np.minimum(fresh, RELAX * b))
        age = 0
    return replace(game, theta=game_theta(game.theta, b, scale)), b, age


def _points(X: np.ndarray, U: np.ndarray, k: int, t0: float, dt: float, x_off: float) -> tuple:
    """Agent k's samples 1..T of the path X [T+1, n], U [T, M] (game frame: x + x_off is the
    network's x [m]) from time t0 [s] at steps of dt [s]: speed, heading and the acceleration
    along the velocity (the last control for the last sample)."""
    o, c = NX * k, NU * k
    # the columns as Python floats first (the same arithmetic, without a numpy scalar per access)
    px, py, vxs, vys = (X[:, o + j].tolist() for j in (PX, PY, VX, VY))
    ax, ay = U[:, c].tolist(), U[:, c + 1].tolist()
    last = len(ax) - 1
    pts = []
    for s in range(1, X.shape[0]):
        vx, vy = vxs[s], vys[s]
        speed = math.hypot(vx, vy)
        heading = math.atan2(vy, vx) if speed > 1e-3 else 0.0
        a = min(s, last)
        along = (ax[a] * vx + ay[a] * vy) / speed if speed > 1e-3 else ax[a]
        # positional (t, x, y, speed, heading, accel): a frozen dataclass's __init__ by keyword costs a third more
        pts.append(TrajectoryPoint(t0 + s * dt, float(px[s] + x_off), py[s], speed, heading, along))
    return tuple(pts)


def braking_profile(state: WorldState, ego_id: str, horizon: int, dt: float, decel: float,
                    jerk: float = VehicleProfile().jerk_max) -> tuple:
    """A safe fallback: keep the heading, brake at ``decel`` [m/s2] to a stop, the braking built
    up from the ego's acceleration and released before standstill within ``jerk`` [m/s3]
    (``models.vehicle.release_decel``)."""
    ego = state.by_id()[ego_id]
    v = ego.speed if math.isfinite(ego.speed) and ego.speed > 0 else 0.0
    a = ego.accel if math.isfinite(ego.accel) else 0.0
    pts, x, y = [], ego.x, ego.y
    h = ego.heading if math.isfinite(ego.heading) else 0.0
    for s in range(1, horizon + 1):
        a = min(max(-decel, a - jerk * dt), a + jerk * dt)
        a = max(a, -release_decel(v, dt, jerk), -v / dt)
        dv = a * dt
        x += (v + 0.5 * dv) * dt * math.cos(h)
        y += (v + 0.5 * dv) * dt * math.sin(h)
        v = max(v + dv, 0.0)
        pts.append(TrajectoryPoint(t=state.time + s * dt, x=x, y=y, speed=v, heading=h, accel=a))
    return tuple(pts)


def plan_step(state: WorldState, ego_id: str, road: RoadModel, config: PlannerConfig,
              estimates: dict[str, HumanEstimate], warm: WarmStart | None = None) -> PlanOutcome:
    """Plan the ego's next ``horizon`` steps against its nearest humans.

    ``estimates`` gives each human's theta (and what it came from); humans without one play with
    theta 0. Never raises for numerical trouble and never returns NaN: a failed solve gives a
    braking profile flagged ``fallback`` with the reason.
    """
    # min(max()): np.clip's value, NaN included, without its call overhead per human
    thetas = {h: min(max(float(e.theta), config.theta_min), config.theta_max) for h, e in estimates.items()}
    try:
        out = _plan(state, ego_id, road, config, estimates, thetas, warm)
    except (ArithmeticError, ValueError, np.linalg.LinAlgError) as exc:
        out = fallback_outcome(state, ego_id, config, f"solver failed: {exc}")
    return _shielded(out, state, road, config, warm)


_DEFAULT_SHIELD, _DEFAULT_VEHICLE = ShieldConfig(), VehicleProfile()


def shield_settings(config: PlannerConfig) -> tuple[ShieldConfig, VehicleProfile]:
    """The RSS shield's settings and the ego's vehicle profile for ``config``: ``config.shield``
    and ``config.vehicle`` where the planner config carries them, the defaults otherwise."""
    return (getattr(config, "shield", None) or _DEFAULT_SHIELD, getattr(config, "vehicle", None) or _DEFAULT_VEHICLE)


def _shielded(out: PlanOutcome, state: WorldState, road: RoadModel, config: PlannerConfig,
              warm: WarmStart | None = None) -> PlanOutcome:
    """Every plan, solved or fallback, through the RSS shield (``planner/shield.py``), which starts
    a lateral response from the lateral acceleration of the step just executed (``warm.applied``).
    A plan the shield changed is what the car executes: its first step's lateral acceleration
    becomes the ego's ``applied`` one, the next plan's u_{-1} (else the next game's jerk bound,
    and the next abort, would start from the game's own plan, which was not driven)."""
    shield, vehicle = shield_settings(config)
    ego = out.plan.ego
    a_lat_now = float(warm.applied[ego][1]) if warm is not None and ego in warm.applied else 0.0
    plan = shield_plan(out.plan, state, road, shield, vehicle, a_lat_now)
    next_warm = out.warm
    if plan.shield is not None and plan.shield.intervened and next_warm is not None and ego in next_warm.applied:
        ay = executed_lat_accel(plan, state)
        if math.isfinite(ay):
            u = next_warm.applied[ego].copy()
            u[1] = ay
            next_warm = replace(next_warm, applied={**next_warm.applied, ego: u})
    return replace(out, plan=plan, warm=next_warm)


def executed_lat_accel(plan: Plan, state: WorldState) -> float:
    """The acceleration along the network's y [m/s2] over the first step of ``plan`` (the car
    follows the plan exactly): the change of ``speed sin(heading)`` from the ego's state to the
    plan's first point, over its time step; NaN without one."""
    ego = state.by_id().get(plan.ego)
    if ego is None or not plan.trajectory:
        return math.nan
    p0 = plan.trajectory[0]
    dt = p0.t - state.time
    if not dt > 0:
        return math.nan
    return (p0.speed * math.sin(p0.heading) - ego.speed * math.sin(ego.heading)) / dt


def fallback_outcome(state: WorldState, ego_id: str, config: PlannerConfig, reason: str) -> PlanOutcome:
    """The braking-profile plan, flagged with ``reason``."""
    traj = braking_profile(state, ego_id, config.horizon, config.dt, config.brake_decel,
                           (config.vehicle or VehicleProfile()).jerk_max)
    report = SolverReport(method="ileq", converged=False, fallback=True, reason=reason)
    plan = Plan(world=state.world, ego=ego_id, step=state.step, time=state.time, dt=config.dt,
                trajectory=traj, theta_ego=config.theta_ego, solver=report)
    return PlanOutcome(plan=plan, warm=None)


UNDER_WAY_SHARE = 0.25  # a merge is under way once the ego is this share of a lane width off the ramp's centre


def merge_decision(state: WorldState, ego_id: str, road: RoadModel, config: PlannerConfig,
                   warm: WarmStart | None) -> GapChoice | None:
    """The gap choice of a merging ego (``planner/merge_gap.py``), None when it does not apply."""
    settings = getattr(config, "merge_gap", None)
    ego = state.by_id()[ego_id]
    if settings is None or not settings.enabled or not merging(road, ego, config.target_lane):
        return None
    shield, vehicle = shield_settings(config)
    gate = choose_gap(state, ego_id, road, config.target_lane, rss_params(shield, vehicle), vehicle, settings,
                      warm.merge_gap if warm is not None else None, config.spacing)
    # a lane change under way is not called back by the gap choice: the shield aborts it if it
    # becomes dangerous (planner/shield.py), and turning back on a changed estimate would weave
    toward = (road.lane_y[config.target_lane] - ego.y) * (road.lane_y[config.target_lane] - road.ramp_y) > 0
    under_way = toward and abs(ego.y - road.ramp_y) > UNDER_WAY_SHARE * road.lane_width
    if not gate.go and warm is not None and warm.merge_go and under_way:
        gate = replace(gate, go=True, v_ref=max(gate.v_ref, float(ego.speed)))
    return gate


def _merge_hold(state, ego_id, road, config, gate: GapChoice | None) -> float | None:
    """[s] how much of a merge's lane change is left (its share of ``merge_gap.lateral_time_s``, by
    the ego's lateral position between the ramp's centre and the target lane's); None when the ego
    is not merging at an accepted gap."""
    if gate is None or not gate.go:
        return None
    return config.merge_gap.lateral_time_s * lane_change_left(road, config.target_lane, state.by_id()[ego_id].y)


def _game_targets(state, ego_id, road, config, gate: GapChoice | None) -> tuple:
    """(target lane, v_ref) the game is played with: the config's, or the gap choice's (holding:
    no target lane; the speed that reaches the gap, within the config's and the ramp's limits)."""
    if gate is None:
        return config.target_lane, config.v_ref
    v_ref = gate.v_ref if config.v_ref is None else min(config.v_ref, gate.v_ref)
    ego = state.by_id()[ego_id]
    if road.ramp_speed_limit is not None and road.acc_start_x is not None and ego.x < road.acc_start_x:
        v_ref = min(v_ref, road.ramp_speed_limit)
    if not gate.go and road.ramp_end_x is not None:
        # holding: a car that must wait stops where it can still steer into the lane from rest
        _, vehicle = shield_settings(config)
        x_stop = road.ramp_end_x - road.lane_width / math.tan(vehicle.heading_max) - ego.length - 2.0
        # the speed from which its comfort stop (braking built up at the comfort jerk from its
        # measured acceleration, the brake released before standstill) ends at x_stop
        a_now = ego.accel if math.isfinite(ego.accel) else 0.0
        v_ref = min(v_ref, stop_speed(max(0.0, x_stop - ego.x), vehicle.b_comfort, vehicle.jerk_comfort, a_now))
    return (config.target_lane if gate.go else None), v_ref


def _plan(state, ego_id, road, config, estimates, thetas, warm) -> PlanOutcome:
    gate = merge_decision(state, ego_id, road, config, warm)
    target_lane, v_ref = _game_targets(state, ego_id, road, config, gate)
    spec = build_game(state, ego_id, road, thetas, config.theta_ego, horizon=config.horizon, dt=config.dt,
                      radius_m=config.radius_m, max_humans=config.max_humans,
                      target_lane=target_lane, v_ref=v_ref, accel_std=config.accel_std,
                      lat_accel_std=config.lat_accel_std, human_accel_std=config.human_accel_std,
                      human_lat_accel_std=config.human_lat_accel_std, weights=config.weights, spacing=config.spacing,
                      vehicle=config.vehicle, comfort_jerk=config.comfort_jerk, comfort_lateral=config.comfort_lateral,
                      prev_lat_accel={k: float(u[1]) for k, u in (warm.applied if warm else {}).items()},
                      merge_hold_s=_merge_hold(state, ego_id, road, config, gate))
    al = config.al if warm is None else replace(config.al, max_outer=config.al.warm_max_outer,
                                                inner_max_iter=config.al.warm_inner_max_iter)
    warm = refresh_bounds(warm, config.risk_scale)  # if the adapter did not, after the last plan
    U0 = _warm_controls(warm, spec, config.horizon)
    game, bounds, age = _scaled_game(spec.game, spec.ids, warm, config.risk_scale, U0)
    rebound = _Rebound(np.asarray(spec.game.theta, float), bounds, np.asarray(game.theta, float), config.risk_scale)
    ileq = replace(config.ileq, focus=0 if config.converge_on_ego else None)
    cres = solve_constrained(game, spec.constraints, U0, warm.multipliers if warm else None, al, ileq,
                             checked=(0,),  # the ego's constraints decide; the humans' model them
                             rebound=None if config.risk_scale.mode == "raw" else rebound)
    result = cres.inner
    if result.rebounds:
        bounds, age = rebound.bounds, 0  # the bound of the game solved is due (_next_bounds)
    humans = {h: estimates.get(h, HumanEstimate(cmetric=None, theta=0.0, cls="neutral"))
              for h in spec.ids[1:]}
    finite = np.all(np.isfinite(result.X)) and np.all(np.isfinite(result.U))
    shrunk = tuple(spec.ids[i] for i in result.shrunk)
    if finite:
        traj = _points(result.X, result.U, 0, state.time, config.dt, spec.x_offset)
        preds = {vid: _points(result.X, result.U, k, state.time, config.dt, spec.x_offset)
                 for k, vid in enumerate(spec.ids) if k > 0}
        scale = config.risk_scale
        # Python floats: the codec converts the plan directly (a numpy scalar sends it the slow way)
        # the theta played on the user's scale: the user's own where it is the one last mapped on
        # its bound (``_Rebound.theta``); the inverse map (about 70 us a player) only for a shrink
        given = np.clip(np.asarray(spec.game.theta, float), -scale.user_max, scale.user_max)
        used = {vid: float(given[k]) if result.theta[k] == rebound.theta[k]
                else float(user_theta(result.theta[k], bounds[k], scale)) for k, vid in enumerate(spec.ids)}
        humans = {h: HumanEstimate(e.cmetric, used[h], e.cls, e.window_s) for h, e in humans.items()}
        feasible = cres.violation <= config.al.tol
        reason = result.reason
        if not feasible:
            what = "/".join(map(str, cres.worst))
            reason = "; ".join(filter(None, [reason, f"constraint {what} violated by {cres.violation:.2f}"]))
        report = SolverReport(method="ileq", iterations=cres.iterations, converged=result.converged and feasible,
                              solve_ms=cres.solve_time_s * 1e3, breakdown_clamped=shrunk,
                              fallback=False, reason=reason, bound_rebounds=result.rebounds,
                              theta_game={vid: float(result.theta[k]) for k, vid in enumerate(spec.ids)},
                              theta_bound={} if scale.mode == "raw" else
                              {vid: float(bounds[k]) for k, vid in enumerate(spec.ids)})
        refresh = None
        if scale.mode != "raw":
            bounds, refresh = _next_bounds(bounds, age, rebound.theta, result, scale)
        warm_next = _shift(result, spec, state.step, cres.multipliers, bounds, age, gate, refresh)
        theta_ego = used[spec.ids[0]]
    else:
        return fallback_outcome(state, ego_id, config, "non-finite solution")
    plan = Plan(world=state.world, ego=ego_id, step=state.step, time=state.time, dt=config.dt,
                trajectory=traj, predictions=preds, humans=humans, theta_ego=theta_ego, solver=report)
    return PlanOutcome(plan=plan, warm=warm_next, result=result, spec=spec, constrained=cres)
