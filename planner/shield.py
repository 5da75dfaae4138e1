"""The RSS safety shield: every plan is checked against every nearby vehicle before it leaves the
planner, and a plan that would put the ego in a dangerous situation is replaced by the RSS
proper response.

Responsibility-Sensitive Safety (Shalev-Shwartz, Shammah, Shashua 2017, *On a Formal Model of
Safe and Scalable Self-driving Cars*, arXiv:1708.06374; "the paper" below), written as small
formulas of named parameters in the style of intel/ad-rss-lib's ``RssFormulas.cpp``. The road is
straight along +x (``models/road.py``): longitudinal is x, lateral is y (+y is left, lane 0 the
rightmost), except on the on-ramp, which bends toward the road: two cars both on the ramp side
are apart laterally across the ramp laid straight (``RoadModel.across_ramp``; in y a follower 25 m
behind on the ramp's 0.19 slope is 4.7 m lower, as if a lane and a half away), and lateral speeds
are taken relative to the lane's direction. Units SI: [m], [s], [m/s], [m/s2]. All formulas
broadcast over numpy arrays.

Formulas
--------
Safe longitudinal distance, same direction (the paper, Def. 1; ad-rss-lib
``calculateSafeLongitudinalDistanceSameDirection``): the rear car at ``v_r`` accelerates at most
``a_accel`` during its response time ``rho`` (its speed capped at ``v_cap``), then brakes at least
``b_min``; the front car at ``v_f`` brakes at most ``b_max``::

    v_rho = min(v_r + a_accel rho, max(v_r, v_cap))
    d_lon = [ s_rho(v_r) + v_rho^2 / (2 b_min) - v_f^2 / (2 b_max) ]_+        (+ s0, a standstill gap)

with ``s_rho = v_r rho + a_accel rho^2 / 2`` without the cap.

Safe lateral distance (the paper, Def. 6; ad-rss-lib ``calculateSafeLateralDistance``): each car
moves toward the other at its lateral velocity ``u`` (positive: toward the other), accelerates
toward it at ``a_lat`` during its response time, then brakes its lateral velocity to 0 at
``b_lat``; the two offsets add up, plus the fluctuation margin ``mu``::

    u_rho  = u + a_lat rho
    off(u) = u rho + a_lat rho^2 / 2 + (u_rho^2 / (2 b_lat) if u_rho > 0 else 0)
    d_lat  = mu + [ off_1(u_1) + off_2(u_2) ]_+

(the braking term counts only while the car still moves toward the other after its response
time, as in ad-rss-lib's ``calculateLateralDistanceOffsetAfterStatedBrakingPattern``).

Dangerous situation (the paper, Def. 7): a pair is dangerous when it is both longitudinally and
laterally unsafe, ``gap < d_lon and clearance < d_lat`` (``gap`` bumper to bumper, ``clearance``
side to side: ``models/spacing.py``).

Proper response (the paper, Def. 4 and 8): the rear car brakes at least at ``b_min`` until the
longitudinal distance is safe again; a car whose lateral motion made the situation dangerous
brakes its lateral motion (here: the lane change is aborted, the ego steers back to the centre of
the lane it is leaving). The front car has no longitudinal duty.

The check and the response
--------------------------
The ego's path is the current state (step 0) plus the planned points within ``check_horizon_s``;
every other vehicle within ``radius_m`` is predicted to keep its heading and speed (a lane change
ending at the next lane centre, ``_lane_change_ends``; a car on the ramp proper along the ramp's
centre line, ``_along_ramp``), or to keep
braking at its observed deceleration until it stops (a braking leader is extrapolated, an
accelerating one is not). A car behind the ego in its lane that is not changing lanes stays the
rear car at every step: it cannot get ahead of the ego, even where a constant-speed prediction of a
faster follower passes through it (it must brake; the ego does not answer it). At every step and for every vehicle the RSS margins are computed with
the ego's *planned* speed and lateral velocity (the worst case of the others is in the formulas).
A dangerous pair that the ego must answer - a vehicle ahead of it, or one it moves laterally
into - makes the shield intervene:

1. ``lane_change_abort``: the danger comes from the ego's lateral motion (the pair is laterally
   safe on the abort path, not on the plan; or, against a vehicle alongside (bumper gap below
   ``s0``) that itself moves across toward the ego, as in a two-sided merge, the abort path has
   more lateral room than the plan and loses none to another car alongside: both must brake their
   lateral motion, with ``a_lat_max`` instead of the ``a_lat_comfort`` below where the comfort
   abort would still touch it as predicted) and the vehicle is behind the ego or alongside it
   (bumper gap below ``s0``; behind a vehicle clearly ahead braking answers it): the lateral plan
   is replaced by a critically damped return to the centre of the lane the ego is leaving (on the
   on-ramp: its centre line), lateral acceleration within ``a_lat_comfort``, lateral jerk within
   ``RELEASE_MARGIN * jerk_max``. The lateral speeds are taken relative to the lane's direction.
2. ``longitudinal``: the ego follows the plan's longitudinal acceleration (never more than
   ``a_max``) until a vehicle ahead is dangerous, then brakes at ``b`` (or harder if the plan
   does) until it is safe again, then holds its speed (no re-acceleration within this plan).
   ``b`` is the smallest of ``brake_levels`` decelerations from ``b_min`` up to the car's
   ``b_emergency`` with which the ego stops without contact even if the vehicle ahead brakes at
   ``max(b_max, its observed deceleration)`` from now (:func:`min_gap_under_braking`); if none is
   enough, ``b_emergency`` and the report says ``unresolved``. The acceleration changes at most by
   ``jerk_max`` per second; speed stays in [0, v_max].

Along the path (:func:`_along_path_limited`, last): the response's speed along the path,
``sqrt(v_x^2 + v_y^2)`` (what the car's log shows), not only its v_x, stays within the profile: its
change per step in [-b_emergency, a_max] dt, within ``jerk_max`` dt^2 of the previous step's (from
the ego's measured acceleration) and the brake release before standstill; where it does not, the
velocity is scaled to the nearest speed that does (its direction kept) and the path integrated
again. (The heading bound lets v_y fall with v_x, so a braking response at heading 0.35 rad
changed its speed along the path at 10.1 m/s3 with v_x's at 8.)

Both may apply at once (the report names the first rule). The shield never brakes less than the
plan did, never asks for more than the vehicle profile has, and keeps every point finite.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, fields

import numpy as np
from riskgame.models.road import RoadModel
from riskgame.models.scene import Plan, ShieldReport, TrajectoryPoint, WorldState
from riskgame.models.vehicle import RELEASE_MARGIN, VehicleProfile, release_decel, release_extra_distance

__all__ = [
    "RssParams",
    "ShieldCheck",
    "ShieldConfig",
    "accelerated_motion",
    "check_plan",
    "dangerous",
    "lateral_offset_stated_braking",
    "min_gap_under_braking",
    "rear_travel",
    "required_braking",
    "rss_params",
    "safe_lateral_distance",
    "safe_longitudinal_distance",
    "shield_plan",
    "stopping_distance",
]

RULE_LONGITUDINAL = "longitudinal"
RULE_LANE_CHANGE_ABORT = "lane_change_abort"
RULES = (RULE_LONGITUDINAL, RULE_LANE_CHANGE_ABORT)
ABORT_NEAR_SHARE = 0.25  # a lane centre this share of a lane width from the ego is the lane it is in
LANE_KEEP_VY = 0.3  # [m/s] a car moving across its lane slower than this is keeping its lane
RAMP_END_ID = ":ramp-end"  # ``against`` when the shield braked for the end of the acceleration lane


# ------------------------------------------------------------------------------- settings
@dataclass(frozen=True)
class ShieldConfig:
    """Settings of the RSS safety shield (unit and source per field).

    The braking and acceleration values are not set here: they come from the vehicle profiles
    (``models/vehicle.py``), the ego's from the planner, the others' from ``others``
    (:func:`rss_params` says which value plays which RSS role). Sources: the paper
    (Shalev-Shwartz et al. 2017) and intel/ad-rss-lib's ``doc/ad_rss/Appendix-ParameterDiscussion.md``
    (rho_ego 1 s, rho_other 2 s, a_accel 3.5, b_min 4, b_max 8 m/s2, lateral 0.2 / 0.8 m/s2,
    mu 0.1 m, values that "lead to a very defensive driving style" in dense traffic, as it says).
    """

    enabled: bool = True  # off: plans leave the planner unchecked (report None)
    # [s] the ego's response time. The planner replans every 0.1 s and SUMO executes the plan
    # without actuator lag; 0.5 s covers five replans (a late or failed solve falls back at once),
    # half ad-rss-lib's 1 s, inside the paper's "AV responds faster than a human".
    rho_ego_s: float = 0.5
    # [s] the others' response time: an attentive human's brake reaction to an expected event
    # is about 0.7-1 s (Green 2000, "How long does it take to stop?"); ad-rss-lib takes 2 s.
    # Used when a human is behind the ego (the gap a lane change lands in) and for its drift.
    rho_other_s: float = 1.0
    lat_accel_max: float = 0.2  # [m/s2] lateral acceleration toward the other during rho (ad-rss-lib)
    lat_brake_min: float = 0.8  # [m/s2] the others' lateral braking after rho (ad-rss-lib); the ego's is its profile's a_lat_comfort
    lat_margin_m: float = 0.1  # [m] mu, the lateral fluctuation margin (ad-rss-lib, 10 cm)
    lon_min_gap_m: float = 1.0  # [m] s0, bumper gap kept at standstill (ad-rss-lib's min_longitudinal_safety_distance)
    check_horizon_s: float = 3.0  # [s] planned time checked (the plan's horizon if shorter)
    radius_m: float = 300.0  # [m] vehicles farther along x are not checked (d_lon at 50 m/s is ~300 m)
    brake_levels: int = 10  # decelerations tried from b_min to b_emergency (the escalation ladder)
    abort_omega: float = 1.2  # [rad/s] natural frequency of the critically damped return to the lane centre
    ramp_end_as_obstacle: bool = True  # the end of the acceleration lane is checked as a stopped car in it
    others: VehicleProfile = VehicleProfile()  # assumed profile of every other vehicle (a passenger car)

    def __post_init__(self):
        for name in ("rho_ego_s", "rho_other_s", "lat_brake_min", "check_horizon_s", "radius_m", "abort_omega"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"shield: {name} must be a positive finite number, got {v!r}")
        for name in ("lat_accel_max", "lat_margin_m", "lon_min_gap_m"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"shield: {name} must be a non-negative finite number, got {v!r}")
        if not (isinstance(self.brake_levels, int) and self.brake_levels >= 1):
            raise ValueError(f"shield: brake_levels must be an integer >= 1, got {self.brake_levels!r}")


_DEFAULT_CONFIG = ShieldConfig()
_PASSENGER_CAR = VehicleProfile()


@dataclass(frozen=True)
class RssParams:
    """The RSS numbers the shield uses, resolved from a :class:`ShieldConfig` and the profiles.

    ego as the rear car: accelerates at most ``a_accel_ego`` during ``rho_ego``, then brakes at
    least ``b_min_ego``; others as the front car brake at most ``b_max_other`` (or their observed
    deceleration if harder). Others as the rear car (behind the ego): ``rho_other``,
    ``a_accel_other``, ``b_min_other``; the ego as the front car brakes at most ``b_max_ego``.
    """

    rho_ego: float  # [s]
    rho_other: float  # [s]
    a_accel_ego: float  # [m/s2]
    a_accel_other: float  # [m/s2]
    b_min_ego: float  # [m/s2]
    b_max_ego: float  # [m/s2]
    b_min_other: float  # [m/s2]
    b_max_other: float  # [m/s2]
    b_emergency_ego: float  # [m/s2] the most the response ever brakes
    b_emergency_other: float  # [m/s2] cap of an extrapolated observed deceleration
    v_cap_ego: float  # [m/s]
    v_cap_other: float  # [m/s]
    lat_accel: float  # [m/s2]
    lat_brake: float  # [m/s2] the others'
    lat_brake_ego: float  # [m/s2] the ego's: what its own lateral response (the abort) applies
    mu: float  # [m]
    s0: float  # [m]


@functools.lru_cache(maxsize=64)
def rss_params(config: ShieldConfig, ego: VehicleProfile) -> RssParams:
    """Which profile value plays which RSS role.

    * ``b_min`` (the rear car's guaranteed braking) = the profile's ``b_max``, the braking a driver
      applies when it must (SUMO's ``decel``); ``b_max`` (the front car's worst braking) = the same
      value. Equal values are RSS's limit case ``b_min = b_max``: the distance is the rear car's
      response-time travel plus the braking-distance difference (24 m at 30 m/s behind 30 m/s,
      0.8 s; with ad-rss-lib's values it is 116 m, which no dense highway leaves). The reserve up to
      ``b_emergency`` (9 m/s2) is what the response escalates to when a leader brakes harder than
      ``b_max`` (an observed harder deceleration is taken as that leader's ``b_max``).
    * ``a_accel`` = the profile's ``a_max``, capped at ``v_max`` (ad-rss-lib's "restricting
      velocity" option).
    * lateral braking: the others' ``lat_brake_min`` (ad-rss-lib's 0.8 m/s2: nothing is known
      about them); the ego's own is its profile's ``a_lat_comfort``, the lateral deceleration its
      own lateral response (the aborted lane change) applies.
    """
    o = config.others
    return RssParams(
        rho_ego=config.rho_ego_s, rho_other=config.rho_other_s,
        a_accel_ego=ego.a_max, a_accel_other=o.a_max,
        b_min_ego=ego.b_max, b_max_ego=ego.b_max, b_min_other=o.b_max, b_max_other=o.b_max,
        b_emergency_ego=ego.b_emergency, b_emergency_other=o.b_emergency,
        v_cap_ego=ego.v_max, v_cap_other=o.v_max,
        lat_accel=config.lat_accel_max, lat_brake=config.lat_brake_min, lat_brake_ego=ego.a_lat_comfort,
        mu=config.lat_margin_m,
        s0=config.lon_min_gap_m)


# ------------------------------------------------------------------------------- formulas
def accelerated_motion(v, a, t, v_cap=np.inf):
    """Speed [m/s] and distance [m] after accelerating at ``a >= 0`` [m/s2] for ``t`` [s] from
    speed ``v`` [m/s], the speed capped at ``max(v, v_cap)`` (a car already faster keeps its speed)."""
    v = np.asarray(v, dtype=float)
    a = np.asarray(a, dtype=float)
    t_acc = np.where(a > 0, np.minimum(t, (np.maximum(v, v_cap) - v) / np.maximum(a, 1e-12)), 0.0)
    v_end = v + a * t_acc
    return v_end, v * t_acc + 0.5 * a * t_acc * t_acc + v_end * (t - t_acc)


def stopping_distance(v, b):
    """Distance [m] to stop from speed ``v`` [m/s] (clipped at 0) braking at ``b`` [m/s2] > 0."""
    v = np.maximum(np.asarray(v, dtype=float), 0.0)
    return v * v / (2.0 * np.asarray(b, dtype=float))


def rear_travel(v_rear, rho, a_accel, b_min, v_cap=np.inf):
    """The rear car's part of the safe longitudinal distance [m]: its travel during the response
    time ``rho`` [s] accelerating at ``a_accel`` [m/s2] (speed capped at ``v_cap``), plus its
    stopping distance at ``b_min`` [m/s2] from the speed reached."""
    v_rho, s_rho = accelerated_motion(np.maximum(v_rear, 0.0), a_accel, rho, v_cap)
    return s_rho + stopping_distance(v_rho, b_min)


def safe_longitudinal_distance(v_rear, v_front, rho, a_accel, b_min, b_max, v_cap=np.inf):
    """RSS safe longitudinal distance [m], same direction (the paper, Def. 1):
    ``[v_r rho + a rho^2/2 + v_rho^2/(2 b_min) - v_f^2/(2 b_max)]_+``, speeds [m/s] clipped at 0,
    ``rho`` [s], accelerations [m/s2], the rear car's speed during rho capped at ``v_cap``."""
    return np.maximum(0.0, rear_travel(v_rear, rho, a_accel, b_min, v_cap) - stopping_distance(v_front, b_max))


def lateral_offset_stated_braking(u, rho, a_lat, b_lat):
    """Lateral distance [m] a car covers toward the other under RSS's stated braking pattern:
    moving at ``u`` [m/s] toward it (negative: away), accelerating toward it at ``a_lat`` for
    ``rho`` [s], then braking its lateral speed to 0 at ``b_lat`` (counted only while it still
    moves toward the other)."""
    u = np.asarray(u, dtype=float)
    u_rho = u + a_lat * rho
    return u * rho + 0.5 * a_lat * rho * rho + np.where(u_rho > 0, u_rho * u_rho / (2.0 * b_lat), 0.0)


def safe_lateral_distance(u_1, u_2, rho_1, rho_2, a_lat, b_lat, mu, a_lat_2=None, b_lat_2=None):
    """RSS safe lateral distance [m] (the paper, Def. 6): ``mu + [off_1 + off_2]_+`` with each
    car's :func:`lateral_offset_stated_braking` (``u_i`` [m/s] its lateral speed toward the other,
    ``rho_i`` [s]); ``a_lat_2``, ``b_lat_2`` (default ``a_lat``, ``b_lat``) are the second car's
    (``a_lat_2 = 0``: a static obstacle)."""
    a2 = a_lat if a_lat_2 is None else a_lat_2
    b2 = b_lat if b_lat_2 is None else b_lat_2
    off = lateral_offset_stated_braking(u_1, rho_1, a_lat, b_lat) + lateral_offset_stated_braking(u_2, rho_2, a2, b2)
    return mu + np.maximum(0.0, off)


def dangerous(gap, d_lon, clearance, d_lat):
    """RSS dangerous situation (the paper, Def. 7): longitudinally and laterally unsafe at once."""
    return (np.asarray(gap) < d_lon) & (np.asarray(clearance) < d_lat)


def _braking_position(v, b, t):
    """Distance [m] after t [s] braking at b [m/s2] > 0 from v [m/s] >= 0 (standing after v/b)."""
    te = np.minimum(t, v / b)
    return v * te - 0.5 * b * te * te


def min_gap_under_braking(gap, v_rear, v_front, b_rear, b_front, tau, a_rear=0.0):
    """Smallest bumper gap [m] over all future time when the front car brakes at ``b_front``
    [m/s2] from now to a stop and the rear car keeps ``a_rear`` [m/s2] for ``tau`` [s] (its
    response, e.g. the brake ramp), then brakes at ``b_rear`` to a stop. Speeds [m/s] >= 0.

    The relative speed is piecewise linear, so the gap is smallest at t = 0, where the relative
    speed changes sign within a piece, or once both stand: those instants are evaluated exactly.
    """
    gap, v_r, v_f = (np.asarray(x, dtype=float) for x in (gap, v_rear, v_front))
    b_r, b_f, tau, a_r = (np.asarray(x, dtype=float) for x in (b_rear, b_front, tau, a_rear))
    v_r = np.maximum(v_r, 0.0)
    v_f = np.maximum(v_f, 0.0)
    a_1 = np.maximum(a_r, 0.0)  # a braking ramp is not credited: at worst the rear car keeps its speed
    v1, s1 = accelerated_motion(v_r, a_1, tau)
    cands = [np.zeros_like(gap), tau, v_f / b_f, tau + v1 / b_r,
             (v_f - v_r) / (a_1 + b_f)]  # equal speeds while the rear car still responds
    with np.errstate(divide="ignore", invalid="ignore"):
        cands.append(np.where(b_r != b_f, (v1 + b_r * tau - v_f) / (b_r - b_f), 0.0))  # ... while both brake
    t = np.stack(np.broadcast_arrays(*cands))
    t = np.where(np.isfinite(t), np.maximum(t, 0.0), 0.0)
    _, s_resp = accelerated_motion(v_r, a_1, np.minimum(t, tau))
    s_rear = np.where(t <= tau, s_resp, s1 + _braking_position(v1, b_r, np.maximum(t - tau, 0.0)))
    s_front = _braking_position(v_f, b_f, t)
    return np.min(gap + s_front - s_rear, axis=0)


def required_braking(gap, v_rear, v_front, b_front, a_now, jerk_max, b_min, b_cap, s0, levels=10):
    """The RSS proper response's deceleration [m/s2]: the smallest of ``levels`` values from
    ``b_min`` to ``b_cap`` with which the rear car keeps at least ``s0`` [m] of gap to every front
    car (arrays over cars) braking at ``b_front`` from now, its own brake ramping from ``a_now``
    at ``jerk_max`` [m/s3] (modelled as ``a_now`` held for half the ramp). Returns ``(b, ok)``;
    ``ok`` False when even ``b_cap`` is not enough (then ``b = b_cap``). The rear car's stop
    releases its brake within the jerk bound (``models.vehicle.release_extra_distance``)."""
    bs = np.linspace(b_min, b_cap, levels) if levels > 1 and b_cap > b_min else np.array([max(b_min, b_cap)])
    tau = np.maximum(a_now + bs, 0.0) / (2.0 * jerk_max)
    g = min_gap_under_braking(np.asarray(gap)[None, :], v_rear, np.asarray(v_front)[None, :], bs[:, None],
                              np.asarray(b_front)[None, :], tau[:, None], a_now)
    g = g - release_extra_distance(bs, jerk_max)[:, None]  # the brake is released before the car stands
    ok = np.all(g >= s0, axis=1)
    if not ok.any():
        return float(bs[-1]), False
    return float(bs[int(np.argmax(ok))]), True


# ---------------------------------------------------------------------------- the scene
@dataclass(frozen=True)
class _Others:
    """The checked vehicles, predicted at the ego path's times: arrays [K, N] (K times, N cars)."""

    ids: tuple
    x: np.ndarray
    y: np.ndarray
    vx: np.ndarray
    vy: np.ndarray
    vy_lane: np.ndarray  # [K, N] lateral speed relative to the own lane's direction (the RSS lateral speed)
    length: np.ndarray  # [N]
    width: np.ndarray  # [N]
    b_front: np.ndarray  # [N] braking assumed when ahead of the ego: max(b_max, observed)
    a_lat: np.ndarray  # [N] lateral drift acceleration (0 for a static obstacle)
    on_ramp: np.ndarray  # [K, N] on the ramp side: the ramp or its acceleration lane
    y_ramp: np.ndarray  # [K, N] y across the ramp laid straight (``RoadModel.across_ramp``)
    behind: np.ndarray  # [N] in the ego's lane behind it now, not changing lanes: it cannot get ahead
    #   of the ego (a constant-speed prediction of a faster follower passes through it), so it is
    #   the rear car at every step, never one the ego must answer


def _others(state: WorldState, ego, t: np.ndarray, p: RssParams, config: ShieldConfig,
            road: RoadModel | None) -> _Others:
    rows = []
    for v in state.vehicles:
        if v.id == ego.id:
            continue
        vals = (v.x, v.y, v.speed, v.heading, v.accel, v.length, v.width)
        if not all(math.isfinite(q) for q in vals) or abs(v.x - ego.x) > config.radius_m:
            continue  # a vehicle that cannot be placed cannot be checked (the codec drops NaN)
        rows.append((v.id,) + vals + (p.lat_accel,))
    if config.ramp_end_as_obstacle and road is not None and road.ramp_y is not None and road.ramp_end_x is not None:
        if abs(road.ramp_end_x - ego.x) <= config.radius_m:
            # the acceleration lane ends: a stopped "car" filling the lane just past its end
            rows.append((RAMP_END_ID, road.ramp_end_x + 0.5, road.ramp_y, 0.0, 0.0, 0.0, 1.0, road.lane_width, 0.0))
    n = len(rows)
    if n == 0:
        z = np.zeros((t.size, 0))
        return _Others((), z, z, z, z, z, np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0), z.astype(bool), z,
                       np.zeros(0, dtype=bool))
    cols = list(zip(*rows))
    ids = tuple(cols[0])
    x0, y0, sp, hd, ac, ln, wd, alat = (np.array(c, dtype=float) for c in cols[1:])
    sp = np.maximum(sp, 0.0)
    b_obs = np.clip(-ac, 0.0, p.b_emergency_other)  # a braking car keeps braking; acceleration is not extrapolated
    with np.errstate(divide="ignore", invalid="ignore"):
        t_stop = np.where(b_obs > 0, sp / np.where(b_obs > 0, b_obs, 1.0), np.inf)
    tt = np.minimum(t[:, None], t_stop[None, :])
    s = sp * tt - 0.5 * b_obs * tt * tt
    v = sp - b_obs * tt
    c, sn = np.cos(hd), np.sin(hd)
    x, y, vx, vy = x0 + s * c, y0 + s * sn, v * c, v * sn
    y, vy = _lane_change_ends(road, y0, sn, y, vy)
    x, y, vx, vy = _along_ramp(road, x0, y0, s, v, x, y, vx, vy)
    on, yr = _ramp_frame(road, x, y)
    vyl = _lane_vy(road, x, y, vx, vy)
    e_on, e_yr = _ramp_frame(road, ego.x, ego.y)
    dy0 = np.where(on[0] & e_on, yr[0] - e_yr, y[0] - ego.y)
    behind = (x0 < ego.x) & (np.abs(dy0) < 0.5 * (ego.width + wd)) & (np.abs(vyl[0]) < LANE_KEEP_VY)
    return _Others(ids, x, y, vx, vy, vyl, ln, wd, np.maximum(p.b_max_other, b_obs), alat, on, yr, behind)


def _lane_change_ends(road: RoadModel | None, y0: np.ndarray, sn: np.ndarray, y: np.ndarray, vy: np.ndarray):
    """A car on the road's lanes moving across them is predicted to end its lane change at the
    next lane centre in its direction of motion (then keep that lane), not to drift on across the
    road: y, vy [K, N] clipped there. (Extrapolated at its heading, a car changing into the lane
    beside the ego was predicted to be past that lane's centre and clear of the ego within a
    second, while it stopped at the centre: a human rear-ended a slow ego that changed into the
    same lane just ahead of it, lane-changes grid, highway seed 10.) Cars on the on-ramp's curve
    (below the lanes) are left as they are."""
    if road is None or not road.lane_y:
        return y, vy
    centres = np.sort(np.asarray(road.lane_y, dtype=float))
    tol = 0.01  # [m] a car this close to a centre is on it: its next centre is the following one
    above = np.searchsorted(centres, y0 + tol, side="right")  # the first centre above y0 + tol
    below = np.searchsorted(centres, y0 - tol, side="left") - 1  # the last centre below y0 - tol
    idx = np.where(sn > 0, above, below)
    has = (road.y_min <= y0) & (y0 <= road.y_max) & (sn != 0.0) & (idx >= 0) & (idx < centres.size)
    target = np.where(has, centres[np.clip(idx, 0, centres.size - 1)], np.nan)
    if not has.any():
        return y, vy
    up = (sn > 0)[None, :]
    tg = np.where(has, target, 0.0)[None, :]
    past = has[None, :] & np.where(up, y >= tg, y <= tg)
    return np.where(past, tg, y), np.where(past, 0.0, vy)


def _along_ramp(road: RoadModel | None, x0, y0, s, v, x, y, vx, vy):
    """Cars on the on-ramp before its acceleration lane (x0, y0 [N]) are predicted along the
    ramp's centre line, their offset from it kept, onto the acceleration lane: distance s [K, N]
    and speed v [K, N] along it; the others keep x, y, vx, vy [K, N]. (Extrapolated at its heading,
    a car on the ramp's slope left the ramp at its corner in the prediction, crossing the ego's
    lane and leaving it again.)"""
    if road is None or road.ramp_y is None or len(road.ramp_shape) < 2:
        return x, y, vx, vy
    xs, ys = (np.array(c) for c in zip(*road.ramp_shape))
    on = (y0 < road.y_min) & (x0 < xs[-1])
    if not on.any():
        return x, y, vx, vy
    xs, ys = np.r_[xs, xs[-1] + 1e5], np.r_[ys, road.ramp_y]  # on along the acceleration lane
    arc = np.r_[0.0, np.cumsum(np.hypot(np.diff(xs), np.diff(ys)))]
    off = y0 - np.interp(x0, xs, ys)
    sa = np.interp(x0, xs, arc)[None, :] + s
    xa = np.interp(sa, arc, xs)
    seg = np.clip(np.searchsorted(arc, sa, side="right") - 1, 0, xs.size - 2)
    h = np.arctan2(ys[seg + 1] - ys[seg], xs[seg + 1] - xs[seg])
    keep = ~on[None, :]
    return (np.where(keep, x, xa), np.where(keep, y, np.interp(xa, xs, ys) + off[None, :]),
            np.where(keep, vx, v * np.cos(h)), np.where(keep, vy, v * np.sin(h)))


def _lane_vy(road: RoadModel | None, x, y, vx, vy):
    """Lateral speed [m/s] relative to the direction of the lane at (x, y): on the curved on-ramp
    (before the acceleration lane) a car that follows the ramp has none; elsewhere the lanes run
    along +x and it is vy."""
    if road is None or road.ramp_y is None or len(road.ramp_shape) < 2:
        return vy
    xs, ys = np.array(road.ramp_shape).T
    on_curve = (np.asarray(y) < road.y_min) & (np.asarray(x) < xs[-1])
    if not np.any(on_curve):
        return vy
    seg = np.clip(np.searchsorted(xs, x, side="right") - 1, 0, xs.size - 2)
    slope = (ys[seg + 1] - ys[seg]) / (xs[seg + 1] - xs[seg])
    return np.where(on_curve, vy - vx * slope, vy)


@dataclass(frozen=True)
class ShieldCheck:
    """RSS margins of one ego path against the checked vehicles: arrays [K, N] over the path's K
    times (step 0 the current state) and N vehicles (``ids``). A margin is the distance [m] by
    which the pair is safer than RSS's safe distance (negative: unsafe)."""

    t: np.ndarray  # [K] [s] from the state's time
    ids: tuple
    lon_margin: np.ndarray  # [K, N] gap - d_lon - s0
    lat_margin: np.ndarray  # [K, N] clearance - d_lat
    ahead: np.ndarray  # [K, N] the vehicle's centre is ahead of the ego's (the ego is the rear car)
    gap: np.ndarray  # [K, N] bumper-to-bumper gap [m] (negative: side by side)

    @property
    def dangerous(self) -> np.ndarray:
        return (self.lon_margin < 0) & (self.lat_margin < 0)

    @property
    def margin(self) -> np.ndarray:
        """[K, N] RSS margin [m] of the pair: its longitudinal margin while it is laterally unsafe
        (the distance the ego lacks, or has to spare, behind or ahead), else the larger of the two
        (>= 0: a pair is safe when either direction is)."""
        return np.where(self.lat_margin < 0, self.lon_margin, np.maximum(self.lon_margin, self.lat_margin))


def _ramp_frame(road: RoadModel | None, x, y) -> tuple[np.ndarray, np.ndarray]:
    """(on the ramp side: the ramp or its acceleration lane, y across the ramp laid straight:
    ``RoadModel.across_ramp``) at (x, y); without a ramp: (False, y)."""
    y = np.asarray(y, dtype=float)
    if road is None or road.ramp_y is None:
        return np.zeros(y.shape, dtype=bool), y
    return y < road.y_min, road.across_ramp(x, y)


def _lat_margin(path: "_Path", ego_w, o: _Others, p: RssParams):
    """[K, N] lateral RSS margins of the ego's ``path`` (K points; its lane-relative lateral
    speed). Two cars both on the ramp side (the ramp or its acceleration lane) are apart across
    the ramp laid straight (``RoadModel.across_ramp``): in y a car behind on the ramp's slope sits
    lower by the slope times the gap, and a follower 20 m behind would look a lane away."""
    both = path.on_ramp[:, None] & o.on_ramp
    dy = np.where(both, o.y_ramp - path.y_ramp[:, None], o.y - path.y[:, None])
    vye = path.vy_lane
    toward = np.sign(dy)
    clearance = np.abs(dy) - 0.5 * (ego_w + o.width)
    d_lat = safe_lateral_distance(vye[:, None] * toward, -o.vy_lane * toward, p.rho_ego, p.rho_other,
                                  p.lat_accel, p.lat_brake_ego, p.mu, a_lat_2=o.a_lat, b_lat_2=p.lat_brake)
    return clearance - d_lat


def _converging(path: "_Path", o: _Others) -> np.ndarray:
    """[N] the vehicle moves across its lane toward the ego now (faster than ``LANE_KEEP_VY``)."""
    both = path.on_ramp[0] & o.on_ramp[0]
    dy = np.where(both, o.y_ramp[0] - path.y_ramp[0], o.y[0] - path.y[0])
    return np.sign(dy) * o.vy_lane[0] < -LANE_KEEP_VY


def _loses_room(chk: "ShieldCheck", lat_new: np.ndarray, s0: float, than: np.ndarray | None = None) -> bool:
    """Is a lateral path, margins ``lat_new`` [K, N], laterally unsafe against a vehicle alongside
    (bumper gap below ``s0``) at a step where the compared path (``than``, default the plan's) is
    safer against it? The end of the acceleration lane is not such a vehicle: the ego brakes for
    it (the longitudinal response)."""
    ref = chk.lat_margin if than is None else than
    car = np.array([i != RAMP_END_ID for i in chk.ids], dtype=bool)[None, :]
    return bool(np.any(car & (chk.gap < s0) & (lat_new < 0) & (lat_new < ref)))


def _touches(path: "_Path", o: _Others, j: int, ego, mu: float) -> bool:
    """Do the ego's box on ``path`` and vehicle j's as predicted come within ``mu`` [m] side to
    side at a step where they overlap along x (headings ignored)?"""
    along = np.abs(o.x[:, j] - path.x) < 0.5 * (ego.length + o.length[j])
    side = np.abs(o.y[:, j] - path.y) - 0.5 * (ego.width + o.width[j])
    return bool(np.any(along & (side < mu)))


def _lon_margin(xe, vxe, ego_len, o: _Others, p: RssParams):
    dx = o.x - xe[:, None]
    ahead = (dx >= 0) & ~o.behind
    gap = np.where(ahead, dx, -dx) - 0.5 * (ego_len + o.length)  # one passed through the ego: overlap
    ve = np.maximum(vxe, 0.0)
    vo = np.maximum(o.vx, 0.0)
    # safe_longitudinal_distance, each car's part computed once: the ego behind [K], the others behind [K, N]
    d_front = np.maximum(0.0, rear_travel(ve, p.rho_ego, p.a_accel_ego, p.b_min_ego, p.v_cap_ego)[:, None]
                         - stopping_distance(vo, o.b_front))
    d_rear = np.maximum(0.0, rear_travel(vo, p.rho_other, p.a_accel_other, p.b_min_other, p.v_cap_other)
                        - stopping_distance(ve, p.b_max_ego)[:, None])
    return gap - np.where(ahead, d_front, d_rear) - p.s0, ahead, gap


@dataclass(frozen=True)
class _Path:
    """The ego's path: the current state then the plan's points, arrays [K]."""

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    vx: np.ndarray
    vy: np.ndarray
    vy_lane: np.ndarray  # lateral speed relative to the lane's direction (:func:`_lane_vy`)
    on_ramp: np.ndarray  # on the ramp side: the ramp or its acceleration lane
    y_ramp: np.ndarray  # y across the ramp laid straight (:func:`_ramp_frame`)

    def cut(self, sl: slice) -> "_Path":
        return _Path(*(getattr(self, f.name)[sl] for f in fields(self)))


def _path(t, x, y, vx, vy, road: RoadModel | None) -> _Path:
    return _Path(t, x, y, vx, vy, _lane_vy(road, x, y, vx, vy), *_ramp_frame(road, x, y))


def _ego_path(state: WorldState, ego, trajectory, road: RoadModel | None) -> _Path:
    pts = trajectory
    sp0 = ego.speed if math.isfinite(ego.speed) else (pts[0].speed if pts else 0.0)
    h0 = ego.heading if math.isfinite(ego.heading) else (pts[0].heading if pts else 0.0)
    t = np.array([0.0] + [q.t - state.time for q in pts])
    x = np.array([ego.x] + [q.x for q in pts])
    y = np.array([ego.y] + [q.y for q in pts])
    sp = np.array([max(sp0, 0.0)] + [q.speed for q in pts])
    hd = np.array([h0] + [q.heading for q in pts])
    return _path(t, x, y, sp * np.cos(hd), sp * np.sin(hd), road)


def _check(path: _Path, o: _Others, ego, p: RssParams, k: int | None = None) -> ShieldCheck:
    sl = slice(None, k)
    lon, ahead, gap = _lon_margin(path.x[sl], path.vx[sl], ego.length, _cut(o, sl), p)
    lat = _lat_margin(path.cut(sl), ego.width, _cut(o, sl), p)
    return ShieldCheck(path.t[sl], o.ids, lon, lat, ahead, gap)


def _cut(o: _Others, sl: slice) -> _Others:
    return _Others(o.ids, o.x[sl], o.y[sl], o.vx[sl], o.vy[sl], o.vy_lane[sl], o.length, o.width, o.b_front, o.a_lat,
                   o.on_ramp[sl], o.y_ramp[sl], o.behind)


def _n_check(path: _Path, config: ShieldConfig) -> int:
    """Number of path samples checked: step 0 and the points within ``check_horizon_s``, but not
    the plan's last point (no step of the plan is left to answer a danger there)."""
    n = int(np.searchsorted(path.t, config.check_horizon_s + 1e-9, side="right"))
    return max(1, min(n, path.t.size - 1))


def check_plan(state: WorldState, ego_id: str, trajectory, config: ShieldConfig = _DEFAULT_CONFIG,
               ego_profile: VehicleProfile = _PASSENGER_CAR, road: RoadModel | None = None) -> ShieldCheck:
    """RSS margins of the ego's planned ``trajectory`` (TrajectoryPoints) against every vehicle
    of ``state`` (and the ramp's end, given ``road``), over step 0 and ``check_horizon_s``."""
    ego = state.by_id()[ego_id]
    p = rss_params(config, ego_profile)
    path = _ego_path(state, ego, trajectory, road)
    o = _others(state, ego, path.t, p, config, road)
    return _check(path, o, ego, p, _n_check(path, config))


# ----------------------------------------------------------------------------- response
def _lane_centres(road: RoadModel | None, x0: float) -> list[float]:
    if road is None:
        return []
    cs = list(road.lane_y)
    if road.ramp_y is not None and (road.ramp_end_x is None or x0 < road.ramp_end_x):
        cs.append(road.ramp_y)
    return cs


def _abort_target(path: _Path, road: RoadModel | None, a_lat: float) -> tuple[np.ndarray, np.ndarray]:
    """Where an aborted lane change steers to, along the path: y* [K], its rate vy* [K].

    The centre of the lane the ego is leaving: the nearest centre not farther in the direction
    the plan moves (or within ``ABORT_NEAR_SHARE`` of a lane width of the ego: the lane it is in); on the on-ramp (right of the carriageway, before the acceleration lane ends)
    the ramp's centre line as the game drives it (``RoadModel.ramp_path`` within ``a_lat``: its
    corners rounded), curve included. Without a road: the ego's own y (its lateral motion
    is braked to a stop)."""
    K = path.t.size
    y0, x0 = float(path.y[0]), float(path.x[0])
    if road is not None and road.on_ramp_side(y0) and road.ramp_end_x is not None and x0 < road.ramp_end_x:
        if len(road.ramp_shape) >= 2:
            xs, ys = road.ramp_path(a_lat)
            xs, ys = np.r_[xs, max(road.ramp_end_x, xs[-1] + 1.0)], np.r_[ys, road.ramp_y]
            y_star = np.interp(path.x, xs, ys)
            seg = np.clip(np.searchsorted(xs, path.x, side="right") - 1, 0, xs.size - 2)
            slope = np.where((path.x >= xs[0]) & (path.x < xs[-1]), (ys[seg + 1] - ys[seg]) / (xs[seg + 1] - xs[seg]), 0.0)
            return y_star, slope * path.vx
        return np.full(K, road.ramp_y), np.zeros(K)
    centres = _lane_centres(road, x0)
    if not centres:
        return np.full(K, y0), np.zeros(K)
    move = float(path.y[-1] - y0)
    direction = np.sign(move) if abs(move) > 0.05 else np.sign(path.vy[0])
    # a centre within a quarter lane of the ego counts as behind whatever the direction: a plan
    # that steers back to the centre of the lane it is in is not leaving that lane (without this
    # a 0.17 m drift being corrected "aborted" to the next lane over, into a car alongside)
    near = ABORT_NEAR_SHARE * (road.lane_width if road is not None else 3.2)
    back = [c for c in centres if (c - y0) * direction <= near]
    pool = back or centres
    return np.full(K, min(pool, key=lambda c: abs(c - y0))), np.zeros(K)


def _lateral_return(path: _Path, y_star: np.ndarray, vy_star: np.ndarray, omega: float, a_lat: float, jerk: float,
                    ay0: float = 0.0):
    """Critically damped tracking of (y*, vy*) [K] from the path's start: y [K], vy [K]; lateral
    acceleration within ``a_lat`` [m/s2], its change within ``jerk`` [m/s3] from ``ay0``, the
    lateral acceleration the car has (that of the step just executed: started from 0 at every
    replan, an abort under way would brake its lateral speed by only ``jerk dt`` per step)."""
    t, ys, vys = path.t.tolist(), y_star.tolist(), vy_star.tolist()
    y, vy = [float(path.y[0])], [float(path.vy[0])]
    ay = min(max(float(ay0), -a_lat), a_lat) if math.isfinite(ay0) else 0.0  # the box wins, both sides
    w2, c = omega * omega, 2.0 * omega
    for k in range(len(t) - 1):
        dt = t[k + 1] - t[k]
        want = -w2 * (y[k] - ys[k]) - c * (vy[k] - vys[k])
        ay = min(max(want, -a_lat, ay - jerk * dt), a_lat, ay + jerk * dt)
        vy.append(vy[k] + ay * dt)
        y.append(y[k] + 0.5 * (vy[k] + vy[k + 1]) * dt)
    return np.array(y), np.array(vy)


def _rear_term(v: float, p: RssParams) -> float:
    """The ego's own part of :func:`safe_longitudinal_distance` as the rear car, for one speed
    (scalar fast path of the same formula): response-time travel plus stopping distance at b_min."""
    v = max(v, 0.0)
    a, rho = p.a_accel_ego, p.rho_ego
    t_acc = min(rho, (max(v, p.v_cap_ego) - v) / a) if a > 0 else 0.0
    v_rho = v + a * t_acc
    return v * t_acc + 0.5 * a * t_acc * t_acc + v_rho * (rho - t_acc) + v_rho * v_rho / (2.0 * p.b_min_ego)


def _plan_prefix(path: _Path, a_now: float, lat_unsafe: np.ndarray, o: _Others, rel: np.ndarray, ego,
                 p: RssParams, profile: VehicleProfile) -> int:
    """How many steps of the plan the response takes over unchanged: those before the first step
    at which a vehicle ahead is dangerous, as long as the plan's acceleration stays within the
    profile (bounds, jerk from ``a_now``) and its speed in [0, v_max]. The response loop would
    compute the same steps one by one."""
    K = path.t.size
    if K < 2:
        return 0
    dts = np.diff(path.t)
    a = np.diff(path.vx) / dts
    eps = 1e-9
    jerk_ok = np.abs(np.diff(np.r_[a_now, a])) <= profile.jerk_max * dts + eps
    fine = jerk_ok & (a >= -p.b_emergency_ego - eps) & (a <= profile.a_max + eps) & (path.vx[1:] >= -eps) \
        & (a >= -release_decel(path.vx[:-1], float(dts.mean()), profile.jerk_max) - 1e-6) \
        & (path.vx[1:] <= profile.v_max + eps)
    bad = np.flatnonzero(~fine)
    n = int(bad[0]) if bad.size else K - 1  # steps 0..n-1 are within the profile
    if rel.size:
        sub = _Others(tuple(o.ids[i] for i in rel), o.x[:, rel], o.y[:, rel], o.vx[:, rel], o.vy[:, rel],
                      o.vy_lane[:, rel], o.length[rel], o.width[rel], o.b_front[rel], o.a_lat[rel],
                      o.on_ramp[:, rel], o.y_ramp[:, rel], o.behind[rel])
        lon, ahead, _ = _lon_margin(path.x, path.vx, ego.length, sub, p)
        hit = np.flatnonzero((ahead & lat_unsafe & (lon < 0)).any(axis=1)[:K - 1])
        if hit.size:
            n = min(n, int(hit[0]))
    return n


def _longitudinal_response(path: _Path, o: _Others, lat_unsafe: np.ndarray, ego, a_now: float,
                           p: RssParams, profile: VehicleProfile, config: ShieldConfig):
    """The ego's x [K], vx [K] following the plan's acceleration until a vehicle ahead is
    dangerous, then braking until safe, then holding speed; also the first vehicle braked for,
    the braking used and whether it sufficed."""
    K = path.t.size
    dts = np.diff(path.t)
    a_plan = (np.diff(path.vx) / np.maximum(dts, 1e-9)).tolist()
    dts = dts.tolist()
    # vehicles that can matter: laterally unsafe at some step and, at some step, neither behind the
    # ego's start nor beyond the RSS distance of the fastest response (accelerating at a_max)
    x0, v0 = float(path.x[0]), max(float(path.vx[0]), 0.0)
    t = path.t
    v_hi = np.minimum(v0 + profile.a_max * t, max(profile.v_max, v0))
    x_hi = x0 + np.concatenate([[0.0], np.cumsum(0.5 * (v_hi[1:] + v_hi[:-1]) * np.diff(t))])
    far = (o.x - x_hi[:, None] - 0.5 * (ego.length + o.length)
           - (rear_travel(v_hi, p.rho_ego, p.a_accel_ego, p.b_min_ego, p.v_cap_ego)[:, None]
              - stopping_distance(np.maximum(o.vx, 0.0), o.b_front)) - p.s0) >= 0
    rel = np.flatnonzero((lat_unsafe & ~far & (o.x >= x0) & ~o.behind).any(axis=0))
    ovx_all = np.maximum(o.vx[:, rel], 0.0)
    front = stopping_distance(ovx_all, o.b_front[rel]).tolist()  # [K][R] the vehicles' part of d_lon
    ox, lu = o.x[:, rel].tolist(), lat_unsafe[:, rel].tolist()
    half = (0.5 * (ego.length + o.length[rel])).tolist()
    R = rel.size
    a_prev = min(max(a_now, -p.b_emergency_ego), profile.a_max) if math.isfinite(a_now) else 0.0
    b, braked, was_danger, against, ok = 0.0, False, False, None, True
    # the response's own jerk keeps the brake release's margin below the car's bound: the logged
    # speed is along the path, so a lateral motion at the same time adds to its change (measured:
    # 10.3 m/s3 in a lane change with the response at exactly jerk_max)
    jerk = RELEASE_MARGIN * profile.jerk_max
    start = _plan_prefix(path, a_prev, lat_unsafe[:, rel], o, rel, ego, p, profile)
    x, vx = path.x[:start + 1].tolist(), path.vx[:start + 1].tolist()
    if start > 0:
        a_prev = a_plan[start - 1]
    for k in range(start, K - 1):
        dt, xk, vk = dts[k], x[k], vx[k]
        danger, worst, ahead = False, math.inf, []
        if R:
            rear = _rear_term(vk, p)
            for r in range(R):
                dx = ox[k][r] - xk
                if dx < 0 or not lu[k][r]:
                    continue
                gap = dx - half[r]
                ahead.append((r, gap))
                short = gap - max(0.0, rear - front[k][r]) - p.s0  # lon margin
                if short < 0:
                    danger = True
                    if short < worst:
                        worst, first = short, r
            if danger and not was_danger:  # an onset: size the braking against those ahead
                sel = np.array([r for r, _ in ahead])
                need, enough = required_braking(np.array([g for _, g in ahead]), vk, ovx_all[k, sel],
                                                o.b_front[rel][sel], a_prev, jerk, p.b_min_ego, p.b_emergency_ego,
                                                p.s0, config.brake_levels)
                b, ok = max(b, need), ok and enough
                if against is None:
                    against = o.ids[int(rel[first])]
        was_danger = danger
        if danger:
            target, braked = min(a_plan[k], -b), True
        elif braked:
            target = min(a_plan[k], 0.0)
        else:
            target = a_plan[k]
        a = min(max(target, a_prev - jerk * dt), a_prev + jerk * dt)
        a = min(max(a, -p.b_emergency_ego, -release_decel(vk, dt, jerk)), profile.a_max)
        v_next = min(max(vk + a * dt, 0.0), profile.v_max)
        vx.append(v_next)
        x.append(xk + 0.5 * (vk + v_next) * dt)
        a_prev = (v_next - vk) / dt
    return np.array(x), np.array(vx), against, (b if braked else 0.0), ok


def _heading_limited(t: np.ndarray, y: np.ndarray, vy: np.ndarray, vx: np.ndarray, tan_max: float,
                     a_lat_max: float):
    """(y, vy) [K] with ``|vy| <= tan_max * max(vx, 0)`` where the car can get there (its lateral
    speed changes by at most ``a_lat_max`` [m/s2]): a car braking to a stop also stops its lateral
    motion, it moves sideways only while it moves forward. y is integrated again from y[0]."""
    lim = tan_max * np.maximum(vx, 0.0)
    if np.all(np.abs(vy) <= lim):
        return y, vy
    vy_l = np.array(vy, dtype=float)
    dts = np.diff(t)
    for k in range(1, vy_l.size):
        step = a_lat_max * dts[k - 1]
        v = min(max(vy[k], -lim[k]), lim[k])
        vy_l[k] = min(max(v, vy_l[k - 1] - step), vy_l[k - 1] + step)
    y_l = y[0] + np.concatenate([[0.0], np.cumsum(0.5 * (vy_l[1:] + vy_l[:-1]) * dts)])
    return y_l, vy_l


def _along_path_limited(t: np.ndarray, x: np.ndarray, y: np.ndarray, vx: np.ndarray, vy: np.ndarray,
                        a_now: float, profile: VehicleProfile, b_max: float):
    """(x, y, vx, vy) [K] whose speed along the path keeps the profile (module docstring: braking
    at most ``b_max``, change of acceleration within ``jerk_max``, the brake release of
    ``release_decel`` at ``jerk_max``; v_x itself falls by at most ``b_max`` too where the speed
    bound allows, which a path turning while braking at the limit would exceed), the velocity
    scaled where it did not; positions integrated
    again from the start (trapezoid, as the response's) where anything changed."""
    K = t.size
    if K < 2:
        return x, y, vx, vy
    vx_l, vy_l = np.array(vx, dtype=float), np.array(vy, dtype=float)
    a_prev = min(max(a_now, -b_max), profile.a_max) if math.isfinite(a_now) else 0.0
    changed = False
    s = math.hypot(vx_l[0], vy_l[0])
    for k in range(K - 1):
        dt = float(t[k + 1] - t[k])
        lo = min(max(a_prev - profile.jerk_max * dt, -b_max), profile.a_max)
        hi = min(max(a_prev + profile.jerk_max * dt, -b_max), profile.a_max)
        lo = max(lo, -release_decel(s, dt, profile.jerk_max))
        hi = max(hi, lo)
        s_hi = min(s + hi * dt, profile.v_max)
        s_lo = min(max(s + lo * dt, 0.0), s_hi)
        s1 = math.hypot(vx_l[k + 1], vy_l[k + 1])
        target = min(max(s1, s_lo), s_hi)
        if s1 > 1e-9:
            dx, dy = vx_l[k + 1], vy_l[k + 1]
        elif s > 1e-9:
            dx, dy = vx_l[k], vy_l[k]
        else:
            dx, dy = 1.0, 0.0
        f = target / math.hypot(dx, dy)
        floor_x = vx_l[k] - b_max * dt  # braking at b_max along a turning path takes v_x down faster
        if dx > 1e-9 and f * dx < floor_x and floor_x * math.hypot(dx, dy) / dx <= s_hi:
            f = floor_x / dx
            target = f * math.hypot(dx, dy)
        if target != s1:
            vx_l[k + 1], vy_l[k + 1] = f * dx, f * dy
            changed = True
        a_prev = (target - s) / dt
        s = target
    if not changed:
        return x, y, vx, vy
    dts = np.diff(t)
    x_l = x[0] + np.concatenate([[0.0], np.cumsum(0.5 * (vx_l[1:] + vx_l[:-1]) * dts)])
    y_l = y[0] + np.concatenate([[0.0], np.cumsum(0.5 * (vy_l[1:] + vy_l[:-1]) * dts)])
    return x_l, y_l, vx_l, vy_l


def _points(path: _Path, t0: float, h0: float) -> tuple:
    pts = []
    heading = h0
    K = path.t.size
    for k in range(1, K):
        vx, vy = float(path.vx[k]), float(path.vy[k])
        speed = math.hypot(vx, vy)
        if speed > 1e-3:
            heading = math.atan2(vy, vx)
        j = min(k, K - 2)
        dt = path.t[j + 1] - path.t[j]
        ax = (path.vx[j + 1] - path.vx[j]) / dt
        ay = (path.vy[j + 1] - path.vy[j]) / dt
        accel = (ax * vx + ay * vy) / speed if speed > 1e-3 else ax
        pts.append(TrajectoryPoint(t=t0 + float(path.t[k]), x=float(path.x[k]), y=float(path.y[k]), speed=speed,
                                   heading=heading, accel=float(accel)))
    return tuple(pts)


def _min_margin(chk: ShieldCheck, resp: np.ndarray) -> float | None:
    m = chk.margin[resp]
    return float(m.min()) if m.size else None


def shield_plan(plan: Plan, state: WorldState, road: RoadModel | None = None,
                config: ShieldConfig = _DEFAULT_CONFIG, ego_profile: VehicleProfile = _PASSENGER_CAR,
                a_lat_now: float = 0.0) -> Plan:
    """``plan`` checked by the RSS shield: unchanged with ``shield.intervened`` False when it is
    safe, else with its trajectory replaced by the proper response (module docstring). The
    report's ``min_margin_m`` is that of the plan sent, over the vehicles the ego answers for.
    ``a_lat_now`` [m/s2]: the ego's acceleration along the network's y over the step just
    executed (a lane-change abort's lateral response starts from it)."""
    if not config.enabled or not plan.trajectory:
        return plan
    ego = state.by_id()[plan.ego]
    p = rss_params(config, ego_profile)
    path = _ego_path(state, ego, plan.trajectory, road)
    if not (np.all(np.isfinite(path.x)) and np.all(np.isfinite(path.y)) and np.all(np.isfinite(path.vx))
            and np.all(np.isfinite(path.vy))):
        return plan  # not a plan the planner sends (it falls back first); nothing to check against
    o = _others(state, ego, path.t, p, config, road)
    K = _n_check(path, config)
    chk = _check(path, o, ego, p, K)
    if not chk.dangerous.any():  # the common case: nothing else to compute
        return _with(plan, ShieldReport(intervened=False, min_margin_m=_min_margin(chk, chk.ahead)))
    lat_caused = np.zeros_like(chk.ahead)
    abort_path = None
    target = _abort_target(path, road, ego_profile.a_lat_comfort)
    ya, vya = _lateral_return(path, *target, config.abort_omega, ego_profile.a_lat_comfort,
                              RELEASE_MARGIN * ego_profile.jerk_max, a_lat_now)
    converging = _converging(path, o)
    if np.max(np.abs(ya - path.y)) > 0.1:  # the plan leaves its lane: would staying in it be safe?
        o_k = _cut(o, slice(None, K))  # the others over the checked steps
        abort_path = _path(path.t, path.x, ya, path.vx, vya, road)
        lat_abort = _lat_margin(abort_path.cut(slice(None, K)), ego.width, o_k, p)
        # the plan's lateral motion causes the danger when the abort is laterally safe. Against a
        # car alongside that itself moves across toward the ego (a two-sided merge into the same
        # space) both must brake their lateral motion: the abort is taken wherever it has more
        # lateral room, unless it loses room to another car alongside that the plan keeps clear of
        # (one changing into the lane the ego leaves: then the plan and braking stand). A car that
        # will follow the ego in the lane is the rear car's to answer.
        more_room = converging[None, :] & (chk.gap < p.s0) & (lat_abort > chk.lat_margin)
        if more_room.any() and _loses_room(chk, lat_abort, p.s0):
            more_room[:] = False
        lat_caused = (chk.lat_margin < 0) & ((lat_abort >= 0) | more_room)
    answer = chk.ahead | lat_caused
    danger = chk.dangerous & answer
    if not danger.any():
        return _with(plan, ShieldReport(intervened=False, min_margin_m=_min_margin(chk, answer)))
    rule, against = RULE_LONGITUDINAL, None
    lateral = path
    # the lane change is aborted for a vehicle it cuts in front of or that is alongside; behind a
    # vehicle clearly ahead the rear car's duty applies: braking
    abort = danger & lat_caused & (~chk.ahead | (chk.gap < p.s0))
    if abort_path is not None and abort.any():
        k = int(np.argwhere(abort)[0][0])
        cand = np.flatnonzero(abort[k])
        j = int(cand[np.argmin(chk.margin[k, cand])])
        rule, against, lateral = RULE_LANE_CHANGE_ABORT, o.ids[j], abort_path
        if converging[j] and _touches(abort_path.cut(slice(None, K)), o_k, j, ego, p.mu):
            # the comfort abort would still touch a car cutting across (boxes as predicted, within
            # mu): brake the lateral motion with all the profile has (a_lat_max), unless that
            # loses lateral room to another car alongside
            yh, vyh = _lateral_return(path, *target, config.abort_omega, ego_profile.a_lat_max,
                                      RELEASE_MARGIN * ego_profile.jerk_max, a_lat_now)
            hard = _path(path.t, path.x, yh, path.vx, vyh, road)
            lat_hard = _lat_margin(hard.cut(slice(None, K)), ego.width, o_k, p)
            if not _loses_room(chk, lat_hard, p.s0, than=lat_abort):
                lateral = hard
    lat_unsafe = _lat_margin(lateral, ego.width, o, p) < 0
    x, vx, braked_for, brake, ok = _longitudinal_response(lateral, o, lat_unsafe, ego, ego.accel, p, ego_profile,
                                                          config)
    if against is None:
        against = braked_for if braked_for is not None else o.ids[int(np.argwhere(danger)[0][1])]
    y, vy = _heading_limited(path.t, lateral.y, lateral.vy, vx, math.tan(ego_profile.heading_max),
                             ego_profile.a_lat_max)
    x, y, vx, vy = _along_path_limited(path.t, x, y, vx, vy, ego.accel, ego_profile, p.b_emergency_ego)
    response = _path(path.t, x, y, vx, vy, road)
    if not all(np.all(np.isfinite(a)) for a in (response.x, response.y, response.vx, response.vy)):
        # unreachable for states the codec accepts; a plan is never replaced by a non-finite one
        return _with(plan, ShieldReport(intervened=False, against=against, unresolved=True))
    h0 = ego.heading if math.isfinite(ego.heading) else 0.0
    traj = _points(response, state.time, h0)
    final = _check(response, o, ego, p, K)
    report = ShieldReport(intervened=True, rule=rule, against=against,
                          min_margin_m=_min_margin(final, final.ahead | lat_caused),
                          decel=brake, unresolved=not ok,
                          first_danger_s=float(chk.t[int(np.argwhere(danger)[0][0])]))
    return _with(plan, report, traj)


def _with(plan: Plan, report: ShieldReport, trajectory=None) -> Plan:
    from dataclasses import replace
    if trajectory is None:
        return replace(plan, shield=report)
    return replace(plan, trajectory=trajectory, shield=report)
