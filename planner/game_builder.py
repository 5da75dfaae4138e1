"""From a scene to the interactive game: the ego and its relevant humans, each a point mass.

Frame: x is measured from the ego's current x (conditioning; shifted back in the plan), y is the
network's y. Agent k's state is ``[p_x, p_y, v_x, v_y]`` at rows 4k:4k+4 of the joint state and
its controls ``[a_x, a_y]`` at 2k:2k+2 (``models.dynamics``); agent 0 is the ego.

Costs (``models.costs``), per agent:

* ego: reference speed (``v_ref`` or the road's limit), lateral speed to 0, the target lane's
  centre (the merge: lane 0; otherwise its current lane), road edges (the on-ramp's edge until
  the ramp ends, then lane 0's edge), proximity to every human;
* human: its current speed (a human is assumed to want to keep it), its current lane's centre,
  lateral speed to 0, road edges, proximity to the ego and to the other humans;
* on the ramp proper (before the acceleration lane), every player: its centre line as a car
  drives it (``RoadModel.ramp_path``: SUMO's polyline with its corners rounded to arcs it can take
  at the ramp's limit within ``a_lat_comfort``) instead of a lane centre, its velocity along the
  ramp's direction where it is (``PathHeading``) instead of a lateral speed of 0, and the ramp
  lane's edges along its curve (``PathBand``); the ego keeps to that line with ``ramp_lane``;
* effort ``w_ax a_x^2 + w_ay a_y^2``.

Constraints (``models.constraints``), every player: for each other agent, the speed-dependent
spacing ``Spacing`` as the follower (at the steps it is behind; the ego with ``time_headway``, a
human with ``human_time_headway``), and its speed in [0, v_max]. Control bounds
(``solvers.ileq.ControlBounds``), every player, from the ``VehicleProfile``: a_x in
[-b_emergency, a_max], |a_y| <= a_lat_comfort (``comfort_lateral=False``: a_lat_max), v_x in [0, v_max], |a_y,t - a_y,t-1| <= jerk_max dt and
|a_x,t - a_x,t-1| <= j dt with j = jerk_comfort (ISO 15622; ``comfort_jerk=False``: jerk_max), the
same along and across the path (the speed's change and its rate from the measured acceleration,
the normal acceleration; the brake released before a stop at jerk_max: ``ControlBounds``). A
player that starts with a spacing deficit (a cut-in) closes it along its comfort response (the
constraint's recovery slack); braking beyond that is the RSS shield's job, which may use the car's
full jerk. (Letting the game plan at jerk_max whenever a deficit existed made its first controls
alternate at the rate bound from one replan to the next: p95 |jerk| 9.7 m/s3 on a dense 2-lane
highway, 2.5 with comfort jerk throughout.)

Players (``select_humans``): first the leader and the follower of the ego in its lane (any car
whose lateral extent overlaps the ego's or is about to counts as in its lane), in the merge target
lane and in each adjacent lane, then the nearest others, up to ``max_humans``.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, replace

import numpy as np

from riskgame.models.constraints import Bound, Spacing
from riskgame.models.costs import Hinge, Path, PathBand, PathHeading, PlayerCost, Proximity, Tracking
from riskgame.models.dynamics import NU, NX, PX, PY, VX, VY, joint_matrices, velocity_noise
from riskgame.models.road import RoadModel
from riskgame.models.scene import VehicleState, WorldState
from riskgame.models.spacing import bumper_gap, lateral_clearance
from riskgame.models.vehicle import VehicleProfile
from riskgame.solvers.ileq import ControlBounds, NonlinearGame


@dataclass(frozen=True)
class GameWeights:
    """Cost weights (per step, squared residual units)."""

    speed: float = 1.0  # (v_x - v_ref)^2 [1/(m/s)^2]
    lateral_speed: float = 1.0  # v_y^2 (on the ramp proper (v_y - v_x f'(p_x))^2, f its centre line)
    lane: float = 2.0  # ego: (p_y - target lane centre)^2 [1/m^2]
    ramp_lane: float = 50.0  # ego on the ramp proper: (p_y - f(p_x))^2 [1/m^2], one lane to keep
    #   (the effort on a_y makes the car cut a corner: at 10, braking through the merge network's
    #   0.148 rad corner, its box went 0.18 m over the lane's inner edge; at 50, 0.04 m)
    human_lane: float = 10.0  # human: (p_y - its lane centre)^2 (SUMO humans keep their lane)
    edge: float = 50.0  # hinge past a road edge (less half a car width)
    proximity: float = 400.0  # w max(0, 1 - d)^2 between two agents (d: elliptic distance)
    prox_Lx: float = 9.0  # [m] ellipse half-axis along the road
    prox_Ly: float = 2.6  # [m] ellipse half-axis across the road (< lane width: neighbours in
    #                        adjacent lanes at their centres are not penalised)
    accel: float = 1.0  # a_x^2 [1/(m/s2)^2]
    lat_accel: float = 2.0  # a_y^2


@dataclass(frozen=True)
class SpacingSettings:
    """The spacing constraint ``s0 + T_h v_f + max(0, (v_f^2 - v_l^2)/(2 b)) - gap <= 0``."""

    s0: float = 2.0  # [m] standstill gap (IDM s0, Treiber, Hennecke & Helbing 2000)
    time_headway: float = 1.5  # [s] the ego's time gap (IDM T = 1.5 s; ISO 15622 offers 1.5-2.2 s)
    human_time_headway: float = 1.0  # [s] a human's time gap in the game (SUMO Krauss tau = 1 s)
    decel: float = 3.5  # [m/s2] braking that closes the speed difference (ISO 15622 comfort, b_comfort)
    lateral_gate: float = 1.0  # [m] lateral clearance from which the pair's constraint is off
    #   (cars at the centres of 3.2 m lanes, 1.8 m wide, have 1.4 m: off)
    eps: float = 0.5  # [m] smoothing of the braking-distance max (adds at most eps/2)
    recovery_time: float = 4.0  # [s] a deficit present at the start (boxes overlapping laterally,
    #   e.g. after a cut-in) must not grow and is closed linearly over this time (ISO 15622 ACC
    #   re-opens a gap after a cut-in at bounded deceleration; collision avoidance proper is the
    #   RSS shield's job)
    lateral_push: bool = True  # the gate's lateral derivative in the constraint's linearization
    #   (True: exact, a deficit may also be resolved sideways, within the road's edges; False: by
    #   speed only, models.constraints.Spacing)


@dataclass(frozen=True)
class GameSpec:
    """What the planner chose to play: agent ids (ego first), the game and each player's
    constraints (``constraints[i]`` kept by player i)."""

    ids: tuple[str, ...]
    game: NonlinearGame
    x_offset: float  # [m] subtract from network x to get game x
    constraints: tuple[tuple, ...] = ()


def _lane_of(road: RoadModel, v: VehicleState) -> int:
    return road.nearest_lane(v.y)


def select_humans(state: WorldState, ego: VehicleState, radius_m: float, k: int, road: RoadModel | None = None,
                  target_lane: int | None = None, lateral_gate: float = 1.0) -> list[VehicleState]:
    """Up to k humans within radius_m of the ego (Euclidean), relevant ones first.

    Without a road: the k nearest. With one: first the leader and the follower (nearest by
    bumper gap) among the cars in the ego's lane (its lane by ``nearest_lane``, or laterally
    closer than ``lateral_gate`` [m] to the ego's box: a car cutting in), then in the target lane,
    then in each adjacent lane (the one nearer to the ego first), then the nearest others.
    """
    near = []
    for v in state.vehicles:
        if v.id == ego.id:
            continue
        d = math.hypot(v.x - ego.x, v.y - ego.y)
        if d <= radius_m:
            near.append((d, v.id, v))
    near.sort()
    if road is None:
        return [v for _, _, v in near[:k]]
    own = _lane_of(road, ego)
    n_lanes = len(road.lane_y)
    lanes = [own]
    if target_lane is not None and target_lane not in lanes:
        lanes.append(target_lane)
    adjacent = [0] if own == -1 else [j for j in (own - 1, own + 1) if 0 <= j < n_lanes]
    if own == 0 and road.ramp_y is not None:
        adjacent.append(-1)
    adjacent.sort(key=lambda j: abs((road.ramp_y if j == -1 else road.lane_y[j]) - ego.y))
    lanes += [j for j in adjacent if j not in lanes]
    picked: list[VehicleState] = []
    lane_of = {v.id: _lane_of(road, v) for _, _, v in near}  # each car's lane, once

    def in_lane(v: VehicleState, lane: int) -> bool:
        if lane_of[v.id] == lane:
            return True
        return lane == own and lateral_clearance(v.y, ego.y, v.width, ego.width) < lateral_gate

    for lane in lanes:
        ahead = [(bumper_gap(v.x, ego.x, v.length, ego.length), v.id, v) for _, _, v in near
                 if v.x >= ego.x and in_lane(v, lane)]
        behind = [(bumper_gap(ego.x, v.x, ego.length, v.length), v.id, v) for _, _, v in near
                  if v.x < ego.x and in_lane(v, lane)]
        for group in (ahead, behind):
            if group:
                v = min(group, key=lambda e: (e[0], e[1]))[2]
                if v not in picked:
                    picked.append(v)
    chosen = {v.id for v in picked}  # ids are unique: a dataclass comparison field by field is slow
    rest = [v for _, _, v in near if v.id not in chosen]
    return (picked + rest)[:k]


def _agent_state(v: VehicleState, x_offset: float) -> np.ndarray:
    return np.array([v.x - x_offset, v.y, v.speed * math.cos(v.heading), v.speed * math.sin(v.heading)])


def build_game(state: WorldState, ego_id: str, road: RoadModel, thetas: dict[str, float],
               theta_ego: float, *, horizon: int, dt: float, radius_m: float, max_humans: int,
               target_lane: int | None, v_ref: float | None, accel_std: float, lat_accel_std: float,
               weights: GameWeights = GameWeights(), merge_len_m: float = 60.0,
               spacing: SpacingSettings | None = SpacingSettings(), vehicle: VehicleProfile | None = VehicleProfile(),
               prev_lat_accel: dict | None = None, comfort_jerk: bool = True, comfort_lateral: bool = True,
               human_accel_std: float | None = None, human_lat_accel_std: float | None = None,
               merge_hold_s: float | None = None) -> GameSpec:
    """The game for ``ego_id`` in ``state``. ``thetas`` maps human id -> theta (missing: 0).

    ``spacing`` None: no spacing constraints; ``vehicle`` None: no bounds (and no speed
    constraints). ``prev_lat_accel``: id -> a_y [m/s2] of the previous plan at the step just
    executed (the jerk bound's u_{-1}; missing: 0); a_x's u_{-1} is the vehicle's ``accel``.
    ``comfort_jerk``: every player plans within ``jerk_comfort`` (False: within ``jerk_max``);
    ``comfort_lateral``: within ``a_lat_comfort`` across its path (False: ``a_lat_max``). ``human_accel_std``,
    ``human_lat_accel_std`` [m/s2]: the humans' noise (None: the ego's), the planner's uncertainty
    about what they will do. ``merge_hold_s`` [s]: the ego is merging into ``target_lane`` at a gap
    the gap choice accepted (``planner/merge_gap.py``), with this much of its lane change left: a
    spacing deficit to a car ahead in that lane is the merge's, held that long and then closed
    (``_with_recovery``); None: not merging.
    """
    vehicles = state.by_id()
    ego = vehicles[ego_id]
    gate = spacing.lateral_gate if spacing is not None else 1.0
    humans = select_humans(state, ego, radius_m, max_humans, road, target_lane, gate)
    agents = [ego] + humans
    K = len(agents)
    n, M = NX * K, NU * K
    x_off = ego.x
    x0 = np.concatenate([_agent_state(v, x_off) for v in agents])
    hx = accel_std if human_accel_std is None else human_accel_std
    hy = lat_accel_std if human_lat_accel_std is None else human_lat_accel_std
    A, B, W = _dynamics(K, dt, (accel_std,) + (hx,) * (K - 1), (lat_accel_std,) + (hy,) * (K - 1))
    w = weights
    half_w = 0.5 * max(ego.width, 1.0)
    costs = []
    big = 1e6  # [m] an inactive bound
    ramp_x, ramp_yy = road.ramp_path((vehicle or VehicleProfile()).a_lat_comfort)  # the corners rounded
    ramp_x = ramp_x - x_off
    lane_x = np.array([x for x, _ in road.ramp_shape]) - x_off  # the ramp lane's own centre line
    lane_y = np.array([y for _, y in road.ramp_shape])
    # pairs of players both on the ramp side measure their lateral distance across the ramp laid
    # straight (in y a car behind on the ramp's slope is lower by the slope times the gap)
    shift_x, shift_y = road.ramp_shift()
    frame = {"shift_x": shift_x - x_off, "shift_y": shift_y} if shift_x.size else {}
    ramp_side = [road.on_ramp_side(v.y) for v in agents]
    for k, v in enumerate(agents):
        o = NX * k
        on_ramp = ramp_side[k]
        on_ramp_proper = on_ramp and road.acc_start_x is not None and v.x < road.acc_start_x
        if k == 0:
            vr = road.speed_limit if v_ref is None else v_ref
            if on_ramp_proper and road.ramp_speed_limit is not None and v_ref is None:
                vr = road.ramp_speed_limit
            target_y = road.lane_y[target_lane] if target_lane is not None else _lane_centre(road, ego.y)
            px, py = _ego_path(road, v, target_y, target_lane is not None, merge_len_m,
                               (ramp_x + x_off, ramp_yy)) if on_ramp else (np.array([0.0]), np.array([target_y]))
            px = px - x_off
            w_lane = w.lane
        else:
            vr = max(v.speed, 0.0)
            # a human on the ramp proper follows it (its nearest lane centre is the acceleration lane's)
            px, py = (ramp_x, ramp_yy) if on_ramp_proper else (np.array([0.0]), np.array([_lane_centre(road, v.y)]))
            w_lane = w.human_lane
        # on the ramp proper: the velocity along the ramp's direction where the car is (flat past
        # its end), not one lateral speed for the whole horizon
        heading = PathHeading(n, o + PX, ramp_x, ramp_yy, w.lateral_speed) if on_ramp_proper \
            else Tracking(n, o + VY, 0.0, w.lateral_speed)
        terms = [Tracking(n, o + VX, vr, w.speed), heading, Path(n, o + PX, px, py, w_lane)]
        if k == 0 and on_ramp_proper and w.ramp_lane > w.lane:
            terms.append(Path(n, o + PX, ramp_x, ramp_yy, w.ramp_lane - w.lane, road.acc_start_x - x_off))
        if on_ramp_proper:  # the ramp lane's edges along its centre line (the road's edges above are in y)
            terms.append(PathBand(n, o + PX, lane_x, lane_y, max(0.5 * road.lane_width - 0.5 * v.width, 0.0), w.edge,
                                  road.acc_start_x - x_off))
        top = road.y_max - half_w
        terms.append(_term(Hinge, n, o + PY, 1.0, top, top, o + PX, math.inf, w.edge))
        if on_ramp and road.acc_start_x is not None:
            # on the ramp proper: no lower edge in y (its edges follow the ramp's curve, PathBand
            # above); on the acceleration lane: its edge; past the ramp's end: lane 0's edge
            terms.append(_term(Hinge, n, o + PY, -1.0, -big, road.ramp_y_min + half_w, o + PX,
                               road.acc_start_x - x_off, w.edge))
            terms.append(_term(Hinge, n, o + PY, -1.0, -big, road.y_min + half_w, o + PX, road.ramp_end_x - x_off,
                               w.edge))
        else:
            terms.append(_term(Hinge, n, o + PY, -1.0, road.y_min + half_w, road.y_min + half_w, o + PX, math.inf,
                               w.edge))
        if K > 1:
            others_k = [j for j in range(K) if j != k]
            terms.append(_term(Proximity, n, o + PX, tuple(NX * j + PX for j in others_k), w.proximity, w.prox_Lx,
                               w.prox_Ly, **_framed(frame, [ramp_side[k] and ramp_side[j] for j in others_k])))
        costs.append(PlayerCost(n, tuple(terms)))
    R = np.zeros((K, M, M))
    for k in range(K):
        R[k, NU * k, NU * k] = 2.0 * w.accel
        R[k, NU * k + 1, NU * k + 1] = 2.0 * w.lat_accel
    theta = np.array([theta_ego] + [float(thetas.get(h.id, 0.0)) for h in humans])
    ids = tuple(v.id for v in agents)
    cons = []
    for k, v in enumerate(agents):
        mine = []
        others = [(j, u) for j, u in enumerate(agents) if j != k]
        if spacing is not None and others:
            th = spacing.time_headway if k == 0 else spacing.human_time_headway
            c = _term(Spacing, n, NX * k + PX, tuple(NX * j + PX for j, _ in others),
                      tuple(("gap", v.id, u.id) for _, u in others), len_f=v.length,
                      len_l=tuple(u.length for _, u in others), wid_f=v.width,
                      wid_l=tuple(u.width for _, u in others), s0=spacing.s0, time_headway=th,
                      decel=spacing.decel, lateral_gate=spacing.lateral_gate, eps=spacing.eps,
                      lateral_push=spacing.lateral_push,
                      **_framed(frame, [ramp_side[k] and ramp_side[j] for j, _ in others]))
            merge = k == 0 and merge_hold_s is not None and target_lane is not None
            accepted = frozenset(u.id for _, u in others if merge and u.x > v.x
                                 and road.nearest_lane(u.y) == target_lane)
            jerk = (vehicle or VehicleProfile()).jerk_comfort if comfort_jerk else (vehicle or VehicleProfile()).jerk_max
            mine.append(_with_recovery(c, x0, v, [u for _, u in others], horizon, dt, spacing.recovery_time, road,
                                       jerk, accepted, merge_hold_s or 0.0))
        if vehicle is not None:
            mine.append(_term(Bound, n, (NX * k + VX,) * 2, (1.0, -1.0), (vehicle.v_max, 0.0),
                              (("v_max", v.id), ("v_min", v.id))))
        # the road's edges as hard bounds (the edge hinges above only price them): the left edge
        # always; the right one of lane 0, or on the ramp side that of the acceleration lane
        # (none on the on-ramp proper, whose curved edges only the PathBand cost prices)
        hw = 0.5 * v.width
        if not road.on_ramp_side(v.y):
            right = road.y_min + hw
        elif road.acc_start_x is None or v.x >= road.acc_start_x:
            right = road.ramp_y_min + hw
        else:
            right = None
        if right is None:
            mine.append(_term(Bound, n, (NX * k + PY,), (1.0,), (max(road.y_max - hw, v.y),), (("road_left", v.id),)))
        else:
            mine.append(_term(Bound, n, (NX * k + PY,) * 2, (1.0, -1.0), (max(road.y_max - hw, v.y), min(right, v.y)),
                              (("road_left", v.id), ("road_right", v.id))))
        cons.append(tuple(mine))
    bounds = None if vehicle is None else _bounds(agents, vehicle, dt, prev_lat_accel or {}, [not comfort_jerk] * K,
                                                   vehicle.a_lat_comfort if comfort_lateral else vehicle.a_lat_max)
    game = NonlinearGame(A=A, B=B, W=W, costs=tuple(costs), R=R, theta=theta, x0=x0,
                         m=(NU,) * K, T=horizon, dt=dt, names=ids, bounds=bounds)
    return GameSpec(ids=ids, game=game, x_offset=x_off, constraints=tuple(cons))


@functools.lru_cache(maxsize=1024)
def _shared(kind: type, *args, **kwargs):
    """``kind(*args, **kwargs)``, one object for equal (hashable) arguments: the terms and
    constraints are frozen, and a scene's players come back plan after plan with the same road
    edges, proximity and spacing pairs and speed bounds (built and validated once)."""
    return kind(*args, **kwargs)


def _term(kind: type, *args, **kwargs):
    """``kind(*args, **kwargs)``: shared across plans (``_shared``) when every argument is
    hashable, built anew otherwise (a lateral frame's arrays)."""
    try:
        hash((args, tuple(kwargs.values())))
    except TypeError:
        return kind(*args, **kwargs)
    return _shared(kind, *args, **kwargs)


@functools.lru_cache(maxsize=64)
def _dynamics(K: int, dt: float, accel_std: tuple, lat_accel_std: tuple) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A [4K, 4K], B [4K, 2K], W [4K, 4K]) of K agents, step dt [s], noise stds [m/s2] per agent
    (``models.dynamics.joint_matrices``, ``velocity_noise``), read-only: the plans of a scene share
    them."""
    A, B = joint_matrices(K, dt)
    W = velocity_noise(K, dt, list(accel_std), list(lat_accel_std))
    for a in (A, B, W):
        a.setflags(write=False)
    return A, B, W


def _framed(frame: dict, framed: list[bool]) -> dict:
    """A pair term's lateral-frame arguments: ``frame`` for the pairs ``framed``, none if none is."""
    return {**frame, "framed": tuple(framed)} if frame and any(framed) else {}


