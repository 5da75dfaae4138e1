"""CMetric, driver definition (models/cmetric_driver.py): hand-built scenes and a direct per-pair reference."""

from __future__ import annotations

import numpy as np
import pytest

from riskgame.models.cmetric import CMetricParams, cmetric, score_log
from riskgame.models.cmetric_driver import driver_signals
from riskgame.models.trajectory import TrajectoryLog, TrajectoryWindow

DRIVER = CMetricParams()
PAPER = CMetricParams(definition="paper")
DT = 0.1  # [s]
LANE_W = 3.6  # [m]


def road(cars: dict, frames: int = 50, dt: float = DT) -> TrajectoryWindow:
    """Straight road along +x. ``cars``: id -> (x0 [m], speed [m/s], lane or lane(t) callable)."""
    t = np.arange(frames) * dt
    ids = list(cars)
    xy = np.zeros((frames, len(ids), 2))
    speed = np.zeros((frames, len(ids)))
    lane = np.zeros((frames, len(ids)), np.int64)
    for k, vid in enumerate(ids):
        x0, v, ln = cars[vid]
        v = np.broadcast_to(np.asarray(v, float), t.shape) if np.ndim(v) else np.full(t.shape, float(v))
        xy[:, k, 0] = x0 + np.concatenate(([0.0], np.cumsum(v[:-1] * dt)))
        speed[:, k] = v
        lane[:, k] = [ln(s) if callable(ln) else ln for s in t]
        xy[:, k, 1] = lane[:, k] * LANE_W
    return TrajectoryWindow(frames=np.arange(frames), ids=ids, xy=xy, speed=speed, lane=lane, dt=dt)


def platoons(speeds=(25.0, 25.0, 35.0), time_gap=1.2, n=8):
    """One platoon per lane at constant time gap: every car drives exactly like its lane."""
    cars = {}
    for lane, v in enumerate(speeds):
        spacing = 7.0 + time_gap * v  # standstill + time gap
        for k in range(n):
            cars[f"l{lane}c{k}"] = (k * spacing - 3.0 * lane, v, lane)
    return cars


def test_a_fast_lane_is_not_an_aggressive_driver():
    w = road(platoons())
    z = {vid: s.zeta for vid, s in cmetric(w).items()}
    # the k-th car of the fast lane scores as the k-th car of a slow lane (the platoon's leader, with
    # no one to close in on, lower than its followers in every lane)
    for k in range(8):
        assert z[f"l2c{k}"] == pytest.approx(z[f"l0c{k}"], abs=0.02)
    # the negative case: the paper definition ranks the fast lane's cars above the others
    zp = {vid: s.zeta for vid, s in cmetric(w, PAPER).items()}
    assert np.mean([zp[v] for v in zp if v.startswith("l2")]) > np.mean([zp[v] for v in zp if not v.startswith("l2")]) + 0.3


def test_speed_against_the_own_lane_and_closeness_to_the_leader():
    cars = platoons(speeds=(25.0, 25.0), n=6)
    cars["speeder"] = (-40.0, 29.0, 1)  # faster than its lane, closing in
    w = road(cars)
    sig = driver_signals(w, DRIVER)
    k = w.ids.index("speeder")
    assert np.nanmean(sig.dv[:, k]) == pytest.approx(4.0, abs=1e-9)  # its lane mates all drive 25 m/s
    s = cmetric(w)
    assert s["speeder"].indicators["speed_vs_lane"] == pytest.approx(4.0, abs=1e-9)
    assert s["speeder"].zeta > max(s[v].zeta for v in s if v != "speeder") + 0.5
    # the same time gap gives the same closeness at any speed (the standstill distance is taken off)
    h = sig.headway[:, [w.ids.index(f"l0c{j}") for j in range(5)]]
    assert np.allclose(h[np.isfinite(h)], 1.2, atol=1e-9)


def test_overtaking_a_car_of_its_own_lane_counts_passing_a_slower_lane_does_not():
    def change(t):
        return 0 if t < 0.8 else 1

    # 'over' starts 12 m behind 'slow' in lane 0, changes to lane 1 and passes it; 'cruise' passes
    # 'slow' in lane 1 at its lane's speed without ever having been behind it
    w = road({"slow": (0.0, 20.0, 0), "over": (-12.0, 28.0, change), "cruise": (-30.0, 28.0, 1),
              "l1lead": (60.0, 28.0, 1)}, frames=60)
    s = cmetric(w)
    assert s["over"].indicators["net_overtakes"] == 1.0
    assert s["slow"].indicators["net_overtakes"] == -1.0
    assert s["cruise"].indicators["net_overtakes"] == 0.0
    assert s["over"].indicators["lane_changes"] == 1.0


