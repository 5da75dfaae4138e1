"""What the experiments measure in a run, and the statistics over runs.

Pair metrics treat the two vehicles as boxes aligned with the road (x along it): every scene here
is a straight road, and where the ramp is inclined the two cars are far apart.

* ``min_gap_m``: the smallest bumper-to-bumper gap along x over the steps where the two boxes
  overlap across the road (``|dy| <`` the mean of their widths): the "relative distance" of one car
  behind the other. Negative: the boxes overlapped (contact). NaN when they never overlap across
  the road (e.g. the human overtook in the other lane).
* ``min_box_distance_m``: the smallest distance between the two boxes over the run (always defined;
  side by side in adjacent lanes it is the lateral clearance, 1.4 m for 1.8 m wide cars 3.2 m apart).
* ``min_centre_distance_m``: the smallest centre distance (what ``service.run_report`` reports).
"""

from __future__ import annotations

import math

import numpy as np
from scipy import stats

from riskgame.sumo_scenarios.runlog import TrajectoryTable


def pair_metrics(a: TrajectoryTable, b: TrajectoryTable) -> dict:
    """Minimum gap, box distance and centre distance of vehicles ``a`` and ``b`` (see above)."""
    _, ia, ib = np.intersect1d(a.step, b.step, return_indices=True)
    if ia.size == 0:
        return {"min_gap_m": math.nan, "min_box_distance_m": math.nan, "min_centre_distance_m": math.nan}
    dx, dy = np.abs(a.x[ia] - b.x[ib]), np.abs(a.y[ia] - b.y[ib])
    half_l = 0.5 * (a.length[ia] + b.length[ib])
    half_w = 0.5 * (a.width[ia] + b.width[ib])
    gx, gy = dx - half_l, dy - half_w
    overlap = gy < 0
    box = np.hypot(np.maximum(gx, 0), np.maximum(gy, 0))
    return {"min_gap_m": float(gx[overlap].min()) if overlap.any() else math.nan,
            "min_box_distance_m": float(box.min()),
            "min_centre_distance_m": float(np.hypot(dx, dy).min())}


def ahead_at(a: TrajectoryTable, b: TrajectoryTable, time: float) -> bool | None:
    """Is ``b`` ahead of ``a`` (larger x) at ``time`` [s]? None if either is absent then."""
    ka, kb = np.flatnonzero(np.isclose(a.time, time)), np.flatnonzero(np.isclose(b.time, time))
    if ka.size == 0 or kb.size == 0:
        return None
    return bool(b.x[kb[0]] > a.x[ka[0]])


def lane_changes(y: np.ndarray, lane_y, settle_m: float = 0.8) -> int:
    """Lane changes along a path ``y [T]``: how often the lane the vehicle has settled in changes.

    A vehicle has settled in lane k when it is within ``settle_m`` of k's centre; a change counts
    when it settles in another lane than the last one. Drifting towards a boundary and back (or
    SUMO's lane index flickering there) is no change.
    """
    centres = np.asarray(lane_y, dtype=float)
    d = np.abs(np.asarray(y, dtype=float)[:, None] - centres[None, :])
    k = d.argmin(axis=1)
    settled = k[d[np.arange(k.size), k] < settle_m]
    return int(np.count_nonzero(np.diff(settled))) if settled.size else 0


def lane_change_gaps(table, ego: str, lane_y) -> list[float]:
    """[m] The gap the ego accepted at each of its lane changes: at every step where the lane
    nearest to its centre changes, the tighter of the bumper gaps to the nearest vehicle ahead and
    behind it in the lane it enters (``inf`` when that lane is empty there). ``table`` a
    ``TrajectoryTable`` of the run, ``lane_y`` the lane centres [m]."""
    centres = np.asarray(lane_y, dtype=float)
    me = table.vehicle(ego)
    if len(me) < 2:
        return []
    lane = np.abs(me.y[:, None] - centres[None, :]).argmin(axis=1)
    others = table.select(table.id != ego)
    o_lane = np.abs(others.y[:, None] - centres[None, :]).argmin(axis=1)
    gaps = []
    for k in np.flatnonzero(np.diff(lane)) + 1:
        step = me.step[k]
        sel = (others.step == step) & (o_lane == lane[k])
        dx = others.x[sel] - me.x[k]
        bumper = np.abs(dx) - 0.5 * (others.length[sel] + me.length[k])
        gaps.append(float(bumper.min()) if bumper.size else math.inf)
    return gaps