def _with_recovery(c: Spacing, x0: np.ndarray, f: VehicleState, leaders: list[VehicleState], T: int,
                   dt: float, recovery_time: float, road: RoadModel, jerk: float,
                   accepted: frozenset = frozenset(), hold_s: float = 0.0) -> Spacing:
    """The constraint with a slack for each leader that the follower is behind, within the
    lateral gate at the start (boxes overlapping or closer than ``lateral_gate`` across: a car
    cutting in counts before it overlaps) and the spacing short by h_0 > 0 (the deficit exists;
    the game did not create it):

        sigma_t = max(h_0 max(0, 1 - t dt / t_rec),  h_ref_t)

    A leader in ``accepted`` (ids: the cars ahead in the lane a merging ego goes into, at the gap
    its gap choice accepted with a shorter time gap than the game's) counts wherever it is
    across, and its deficit is held for ``hold_s`` [s] (the rest of the lane change) before it
    closes: t dt becomes max(0, t dt - hold_s) in the first term.

    h_ref_t the deficit along the follower's comfort response: its acceleration goes from its
    current value to -decel at ``jerk`` [m/s3], the leader keeps its speed. The first term closes
    the deficit linearly over t_rec; the second keeps the constraint feasible where even that
    response cannot (the first steps after a cut-in, while the gap still shrinks)."""
    slack = None  # [T+1, K] once a leader needs one
    vf0 = max(float(x0[c.f + 2]), 0.0)
    xs = vs = None
    for k, (l, j) in enumerate(zip(leaders, c.leaders)):
        if f.x > l.x:
            continue
        merge = l.id in accepted
        y_f, y_l = (float(road.across_ramp(f.x, f.y)), float(road.across_ramp(l.x, l.y))) if c.framed[k] else (f.y, l.y)
        if not merge and lateral_clearance(y_f, y_l, f.width, l.width) >= c.lateral_gate:
            continue
        gap0 = (x0[j] - x0[c.f]) - 0.5 * (c.len_f + c.len_l[k])
        vl = max(float(x0[j + 2]), 0.0)
        h0 = float(c.required(vf0, vl)[0] - gap0)
        if h0 <= 0.0:
            continue
        if xs is None:  # the follower's comfort response (exact ZOH steps, speed clipped at 0)
            a = f.accel if math.isfinite(f.accel) else 0.0
            xs, vs, x, v = [0.0], [vf0], 0.0, vf0
            for _ in range(T):
                a = max(a - jerk * dt, -c.decel)
                dv = max(a * dt, -v)
                x += v * dt + 0.5 * dv * dt
                v += dv
                xs.append(x)
                vs.append(v)
            xs, vs = np.array(xs), np.array(vs)
        t = np.arange(T + 1) * dt
        h_ref = c.required(vs, vl)[0] - (gap0 + vl * t - xs)
        if slack is None:
            slack = np.zeros((T + 1, len(leaders)))
        t_close = np.maximum(0.0, t - hold_s) if merge else t
        slack[:, k] = np.maximum(np.maximum(h0 * np.maximum(0.0, 1.0 - t_close / recovery_time), h_ref), 0.0)
    return c if slack is None or not np.any(slack) else replace(c, slack=slack)