def test_a_lane_change_registers_in_dense_traffic():
    cars = platoons(speeds=(22.0, 22.0, 22.0), time_gap=0.9, n=10)
    base = road(cars)
    cars["l1c4"] = (cars["l1c4"][0], 22.0, lambda t: 1 if t < 2.0 else 2)
    changed = road(cars)
    before, after = cmetric(base)["l1c4"], cmetric(changed)["l1c4"]
    assert after.indicators["lane_changes"] == 1.0
    assert after.zeta - before.zeta > 0.1


def test_a_lane_change_into_a_short_gap_is_a_cut_in():
    """The same lane change scores higher when the gap accepted in front is short (cut-in tightness)."""
    def change(t):
        return 0 if t < 2.0 else 1

    def scene(lead_x):
        # 'mover' changes from lane 0 to lane 1 at t = 2 s; lane 1's car ahead of it at lead_x
        return road({"mover": (0.0, 25.0, change), "l0lead": (60.0, 25.0, 0), "l1lead": (lead_x, 25.0, 1),
                     "l1back": (-40.0, 25.0, 1)}, frames=50)

    tight, open_ = cmetric(scene(60.0))["mover"], cmetric(scene(57.0 + 50.0 + 4.0 * 25.0))["mover"]
    # at the change (t = 2 s): the new leader 60 m ahead, time gap (60 - 7) / 25 = 2.12 s, 4 - 2.12 short
    # (to 0.01: the mover's direction of travel tilts with its 3.6 m lateral step, so s is a little shorter)
    assert tight.indicators["cut_in"] == pytest.approx(DRIVER.cut_in_gap - (60.0 - DRIVER.standstill) / 25.0, abs=0.01)
    assert open_.indicators["cut_in"] == 0.0  # a gap of more than 4 s is not a cut-in
    assert tight.indicators["lane_changes"] == open_.indicators["lane_changes"] == 1.0
    assert tight.zeta > open_.zeta + 0.1
    # no lane change, no cut-in
    assert cmetric(scene(60.0))["l1back"].indicators["cut_in"] == 0.0


def test_cut_in_tightness_direct():
    from riskgame.models.cmetric_driver import cut_in

    nan = np.nan
    headway = np.array([[1.0, nan, 2.0], [0.5, 3.0, nan], [5.0, 1.0, 2.5]])
    changed = np.array([[True, True, False], [False, False, False], [True, False, False]])
    # car 0: changes at frames 0 (h 1.0 -> 3.0 short) and 2 (h 5.0 -> 0): mean 1.5; car 1: no leader -> 0;
    # car 2: no change -> 0
    assert np.allclose(cut_in(headway, changed, 4.0), [1.5, 0.0, 0.0], atol=1e-12)


def test_the_lane_leader_is_looked_for_beyond_the_lane_mates():
    """A leader 180 m ahead gives a time gap (within leader_radius) but is no lane mate (beyond flow_radius)."""
    w = road({"a": (0.0, 30.0, 0), "b": (180.0, 25.0, 0), "c": (20.0, 30.0, 1)})
    assert DRIVER.flow_radius < 180.0 < DRIVER.leader_radius
    sig = driver_signals(w, DRIVER)
    a = w.ids.index("a")
    gap = 180.0 - 5.0 * np.arange(50) * DT  # b 5 m/s slower
    assert np.allclose(sig.headway[:, a], (gap - DRIVER.standstill) / 30.0, atol=1e-9)
    # no lane mate within flow_radius: the speed is taken against the surroundings (c, 30 m/s)
    assert np.allclose(sig.dv[:, a], 0.0, atol=1e-9)
    short = driver_signals(w, CMetricParams(leader_radius=100.0))
    assert np.isnan(short.headway[:, a]).all()


def test_edge_weight_and_confidence():
    w = road(platoons(speeds=(25.0, 25.0), n=8))
    sig = driver_signals(w, DRIVER)
    s = cmetric(w)
    # the last car of a platoon (the edge of the observed area) is half observed, a middle car fully
    first, mid = w.ids.index("l0c0"), w.ids.index("l0c4")
    assert sig.weight[0, first] == pytest.approx(0.5, abs=0.05) and sig.weight[0, mid] == 1.0
    assert s["l0c0"].confidence < s["l0c4"].confidence == pytest.approx(1.0)
    alone = cmetric(road({"a": (0.0, 30.0, 0)}))["a"]
    assert alone.enough_history and alone.confidence == 0.0
    pair = cmetric(road({"a": (0.0, 30.0, 0), "b": (30.0, 30.0, 1)}))["a"]
    assert pair.confidence < DRIVER.min_confidence  # a two-car scene: not enough context