def mean_ci(values, level: float = 0.95) -> tuple[float, float, float, int]:
    """(mean, low, high, n): Student-t interval of the mean of the finite ``values``
    (``scipy.stats.ttest_1samp``; low = high = mean for n = 1 or equal values; all NaN for n = 0)."""
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    n = v.size
    if n == 0:
        return math.nan, math.nan, math.nan, 0
    m = float(v.mean())
    if n == 1 or np.all(v == v[0]):
        return m, m, m, n
    ci = stats.ttest_1samp(v, m).confidence_interval(confidence_level=level)
    return m, float(ci.low), float(ci.high), n


def proportion_ci(k: int, n: int, level: float = 0.95) -> tuple[float, float, float]:
    """(p, low, high): Wilson score interval of a proportion k / n
    (``scipy.stats.binomtest(k, n).proportion_ci(method="wilson")``; NaN for n = 0)."""
    if n == 0:
        return math.nan, math.nan, math.nan
    ci = stats.binomtest(int(k), int(n)).proportion_ci(confidence_level=level, method="wilson")
    return k / n, max(0.0, float(ci.low)), min(1.0, float(ci.high))


def welch(a, b, level: float = 0.95) -> dict:
    """Difference of means ``mean(a) - mean(b)`` of the finite values with its Welch-t interval and
    two-sided p-value (``scipy.stats.ttest_ind(equal_var=False)``). Fewer than two values on a
    side: NaN interval and p; no variance on either side: the difference itself, p 1 or 0."""
    x = np.asarray([v for v in a if math.isfinite(v)], float)
    y = np.asarray([v for v in b if math.isfinite(v)], float)
    d = float(x.mean() - y.mean()) if x.size and y.size else math.nan
    counts = {"n_a": int(x.size), "n_b": int(y.size)}
    if x.size < 2 or y.size < 2:
        return {"diff": d, "low": math.nan, "high": math.nan, "p": math.nan, **counts}
    if x.var() == 0 and y.var() == 0:  # a zero standard error: scipy's t is 0/0
        return {"diff": d, "low": d, "high": d, "p": 1.0 if d == 0 else 0.0, **counts}
    res = stats.ttest_ind(x, y, equal_var=False)
    ci = res.confidence_interval(confidence_level=level)
    return {"diff": d, "low": float(ci.low), "high": float(ci.high), "p": float(res.pvalue), **counts}


def paired_bootstrap_ci(statistic, a, b, level: float = 0.95, resamples: int = 2000, seed: int = 0) -> dict:
    """``statistic(a, b)`` with its percentile bootstrap interval over pairs ``(a[i], b[i])``
    (``scipy.stats.bootstrap(paired=True, method="percentile")``, ``resamples`` draws from
    ``numpy.random.default_rng(seed)``: the same seed gives the same interval).

    ``statistic(a, b, axis)`` is vectorised along ``axis``; ``a``, ``b`` are 1-D of one length.
    Fewer than two pairs: the statistic (NaN for none) with a NaN interval.
    """
    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.shape != b.shape or a.ndim != 1:
        raise ValueError(f"paired samples need one 1-D shape, got {a.shape} and {b.shape}")
    d = float(statistic(a, b, axis=-1)) if a.size else math.nan
    if a.size < 2:
        return {"diff": d, "low": math.nan, "high": math.nan}
    res = stats.bootstrap((a, b), statistic, n_resamples=resamples, paired=True, vectorized=True,
                          confidence_level=level, method="percentile", rng=np.random.default_rng(seed))
    ci = res.confidence_interval
    return {"diff": d, "low": float(ci.low), "high": float(ci.high)}


def rmse(errors) -> tuple[float, int]:
    """(root mean square, n) of the finite ``errors``."""
    e = np.asarray([v for v in errors if v is not None and math.isfinite(v)], float)
    return (float(math.sqrt(np.mean(e ** 2))) if e.size else math.nan), int(e.size)


def proportion_diff_ci(k1: int, n1: int, k2: int, n2: int, level: float = 0.95) -> dict:
    """``p1 - p2`` with Newcombe's hybrid score interval (from the two Wilson intervals)."""
    p1, l1, u1 = proportion_ci(k1, n1, level)
    p2, l2, u2 = proportion_ci(k2, n2, level)
    d = p1 - p2
    if not (math.isfinite(p1) and math.isfinite(p2)):
        return {"diff": math.nan, "low": math.nan, "high": math.nan}
    return {"diff": d, "low": d - math.sqrt((p1 - l1) ** 2 + (u2 - p2) ** 2),
            "high": d + math.sqrt((u1 - p1) ** 2 + (p2 - l2) ** 2)}


