"""From a scene to the interactive game: the ego and its k nearest humans, each a point mass.

Frame: x is measured from the ego's current x (conditioning; shifted back in the plan), y is the
network's y. Agent k's state is ``[p_x, p_y, v_x, v_y]`` at rows 4k:4k+4 of the joint state and
its controls ``[a_x, a_y]`` at 2k:2k+2 (``models.dynamics``); agent 0 is the ego.

Costs (``models.costs``), per agent:

* ego: reference speed (``v_ref`` or the road's limit), lateral speed to 0, the target lane's
  centre (the merge: lane 0; otherwise its current lane), road edges (the on-ramp's edge until
  the ramp ends, then lane 0's edge), proximity to every human;
* human: its current speed (a human is assumed to want to keep it), its current lane's centre,
  lateral speed to 0, road edges, proximity to the ego and to the other humans;
* effort ``w_ax a_x^2 + w_ay a_y^2``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from riskgame.models.costs import Hinge, Path, PlayerCost, Proximity, Tracking
from riskgame.models.dynamics import NU, NX, PX, PY, VX, VY, joint_matrices, velocity_noise
from riskgame.models.road import RoadModel
from riskgame.models.scene import VehicleState, WorldState
from riskgame.solvers.ileq import NonlinearGame


@dataclass(frozen=True)
class GameWeights:
    """Cost weights (per step, squared residual units)."""

    speed: float = 1.0  # (v_x - v_ref)^2 [1/(m/s)^2]
    lateral_speed: float = 1.0  # v_y^2
    lane: float = 2.0  # ego: (p_y - target lane centre)^2 [1/m^2]
    human_lane: float = 10.0  # human: (p_y - its lane centre)^2 (SUMO humans keep their lane)
    edge: float = 50.0  # hinge past a road edge (less half a car width)
    proximity: float = 400.0  # w max(0, 1 - d)^2 between two agents (d: elliptic distance)
    prox_Lx: float = 9.0  # [m] ellipse half-axis along the road
    prox_Ly: float = 2.6  # [m] ellipse half-axis across the road (< lane width: neighbours in
    #                        adjacent lanes at their centres are not penalised)
    accel: float = 1.0  # a_x^2 [1/(m/s2)^2]
    lat_accel: float = 2.0  # a_y^2


@dataclass(frozen=True)
class GameSpec:
    """What the planner chose to play: agent ids (ego first), their thetas and the game."""

    ids: tuple[str, ...]
    game: NonlinearGame
    x_offset: float  # [m] subtract from network x to get game x


def select_humans(state: WorldState, ego: VehicleState, radius_m: float, k: int) -> list[VehicleState]:
    """The k nearest humans within radius_m of the ego (Euclidean, ties by id)."""
    near = []
    for v in state.vehicles:
        if v.id == ego.id:
            continue
        d = math.hypot(v.x - ego.x, v.y - ego.y)
        if d <= radius_m:
            near.append((d, v.id, v))
    near.sort()
    return [v for _, _, v in near[:k]]


def _agent_state(v: VehicleState, x_offset: float) -> np.ndarray:
    return np.array([v.x - x_offset, v.y, v.speed * math.cos(v.heading), v.speed * math.sin(v.heading)])


def build_game(state: WorldState, ego_id: str, road: RoadModel, thetas: dict[str, float],
               theta_ego: float, *, horizon: int, dt: float, radius_m: float, max_humans: int,
               target_lane: int | None, v_ref: float | None, accel_std: float, lat_accel_std: float,
               weights: GameWeights = GameWeights(), merge_len_m: float = 60.0) -> GameSpec:
    """The game for ``ego_id`` in ``state``. ``thetas`` maps human id -> theta (missing: 0)."""
    vehicles = state.by_id()
    ego = vehicles[ego_id]
    humans = select_humans(state, ego, radius_m, max_humans)
    agents = [ego] + humans
    K = len(agents)
    n, M = NX * K, NU * K
    x_off = ego.x
    x0 = np.concatenate([_agent_state(v, x_off) for v in agents])
    A, B = joint_matrices(K, dt)
    W = velocity_noise(K, dt, accel_std, lat_accel_std)
    w = weights
    half_w = 0.5 * max(ego.width, 1.0)
    costs = []
    big = 1e6  # [m] an inactive bound
    for k, v in enumerate(agents):
        o = NX * k
        on_ramp = road.on_ramp_side(v.y)
        vy_ref = 0.0
        if k == 0:
            on_ramp_proper = on_ramp and road.acc_start_x is not None and v.x < road.acc_start_x
            vr = road.speed_limit if v_ref is None else v_ref
            if on_ramp_proper and road.ramp_speed_limit is not None and v_ref is None:
                vr = road.ramp_speed_limit
            target_y = road.lane_y[target_lane] if target_lane is not None else _lane_centre(road, ego.y)
            px, py = _ego_path(road, v, target_y, target_lane is not None, merge_len_m) if on_ramp \
                else (np.array([0.0]), np.array([target_y]))
            if on_ramp_proper:  # follow the ramp's direction, not a lateral speed of 0
                i = int(np.clip(np.searchsorted(px, v.x) - 1, 0, max(px.size - 2, 0)))
                slope = (py[i + 1] - py[i]) / (px[i + 1] - px[i]) if px.size > 1 else 0.0
                vy_ref = vr * slope
            w_lane = w.lane
        else:
            vr = max(v.speed, 0.0)
            px, py = np.array([0.0]), np.array([_lane_centre(road, v.y)])
            w_lane = w.human_lane
        terms = [Tracking(n, o + VX, vr, w.speed), Tracking(n, o + VY, vy_ref, w.lateral_speed),
                 Path(n, o + PX, px - x_off, py, w_lane)]
        top = road.y_max - half_w
        terms.append(Hinge(n, o + PY, 1.0, top, top, o + PX, math.inf, w.edge))
        if on_ramp and road.acc_start_x is not None:
            # on the ramp: no lower edge (the path keeps it on the ramp); on the acceleration
            # lane: its edge; past the ramp's end: lane 0's edge
            terms.append(Hinge(n, o + PY, -1.0, -big, road.ramp_y_min + half_w, o + PX,
                               road.acc_start_x - x_off, w.edge))
            terms.append(Hinge(n, o + PY, -1.0, -big, road.y_min + half_w, o + PX, road.ramp_end_x - x_off, w.edge))
        else:
            terms.append(Hinge(n, o + PY, -1.0, road.y_min + half_w, road.y_min + half_w, o + PX, math.inf, w.edge))
        terms += [Proximity(n, o + PX, NX * j + PX, w.proximity, w.prox_Lx, w.prox_Ly) for j in range(K) if j != k]
        costs.append(PlayerCost(n, tuple(terms)))
    R = np.zeros((K, M, M))
    for k in range(K):
        R[k, NU * k, NU * k] = 2.0 * w.accel
        R[k, NU * k + 1, NU * k + 1] = 2.0 * w.lat_accel
    theta = np.array([theta_ego] + [float(thetas.get(h.id, 0.0)) for h in humans])
    game = NonlinearGame(A=A, B=B, W=W, costs=tuple(costs), R=R, theta=theta, x0=x0,
                         m=(NU,) * K, T=horizon, dt=dt, names=tuple(v.id for v in agents))
    return GameSpec(ids=tuple(v.id for v in agents), game=game, x_offset=x_off)


def _ego_path(road: RoadModel, ego: VehicleState, target_y: float, merge: bool,
              merge_len_m: float) -> tuple[np.ndarray, np.ndarray]:
    """The ego's centre line from the ramp side: along the ramp, then (merging) over
    ``merge_len_m`` into the target lane once on the acceleration lane."""
    pts = list(road.ramp_shape)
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