def test_signals_against_a_direct_per_pair_computation(rng):
    """Lane flow and time gap from plain Python loops over the cars of each frame."""
    n, frames = 14, 30
    cars = {f"c{k}": (float(rng.uniform(0, 300)), float(rng.uniform(18, 32)), int(rng.integers(0, 3)))
            for k in range(n)}
    w = road(cars, frames=frames)
    sig = driver_signals(w, DRIVER)
    p = DRIVER
    for f in range(0, frames, 7):
        for i in range(n):
            mates = [j for j in range(n) if j != i and w.lane[f, j] == w.lane[f, i]
                     and abs(w.xy[f, j, 0] - w.xy[f, i, 0]) < p.flow_radius]
            around = [j for j in range(n) if j != i and np.hypot(*(w.xy[f, j] - w.xy[f, i])) < p.flow_radius]
            ref = (w.speed[f, i] - np.mean(w.speed[f, mates]) if mates else
                   w.speed[f, i] - np.mean(w.speed[f, around]) if around else np.nan)
            got = sig.dv[f, i]
            assert (np.isnan(ref) and np.isnan(got)) or got == pytest.approx(ref, abs=1e-9)
            ahead = [w.xy[f, j, 0] - w.xy[f, i, 0] for j in range(n) if j != i and w.lane[f, j] == w.lane[f, i]
                     and 0 < w.xy[f, j, 0] - w.xy[f, i, 0] < p.leader_radius]
            ref_h = max(min(ahead) - p.standstill, p.min_gap) / w.speed[f, i] if ahead else np.nan
            got_h = sig.headway[f, i]
            assert (np.isnan(ref_h) and np.isnan(got_h)) or got_h == pytest.approx(ref_h, abs=1e-9)


def test_score_log_weights_windows_by_confidence():
    w = road(platoons(speeds=(25.0, 25.0), n=6), frames=120)
    rows = np.nonzero(w.present)
    log = TrajectoryLog.from_arrays(w.frames[rows[0]], np.array(w.ids)[rows[1]], w.xy[rows][:, 0], w.xy[rows][:, 1],
                                    w.speed[rows], lane=w.lane[rows], dt=DT)
    s = score_log(log, window_s=5.0, stride_s=1.0)
    per = [cmetric(log.window(first, 50)) for first in range(0, 71, 10)]
    for vid in ("l0c0", "l1c3"):
        c = np.array([p[vid].confidence for p in per])
        z = np.array([p[vid].zeta for p in per])
        assert s[vid].windows == 8 and s[vid].definition == "driver" and s[vid].window_s == 5.0
        assert s[vid].zeta == pytest.approx(float(c @ z / c.sum()), abs=1e-12)
        assert s[vid].confidence == pytest.approx(float(c.mean()), abs=1e-12)


def _messy_window(rng, n=60, frames=50, length=600.0):
    """Random multi-lane traffic with absent frames, lane changes, unknown lanes and two road codes."""
    t = np.arange(frames) * DT
    x0, v = rng.uniform(0, length, n), rng.uniform(15, 33, n)
    lane = np.repeat(rng.integers(0, 3, n)[None], frames, axis=0)
    change = rng.integers(5, frames - 5, n)
    lane = np.where((rng.random(n) < 0.3)[None] & (np.arange(frames)[:, None] >= change[None]),
                    np.clip(lane + 1, 0, 2), lane)
    xy = np.stack([x0[None] + v[None] * t[:, None], LANE_W * lane + rng.normal(0, 0.2, lane.shape)], axis=-1)
    xy[rng.random((frames, n)) < 0.08] = np.nan
    lane = np.where(rng.random(lane.shape) < 0.05, -1, lane)
    road = np.where(xy[..., 0] < length / 2, 0, 1)
    speed = np.repeat(v[None], frames, axis=0) + rng.normal(0, 0.3, (frames, n))
    return TrajectoryWindow(frames=np.arange(frames), ids=[f"v{k}" for k in range(n)], xy=xy, speed=speed,
                            lane=lane, road=road, dt=DT)


def test_compiled_pair_signals_equal_the_numpy_route(rng):
    """The kernels (models/_cmetric_kernels.py) against the KD-tree / bincount numpy route, 1e-9."""
    from cmetric_driver_reference import driver_signals_numpy, window_means_numpy

    from riskgame.models._cmetric_kernels import window_means

    for k in range(4):
        w = _messy_window(rng, length=(1500.0, 600.0, 300.0, 150.0)[k])
        got, ref = driver_signals(w, DRIVER), driver_signals_numpy(w, DRIVER)
        for name in ("weight", "neighbours", "dv", "headway", "closeness", "net_overtakes"):
            a, b = np.asarray(getattr(got, name), float), np.asarray(getattr(ref, name), float)
            assert np.array_equal(np.isnan(a), np.isnan(b)), name
            assert np.allclose(a, b, atol=1e-9, rtol=0, equal_nan=True), name
        assert np.abs(got.net_overtakes).sum() > 0  # the scenes do contain passes
        means = window_means(ref.dv, ref.closeness, ref.weight, ref.neighbours, w.present, 2.0)
        for a, b in zip(means, window_means_numpy(ref, w.present, 2.0)):
            assert np.allclose(a, b, atol=1e-12, rtol=0)