def eta_squared(values, groups) -> float:
    """Share of the variance of ``values`` explained by the categorical ``groups`` (between-group sum
    of squares over total; NaN/None values are dropped; NaN if there is no variance)."""
    pairs = [(float(v), g) for v, g in zip(values, groups) if v is not None and math.isfinite(float(v))]
    if len(pairs) < 2:
        return math.nan
    v = np.array([p[0] for p in pairs])
    total = float(((v - v.mean()) ** 2).sum())
    if total == 0:
        return math.nan
    between = 0.0
    for g in {p[1] for p in pairs}:
        x = np.array([p[0] for p in pairs if p[1] == g])
        between += x.size * (x.mean() - v.mean()) ** 2
    return float(between / total)


# --------------------------------------------------------------------------------------------
# headway and drivability of the ego, from its logged trajectory

# The log's rounding (mm, mm/s) bounds how wrong a finite difference of it can be; a figure
# beyond a physical bound by less than this is not counted as outside it.
LOG_ROUNDING_M = 0.0005  # [m] and [m/s]: half a unit of the last logged digit


def rounding_tolerance(dt: float) -> dict:
    """The largest error [SI units] the log's rounding puts into each difference of
    :func:`drivability` at step ``dt`` [s]: ``a_x``, ``jerk``, ``a_y``."""
    r = LOG_ROUNDING_M
    return {"ax": 2 * r / (2 * dt), "jerk": 4 * r / dt ** 2, "ay": 4 * r / (2 * dt) ** 2}


def leader_headway(ego: TrajectoryTable, table: TrajectoryTable) -> tuple[np.ndarray, np.ndarray]:
    """Per ego row: (bumper gap to its leader [m], time headway [s]); ``inf`` without a leader.

    The leader at a step is the nearest vehicle ahead (larger x) whose box overlaps the ego's
    across the road (``models.spacing.lateral_clearance < 0``); the gap is
    ``models.spacing.bumper_gap``, the headway ``gap / v_ego`` (``models.spacing.time_headway``).
    """
    from riskgame.models.spacing import bumper_gap, lateral_clearance, time_headway

    gaps = np.full(len(ego), np.inf)
    others = table.select(table.id != ego.id[0]) if len(ego) else table
    order = np.argsort(others.step, kind="stable")
    steps = others.step[order]
    for i in range(len(ego)):
        lo, hi = np.searchsorted(steps, ego.step[i], "left"), np.searchsorted(steps, ego.step[i], "right")
        if lo == hi:
            continue
        idx = order[lo:hi]
        g = bumper_gap(others.x[idx], ego.x[i], others.length[idx], ego.length[i])
        ahead = (others.x[idx] > ego.x[i]) & (lateral_clearance(others.y[idx], ego.y[i], others.width[idx], ego.width[i]) < 0)
        if ahead.any():
            gaps[i] = float(g[ahead].min())
    return gaps, time_headway(gaps, ego.speed)