def _bounds(agents: list[VehicleState], p: VehicleProfile, dt: float, prev_ay: dict,
            physical_jerk: list[bool], a_lat: float) -> ControlBounds:
    """Every player's control bounds from the vehicle profile (module docstring); the rate bound
    of a_x is ``jerk_max dt`` for the players in ``physical_jerk``, ``jerk_comfort dt`` for the
    others; that of a_y is ``jerk_max dt``; the acceleration across the path at most ``a_lat``
    [m/s2]."""
    K = len(agents)
    lo = np.tile([-p.b_emergency, -a_lat], K)
    hi = np.tile([p.a_max, a_lat], K)
    u_prev = np.zeros(NU * K)
    for k, v in enumerate(agents):
        ax = v.accel if math.isfinite(v.accel) else 0.0
        ay = float(prev_ay.get(v.id, 0.0))
        u_prev[NU * k:NU * k + NU] = (ax, ay if math.isfinite(ay) else 0.0)
    vel_row = np.ravel([(NX * k + VX, -1) for k in range(K)])
    # a_x: comfort unless hard; a_y: always jerk_max (the LQ step does not see the rate clamp, and
    # a lateral rate of 2.5 m/s3 lags its lane-keeping feedback enough to overshoot a lane change
    # by more than a lane: measured in tests/planner)
    rate = np.ravel([((p.jerk_max if hard else p.jerk_comfort) * dt, p.jerk_max * dt) for hard in physical_jerk])
    lon_of = np.ravel([(-1, NU * k) for k in range(K)])  # a_y of agent k pairs with its a_x
    lat_row = np.ravel([(-1, NX * k + VY) for k in range(K)])
    # along the path from the measured acceleration (SUMO's, the change of the logged speed),
    # releasing the brake before a stop within the rate bound (solvers.ileq.ControlBounds)
    path_prev = np.ravel([(u_prev[NU * k], np.nan) for k in range(K)])
    return ControlBounds(lo=lo, hi=hi, rate=rate, u_prev=u_prev, vel_row=vel_row,
                         v_lo=np.zeros(NU * K), v_hi=np.full(NU * K, p.v_max), lon_of=lon_of, lat_row=lat_row,
                         lat_ratio=math.tan(p.heading_max), release_dt=dt, path_accel_prev=path_prev,
                         rate_max=np.full(NU * K, p.jerk_max * dt))


def _ego_path(road: RoadModel, ego: VehicleState, target_y: float, merge: bool,
              merge_len_m: float, ramp: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """The ego's centre line from the ramp side: along the ramp (``ramp``: its driven centre line,
    x [P], y [P]), then (merging) over ``merge_len_m`` into the target lane once on the
    acceleration lane."""
    pts = list(zip(*ramp))
    if not pts:
        pts = [(ego.x, road.ramp_y)]
    start = max(road.acc_start_x or ego.x, ego.x)
    if merge:
        pts += [(start + merge_len_m, target_y)]
    else:
        pts += [(start + 1.0, road.ramp_y)]
    xs, ys = zip(*pts)
    return np.array(xs), np.array(ys)


def _lane_centre(road: RoadModel, y: float) -> float:
    k = road.nearest_lane(y)
    return road.ramp_y if k == -1 else road.lane_y[k]
