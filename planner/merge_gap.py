"""Gap choice for a mandatory merge: which gap of the target lane the ego merges into, and when.

Why
---
The game alone merges the ego in front of whichever target-lane car is nearest, expecting it to
yield (in the equilibrium it does). The RSS shield (``planner/shield.py``) assumes no such thing:
a car behind may accelerate during its response time and then brake only at ``b_min``. Where the
two disagree the shield aborts the lane change step after step, the game keeps aiming at the same
gap, and the ego runs out of acceleration lane and stops at its end (measured: dense-background
merges, ``riskgame reproduce safety --grid sample``). A driver instead picks a gap it can reach,
matches its speed and only then steers over. This module does that choice with the shield's own
formulas, so a merge the ego starts is one the shield accepts.

Rule
----
The gaps are the spaces between consecutive cars of the target lane (by ``RoadModel.nearest_lane``)
within ``radius_m``, plus the space behind the last and ahead of the first. Every other car is
predicted at constant speed. The ego's candidate motions are "change speed to ``v_c`` at ``a_max``
(faster) or ``b_comfort`` (slower), then hold it", for ``v_c`` on a grid from 0 to the road's speed
limit, and the same with a switch to the target lane's speed (the median of its cars seen) at a
multiple of ``switch_step_s``: a gap behind a car beside the ego is reached by dropping back and
then matching the lane's speed, which no single speed does. A candidate *fits* gap (F, L) at time t when, with the ego at ``x_e(t)``, ``v_e(t)`` and
the same at ``t + lateral_time_s`` (the lane change itself; the speeds are constant by then or
the check is repeated at both ends):

    bumper gap to F >= s0 + d_lon(v_F -> v_e; rho_other, a_accel_other, b_min_other, b_max_ego)
    bumper gap to L >= s0 + d_lon(v_e -> v_L; rho_ego,   a_accel_ego,   b_min_ego,   b_max_other)

(RSS Def. 1, ``shield.safe_longitudinal_distance``, the shield's ``RssParams``), and the game's
spacing (``SpacingSettings``) with the follower keeping a human's time gap behind the ego and the
ego accepting ``time_headway`` (1 s, a human's) to its new leader: a driver merges at a short
gap and then drops back to its own; the game does the same (``game_builder``'s merge recovery:
the deficit to the game's 1.5 s is held through the lane change and then closed). And the lane
change ends before the acceleration lane does: ``x_e(t + lateral_time_s) <= ramp_end_x - L/2``.
The choice is the (gap, v_c) that fits earliest, ties to the one keeping the most room at the lane
change's tightest instant (up to ``margin_m``), then to the smallest speed change; the gap chosen
at the previous step is kept while it still fits within ``keep_s`` of the best (no dithering
between two gaps). If the chosen motion fits at t = 0 the ego *goes*: the game is played with the
target lane (and the speed ``v_c``). Otherwise it *holds*: the game keeps it in its own lane
(the acceleration lane's centre) and tracks ``v_c``, which brings it to the gap. If no gap fits
before the end, it holds at the speed of the target lane's slowest car nearby (or its own) and
the shield's ramp-end check stops it at the end, where the check keeps running every step.
With a car behind it on the ramp side (within ``radius_m``), every speed the choice gives on the
ramp proper (before the acceleration lane), chosen or held, is at least ``ramp_floor_share`` of
the ramp's limit, in the candidate motions too (the core's own limits, such as a stop before the
lane's end, still apply): there the ego cannot merge and the car behind it
cannot pass, so the drop back to a gap happens on the acceleration lane (crawling on the ramp,
the ego brought ramp followers to a time to collision of 2-2.7 s: safety grid, ramp-follower).
Without one the ego may slow on the ramp itself, which lets a fast lane's cars pass sooner
(measured: the floor for every merge cost the merge scene's fast-aggressive runs up to 3 m/s of
mean speed).

Units SI ([m], [s], [m/s], [m/s2]); x along the road (``models/road.py``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from riskgame.models.road import RoadModel
from riskgame.models.scene import VehicleState, WorldState
from riskgame.models.vehicle import VehicleProfile

from .game_builder import SpacingSettings
from .shield import RssParams, rear_travel, safe_longitudinal_distance

__all__ = ["GapChoice", "MergeGapSettings", "choose_gap", "lane_change_left", "merging", "ramp_goal"]

_UNSEEN = ":unseen"  # id of the assumed car at the radius' edge behind the ego
CLEAR_SHARE = 0.8  # share of the lane change after which the ego is laterally clear of the lane it leaves


@dataclass(frozen=True)
class MergeGapSettings:
    """Settings of the gap choice (module docstring)."""

    enabled: bool = True  # False: the game alone decides when the ego merges
    lateral_time_s: float = 3.0  # [s] duration of the lane change the fit is checked over
    look_ahead_s: float = 12.0  # [s] how far ahead a fit is searched
    step_s: float = 0.1  # [s] time resolution of the search
    speeds: int = 41  # candidate target speeds from 0 to the speed limit
    speed_response_s: float = 1.5  # [s] the game's speed response: it closes a speed difference dv at
    #   about dv / tau (GameWeights' speed and accel weights: tau = 1.05 s for a lone car; 1.5-2 s
    #   measured in the closed loop); the motions assume no faster, so that the fits are reached
    switch_step_s: float = 1.5  # [s] the candidates that match the traffic's speed after holding v_c
    #   switch at multiples of this (besides holding v_c throughout)
    margin_m: float = 5.0  # [m] among the motions that fit first, the one keeping the most room over
    #   the need at the lane change's tightest instant, counted up to this (then the speed closest to
    #   the gap's flow): a fit at the margin is lost to the first disturbance
    keep_s: float = 1.0  # [s] the previous gap is kept while it fits at most this much later than the best
    radius_m: float = 200.0  # [m] target-lane cars farther along x are not considered
    ramp_floor_share: float = 0.5  # share of the ramp's speed limit the ego keeps at least on the
    #   ramp proper while a car follows it on the ramp side within radius_m (before the acceleration
    #   lane the ego cannot merge and that car cannot pass): the drop back to a gap is then done on
    #   the acceleration lane
    time_headway: float = 1.0  # [s] the time gap to its new leader the ego accepts as it merges (a
    #   human's, SpacingSettings.human_time_headway); the game then reopens its own time_headway
    #   (game_builder.merge_recovery) once the lane change is done

    def __post_init__(self):
        for name in ("lateral_time_s", "look_ahead_s", "step_s", "radius_m", "time_headway", "switch_step_s",
                     "speed_response_s", "margin_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"merge gap: {name} must be a positive finite number, got {v!r}")
        if not (isinstance(self.speeds, int) and self.speeds >= 2):
            raise ValueError(f"merge gap: speeds must be an integer >= 2, got {self.speeds!r}")
        if not (math.isfinite(self.ramp_floor_share) and 0.0 <= self.ramp_floor_share <= 1.0):
            raise ValueError(f"merge gap: ramp_floor_share must be in [0, 1], got {self.ramp_floor_share!r}")
        if not (math.isfinite(self.keep_s) and self.keep_s >= 0):
            raise ValueError(f"merge gap: keep_s must be non-negative, got {self.keep_s!r}")


@dataclass(frozen=True)
class GapChoice:
    """What the gap choice decided for one step.

    go: start (or continue) the lane change now; v_ref [m/s]: the speed the game should track;
    gap: (follower id, leader id) of the chosen gap, None for an open end (None, None: no gap
    fits); fit_in_s [s]: when the chosen motion fits (0 when going, inf when none fits)."""

    go: bool
    v_ref: float
    gap: tuple[str | None, str | None]
    fit_in_s: float


def merging(road: RoadModel, ego: VehicleState, target_lane: int | None) -> bool:
    """Is the ego on the ramp side with a target lane to merge into (the case this module decides)?"""
    return target_lane is not None and road.ramp_y is not None and road.on_ramp_side(ego.y)


def lane_change_left(road: RoadModel, target_lane: int, y: float) -> float:
    """Share in [0, 1] of a merge's lane change still to do at lateral position y [m]: 1 on the
    ramp's centre, 0 on the target lane's (0 when the two coincide)."""
    y_to, y_from = road.lane_y[target_lane], road.ramp_y
    return float(np.clip((y_to - y) / (y_to - y_from), 0.0, 1.0)) if y_to != y_from else 0.0


def _ego_motion(ego: VehicleState, v_c: np.ndarray, n: int, dt: float, vehicle: VehicleProfile,
                road: RoadModel, k_switch: np.ndarray | None = None,
                v_after: float = 0.0, tau: float | None = None,
                floor_share: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """x [C, n+1] and speed [C, n+1] of the ego changing its speed to each v_c [C], exact per step
    of dt: its acceleration moves from the current one toward what reaches the goal speed within
    ``a_max`` (faster) or ``b_comfort`` (slower) without overshoot and no faster than a first-order
    response of time constant ``tau`` [s] (dv / tau; None: no such limit), at most ``jerk_comfort`` per second (as the
    game plans), the goal speed before the acceleration lane within [``floor_share``, 1] times the
    ramp's limit. ``k_switch`` [C]:
    from that step on the goal is ``v_after`` (drop back or catch up at v_c, then match the
    traffic's speed); None: v_c throughout."""
    C = v_c.size
    x = np.empty((C, n + 1))
    v = np.empty((C, n + 1))
    x[:, 0] = ego.x
    v[:, 0] = max(float(ego.speed), 0.0) if math.isfinite(ego.speed) else 0.0
    a = np.full(C, float(ego.accel) if math.isfinite(ego.accel) else 0.0)
    cap_ramp = _ramp_cap(road)
    dj = vehicle.jerk_comfort * dt
    for k in range(n):
        goal = v_c if k_switch is None else np.where(k >= k_switch, v_after, v_c)
        if cap_ramp is not None:
            goal = np.where(x[:, k] < road.acc_start_x, np.clip(goal, floor_share * cap_ramp, cap_ramp), goal)
        # the acceleration that reaches the goal speed without overshoot given the jerk bound
        dv = goal - v[:, k]
        want = np.sqrt(2.0 * vehicle.jerk_comfort * np.abs(dv))
        if tau is not None:
            want = np.minimum(want, np.abs(dv) / tau)
        want = np.sign(dv) * want
        want = np.clip(want, -vehicle.b_comfort, vehicle.a_max)
        a = np.clip(want, a - dj, a + dj)
        v[:, k + 1] = np.maximum(v[:, k] + a * dt, 0.0)
        x[:, k + 1] = x[:, k] + 0.5 * (v[:, k] + v[:, k + 1]) * dt
    return x, v


def _ramp_cap(road: RoadModel) -> float | None:
    """The ramp's speed limit [m/s] when the road has a ramp proper before its acceleration lane."""
    return road.ramp_speed_limit if road.ramp_speed_limit is not None and road.acc_start_x is not None else None


def ramp_goal(road: RoadModel, x: float, v_goal: float, floor_share: float) -> float:
    """The speed [m/s] to track at x [m] for a goal of v_goal: before the acceleration lane at
    least floor_share times the ramp's speed limit, elsewhere v_goal (the game keeps the limit)."""
    cap = _ramp_cap(road)
    if cap is None or x >= road.acc_start_x:
        return v_goal
    return max(v_goal, floor_share * cap)


def _followed_on_ramp(state: WorldState, ego: VehicleState, road: RoadModel, radius_m: float) -> bool:
    """Is a vehicle behind the ego on the ramp side (the ramp or its acceleration lane) within
    ``radius_m`` along x?"""
    return any(v.id != ego.id and math.isfinite(v.x) and math.isfinite(v.y) and road.on_ramp_side(v.y)
               and 0.0 < ego.x - v.x <= radius_m for v in state.vehicles)


def _spacing_need(v_f, v_l, sp: SpacingSettings | None, time_headway: float):
    """The game's spacing ``s0 + T_h v_f + max(0, (v_f^2 - v_l^2) / (2 b))`` [m] (0 without one)."""
    if sp is None:
        return 0.0
    v_f, v_l = np.maximum(v_f, 0.0), np.maximum(v_l, 0.0)
    return sp.s0 + time_headway * v_f + np.maximum(0.0, (v_f * v_f - v_l * v_l) / (2.0 * sp.decel))


def choose_gap(state: WorldState, ego_id: str, road: RoadModel, target_lane: int, p: RssParams,
               vehicle: VehicleProfile, settings: MergeGapSettings = MergeGapSettings(),
               previous: tuple[str | None, str | None] | None = None,
               spacing: SpacingSettings | None = None) -> GapChoice:
    """The gap and the speed to merge with (module docstring); ``spacing``: the game's spacing
    constraints, which the gap must meet too (the ego as follower with ``settings.time_headway``, the
    gap's follower with ``human_time_headway``). Pure; a few ms (about 500 candidate motions)."""
    ego = state.by_id()[ego_id]
    v0 = max(float(ego.speed), 0.0) if math.isfinite(ego.speed) else 0.0
    lane = [v for v in state.vehicles if v.id != ego_id and abs(v.x - ego.x) <= settings.radius_m
            and road.nearest_lane(v.y) == target_lane]
    lane.sort(key=lambda v: (v.x, v.id))
    # beyond the radius nothing is known: traffic keeps coming, so the space behind the last car
    # seen ends at a car at the radius' edge driving at the speed limit
    lane.insert(0, VehicleState(id=_UNSEEN, role="human", x=ego.x - settings.radius_m, y=road.lane_y[target_lane],
                                speed=road.speed_limit, heading=0.0, length=ego.length, width=ego.width))
    gaps = [(lane[i - 1], lane[i] if i < len(lane) else None) for i in range(1, len(lane) + 1)]
    dt = settings.step_s
    K = int(round(settings.look_ahead_s / dt)) + 1
    t = np.arange(K) * dt
    # the lane change still to do: all of it from the ramp's centre, less once under way
    y_to, y_from = road.lane_y[target_lane], road.ramp_y
    left = max(lane_change_left(road, target_lane, ego.y), 0.1) if y_to != y_from else 1.0
    k_lat = int(round(settings.lateral_time_s * left / dt))
    v_lim = min(max([road.speed_limit] + [u.speed for u in lane[1:]]), vehicle.v_max)  # match the traffic's speed
    seen = [max(u.speed, 0.0) for u in lane[1:]]
    v_flow = float(min(np.median(seen), v_lim)) if seen else min(road.speed_limit, v_lim)
    v_one = np.unique(np.append(np.linspace(0.0, v_lim, settings.speeds), [min(v0, v_lim), v_flow]))
    # candidates: hold v_c throughout, or hold it until a switch time and then match the flow
    # (a gap behind a car is reached by dropping back, then speeding up to the lane's speed)
    k_sw = [np.iinfo(np.int64).max] + [int(round(s / dt)) for s in
                                        np.arange(settings.switch_step_s, settings.look_ahead_s, settings.switch_step_s)]
    v_two = np.linspace(0.0, v_lim, (settings.speeds + 1) // 2)  # a coarser grid for the first phase
    v_two = v_two[np.abs(v_two - v_flow) > 0.5]
    v_c = np.concatenate([v_one] + [v_two] * (len(k_sw) - 1))
    k_switch = np.concatenate([np.full(v_one.size, k_sw[0])] + [np.full(v_two.size, k) for k in k_sw[1:]])
    floor = settings.ramp_floor_share if _followed_on_ramp(state, ego, road, settings.radius_m) else 0.0
    xs, vs = _ego_motion(ego, v_c, K - 1 + k_lat, dt, vehicle, road, k_switch, v_flow,
                         settings.speed_response_s, floor)  # [C, K + k_lat]
    te = np.arange(K + k_lat) * dt
    x_e = xs[:, :K]
    k_clear = int(round(CLEAR_SHARE * k_lat))
    x_clr, v_clr = xs[:, k_clear:k_clear + K], vs[:, k_clear:k_clear + K]  # [C, K] where it leaves the ramp's lane
    ok_end = np.ones_like(x_e, dtype=bool)  # the lane change starts on the acceleration lane, ends before its end
    if road.acc_start_x is not None:
        ok_end &= x_e >= road.acc_start_x
    if road.ramp_end_x is not None:
        # until it has left the acceleration lane the ego must be able to stop before its end,
        # as the shield checks it (the end is a stopped car there: RSS Def. 1 with v_front = 0)
        stop = rear_travel(v_clr, p.rho_ego, p.a_accel_ego, p.b_min_ego, p.v_cap_ego)
        ok_end &= x_clr + 0.5 * ego.length + p.s0 + stop <= road.ramp_end_x
    # the lane change itself is driven toward one speed (the game tracks one v_ref over its
    # horizon): a candidate's switch to the lane's speed does not fall inside it
    ks = np.arange(K)[None, :]
    steady = (k_switch[:, None] <= ks) | (k_switch[:, None] >= ks + k_lat)
    best = None  # (t_fit, -room kept, |dv|, gap index, candidate)
    fits = []
    for g, (f, l) in enumerate(gaps):
        room = np.full(xs.shape, np.inf)  # [C, K + k_lat] bumper gap less the need at each end, the smaller
        if f is not None:
            gap_r = xs - (f.x + max(f.speed, 0.0) * te) - 0.5 * (ego.length + f.length)
            rss = p.s0 + safe_longitudinal_distance(max(f.speed, 0.0), vs, p.rho_other, p.a_accel_other,
                                                    p.b_min_other, p.b_max_ego, p.v_cap_other)
            hw = spacing.human_time_headway if spacing is not None else 0.0
            room = np.minimum(room, gap_r - np.maximum(rss, _spacing_need(f.speed, vs, spacing, hw)))
        if l is not None:
            gap_f = (l.x + max(l.speed, 0.0) * te) - xs - 0.5 * (ego.length + l.length)
            rss = p.s0 + safe_longitudinal_distance(vs, max(l.speed, 0.0), p.rho_ego, p.a_accel_ego,
                                                    p.b_min_ego, p.b_max_other, p.v_cap_ego)
            hw = min(settings.time_headway, spacing.time_headway) if spacing is not None else 0.0
            room = np.minimum(room, gap_f - np.maximum(rss, _spacing_need(vs, l.speed, spacing, hw)))
        safe = room >= 0.0  # RSS-safe against the gap's ends at each instant
        # a lane change starting at step k fits when every instant of it is safe
        unsafe = np.concatenate([np.zeros((xs.shape[0], 1)), np.cumsum(~safe, axis=1)], axis=1)
        ok = ok_end & steady & (unsafe[:, k_lat + 1:k_lat + 1 + K] - unsafe[:, :K] == 0)
        if not ok.any():
            continue
        fit = ok.any(axis=1)
        first = np.where(fit, ok.argmax(axis=1), 0)  # [C] first fitting time index
        # the room the lane change keeps at its tightest instant, counted up to margin_m
        window = first[:, None] + np.arange(k_lat + 1)
        spare = np.minimum(np.take_along_axis(room, window, axis=1).min(axis=1), settings.margin_m)
        flow = np.mean([max(u.speed, 0.0) for u in (f, l) if u is not None and u.id != _UNSEEN] or [v_lim])
        key = [(t[first[c]], -spare[c], abs(v_c[c] - flow), c) for c in np.flatnonzero(fit)]
        t_fit, neg_spare, dv, c = min(key)
        fits.append((t_fit, neg_spare, dv, g, c))
        if best is None or (t_fit, neg_spare, dv) < best[:3]:
            best = (t_fit, neg_spare, dv, g, c)
    if best is None:
        slow = [max(u.speed, 0.0) for u in lane if abs(u.x - ego.x) <= 50.0]
        v_hold = ramp_goal(road, ego.x, float(min([v0] + slow)), floor)
        return GapChoice(go=False, v_ref=v_hold, gap=(None, None), fit_in_s=math.inf)
    if previous is not None:
        ids = [(_id(f), _id(l)) for f, l in gaps]
        for fit in fits:
            if ids[fit[3]] == tuple(previous) and fit[0] <= best[0] + settings.keep_s:
                best = fit
                break
    t_fit, _, _, g, c = best
    f, l = gaps[g]
    v_ref = ramp_goal(road, ego.x, float(v_c[c]), floor)
    return GapChoice(go=bool(t_fit == 0.0), v_ref=v_ref, gap=(_id(f), _id(l)), fit_in_s=float(t_fit))


def _id(v: VehicleState | None) -> str | None:
    return None if v is None or v.id == _UNSEEN else v.id