def drivability(ego: TrajectoryTable, profile=None, shield_steps=None) -> dict:
    """Comfort and feasibility of one vehicle's logged trajectory (rows in step order).

    ``shield_steps``: the steps whose plan the safety shield changed; ``jerk_p95_unshielded`` and
    ``ay_p95_unshielded`` are the p95 over the rows whose differences no such plan drove (the
    row of the step and the next one excluded), the comfort target's figures "outside shield
    interventions" (None: every row counts).

    Finite differences of the trajectory as SUMO executed it, on runs of consecutive steps:

    * ``a_x`` [m/s2]: longitudinal acceleration, central difference of the logged speed;
    * ``jerk`` [m/s3]: longitudinal jerk, second difference of the logged speed;
    * ``a_y`` [m/s2]: lateral acceleration, the component of the position's second difference
      over +-2 steps (0.4 s at 0.1 s steps: the mm rounding then costs at most 0.05 m/s2, at +-1
      step it would be 0.2) across the direction of travel (the position's central difference;
      the logged heading when nearly standing).

    The logged speed is SUMO's executed speed: for planned and SUMO-driven egos alike the
    distance between logged positions equals the mean of the two logged speeds times the step
    (to the log's rounding), so its differences are those of the executed trajectory.

    Bands from ``profile`` (``models.vehicle.VehicleProfile``, default the passenger car):
    comfort is ``-b_comfort <= a_x <= a_max``, ``|a_y| <= a_lat_comfort``, ``|jerk| <=
    jerk_comfort``; the physical bounds are ``-b_emergency <= a_x <= a_max``, ``|a_y| <=
    a_lat_max``, ``|jerk| <= jerk_max``, ``0 <= v <= v_max``, each allowing the log's rounding
    error of that difference. Returns max and p95 of ``|a_x|``, ``|a_y|``, ``|jerk|``, the time
    outside the comfort band [s] and the steps outside the physical bounds (total and per bound).
    """
    from riskgame.models.vehicle import VehicleProfile

    p = profile or VehicleProfile()
    n = len(ego)
    empty = {"drive_steps": 0, "ax_max": math.nan, "ax_p95": math.nan, "ay_max": math.nan, "ay_p95": math.nan,
             "jerk_max": math.nan, "jerk_p95": math.nan, "jerk_p95_unshielded": math.nan, "ay_p95_unshielded": math.nan,
             "accel_max": math.nan, "brake_max": math.nan,
             "comfort_outside_s": 0.0, "bounds_outside_steps": 0, "bounds_outside": {}}
    if n < 5:
        return empty
    dt = float(np.median(np.diff(ego.time)))
    st = ego.step
    k = np.arange(2, n - 2)  # rows with two neighbours on each side
    ok = (st[k + 2] - st[k - 2] == 4) & (st[k + 1] - st[k] == 1) & (st[k] - st[k - 1] == 1)
    v, x, y = ego.speed, ego.x, ego.y
    ax = (v[k + 1] - v[k - 1]) / (2 * dt)
    jerk = (v[k + 1] - 2 * v[k] + v[k - 1]) / dt ** 2
    dx, dy = x[k + 1] - x[k - 1], y[k + 1] - y[k - 1]
    norm = np.hypot(dx, dy)
    head = ego.heading[k]
    moving = norm > 2 * dt * 0.5  # faster than about 0.5 m/s: the direction of travel from the path
    tx = np.where(moving, dx / np.where(moving, norm, 1.0), np.cos(head))
    ty = np.where(moving, dy / np.where(moving, norm, 1.0), np.sin(head))
    h2 = (2 * dt) ** 2  # the position's second difference over +-2 steps: rounding error 4 r / h2
    accx, accy = (x[k + 2] - 2 * x[k] + x[k - 2]) / h2, (y[k + 2] - 2 * y[k] + y[k - 2]) / h2
    ay = tx * accy - ty * accx
    ax, ay, jerk, vk = ax[ok], ay[ok], jerk[ok], v[k][ok]
    if ax.size == 0:
        return empty
    shielded = np.zeros(ax.size, dtype=bool)
    if shield_steps:
        s = np.asarray(sorted(shield_steps), dtype=int)
        rows = st[k][ok]
        shielded = np.isin(rows, s) | np.isin(rows - 1, s)
    free = ~shielded
    r = LOG_ROUNDING_M
    tol = rounding_tolerance(dt)
    tol_ax, tol_jerk, tol_ay = tol["ax"], tol["jerk"], tol["ay"]
    comfort = (ax > p.a_max + tol_ax) | (ax < -p.b_comfort - tol_ax) | (np.abs(ay) > p.a_lat_comfort + tol_ay) | \
        (np.abs(jerk) > p.jerk_comfort + tol_jerk)
    bounds = {"accel": ax > p.a_max + tol_ax, "brake": ax < -p.b_emergency - tol_ax,
              "lateral": np.abs(ay) > p.a_lat_max + tol_ay, "jerk": np.abs(jerk) > p.jerk_max + tol_jerk,
              "speed": (vk < -r) | (vk > p.v_max + r)}
    outside = np.zeros(ax.size, dtype=bool)
    for m in bounds.values():
        outside |= m
    return {"drive_steps": int(ax.size),
            "ax_max": float(np.abs(ax).max()), "ax_p95": float(np.percentile(np.abs(ax), 95)),
            "ay_max": float(np.abs(ay).max()), "ay_p95": float(np.percentile(np.abs(ay), 95)),
            "jerk_max": float(np.abs(jerk).max()), "jerk_p95": float(np.percentile(np.abs(jerk), 95)),
            "jerk_p95_unshielded": float(np.percentile(np.abs(jerk[free]), 95)) if free.any() else math.nan,
            "ay_p95_unshielded": float(np.percentile(np.abs(ay[free]), 95)) if free.any() else math.nan,
            "accel_max": float(ax.max()), "brake_max": float(max(0.0, -ax.min())),
            "comfort_outside_s": float(np.count_nonzero(comfort) * dt),
            "bounds_outside_steps": int(np.count_nonzero(outside)),
            "bounds_outside": {k: int(np.count_nonzero(m)) for k, m in bounds.items() if m.any()}}
