"""CMetric: centralities against networkx, hand-built driving scenes, edge cases, invariances."""

from __future__ import annotations

import math

import networkx as nx
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from riskgame.models import cmetric as cm
from riskgame.models.cmetric import (STYLES, CMetricParams, centralities, closeness_centrality, cmetric,
                                     degree_centrality, proximity_graphs, score_log)
from riskgame.models.trajectory import TrajectoryLog, TrajectoryWindow

PAPER = CMetricParams(definition="paper")  # this file tests the paper-exact definition

DT = 0.1  # [s]
LANE_W = 3.2  # [m]
TOL = 1e-12


@pytest.fixture
def rng():
    return np.random.default_rng(20200309)


def road(cars: dict, frames: int = 50, dt: float = DT) -> TrajectoryWindow:
    """Straight road along +x. ``cars``: id -> (x0 [m], speed [m/s], lane or lane(t) callable)."""
    t = np.arange(frames) * dt
    ids = list(cars)
    xy = np.zeros((frames, len(ids), 2))
    speed = np.zeros((frames, len(ids)))
    lane = np.zeros((frames, len(ids)), np.int64)
    for k, vid in enumerate(ids):
        x0, v, ln = cars[vid]
        xy[:, k, 0] = x0 + v * t
        speed[:, k] = v
        lane[:, k] = [ln(s) if callable(ln) else ln for s in t]
        xy[:, k, 1] = lane[:, k] * LANE_W
    return TrajectoryWindow(frames=np.arange(frames), ids=ids, xy=xy, speed=speed, lane=lane, dt=dt)


def random_graphs(rng, frames: int, n: int, p: float):
    """[F, n, n] weights (inf = no edge), [F, n] presence and the same graphs in networkx."""
    weights = np.full((frames, n, n), np.inf)
    present = rng.random((frames, n)) < 0.85
    graphs = []
    for f in range(frames):
        g = nx.gnp_random_graph(n, p, seed=int(rng.integers(2**31)))
        g.remove_nodes_from([v for v in list(g) if not present[f, v]])
        for a, b in g.edges:
            w = float(rng.uniform(0.1, 5.0))
            g.edges[a, b]["weight"] = w
            weights[f, a, b] = weights[f, b, a] = w
        graphs.append(g)
    return weights, present, graphs


# --------------------------------------------------------------------------------------------------
# centralities against networkx (an independent implementation)


@pytest.mark.parametrize("hops", [False, True])
@pytest.mark.parametrize("wf_improved", [False, True])
def test_closeness_equals_networkx_on_random_graphs(rng, hops, wf_improved):
    for n, p in ((1, 0.5), (2, 1.0), (7, 0.4), (25, 0.12), (60, 0.05), (60, 0.12)):
        weights, present, graphs = random_graphs(rng, 4, n, p)
        ours = closeness_centrality(weights, present, hops=hops, wf_improved=wf_improved)
        for f, g in enumerate(graphs):
            ref = nx.closeness_centrality(g, distance=None if hops else "weight", wf_improved=wf_improved)
            for v, c in ref.items():
                assert ours[f, v] == pytest.approx(c, abs=TOL, rel=TOL)
            assert np.all(ours[f, ~present[f]] == 0)


def test_closeness_on_components_larger_than_floyd_warshall_batches(rng):
    # connected components of 40..300 vehicles take the Dijkstra path, several per call and one per call
    for n, p in ((40, 0.15), (300, 0.03)):
        weights, present, graphs = random_graphs(rng, 3, n, p)
        sizes = [max(map(len, nx.connected_components(g))) for g in graphs]
        assert max(sizes) > cm.FW_MAX_SIZE
        ours = closeness_centrality(weights, present)
        for f, g in enumerate(graphs):
            for v, c in nx.closeness_centrality(g, distance="weight", wf_improved=False).items():
                assert ours[f, v] == pytest.approx(c, abs=TOL, rel=TOL)


def test_degree_equals_networkx_on_random_graphs(rng):
    weights, present, graphs = random_graphs(rng, 6, 40, 0.1)
    ours = degree_centrality(weights, present)
    for f, g in enumerate(graphs):
        for v, c in nx.degree_centrality(g).items():
            assert ours[f, v] == pytest.approx(c, abs=TOL)


def test_degree_of_a_lone_vehicle_is_zero_not_networkx_one():
    weights = np.full((1, 3, 3), np.inf)
    present = np.array([[True, False, False]])
    assert degree_centrality(weights, present)[0, 0] == 0.0  # networkx's convention would say 1


def test_asymmetric_weights_are_rejected():
    w = np.full((1, 2, 2), np.inf)
    w[0, 0, 1] = 1.0
    with pytest.raises(ValueError, match="symmetric"):
        closeness_centrality(w)


def test_proximity_graph_is_every_pair_closer_than_mu(rng):
    xy = rng.uniform(0, 60, (8, 30, 2))
    xy[rng.random((8, 30)) < 0.2] = np.nan
    g = proximity_graphs(xy, 12.0)
    d = np.linalg.norm(xy[:, :, None] - xy[:, None], axis=-1)
    f, i, j = np.nonzero(np.triu(d < 12.0, 1))  # NaN compares False: absent vehicles have no edges
    assert sorted(zip(g.frame, g.i, g.j)) == sorted(zip(f, i, j))
    assert np.allclose(g.length, np.linalg.norm(xy[g.frame, g.i] - xy[g.frame, g.j], axis=-1), rtol=1e-12)


def test_proximity_graph_on_real_coordinates_has_no_edges_across_frames():
    # far from the origin (SUMO networks are offset) and the same place in every frame
    xy = np.tile(np.array([[1.0e5, 2.0e4], [1.0e5 + 5.0, 2.0e4]]), (4, 1, 1))
    g = proximity_graphs(xy, 10.0)
    assert sorted(g.frame.tolist()) == [0, 1, 2, 3]
    assert np.allclose(g.length, 5.0)


# --------------------------------------------------------------------------------------------------
# distinct neighbours caught up with


def test_distinct_neighbours_count_cars_caught_up_with_not_cars_that_overtake():
    # a fast car passes three slower ones in the next lane; "ahead" counts only what it caught up with
    w = road({"fast": (-30.0, 30.0, 1), "s0": (0.0, 20.0, 0), "s1": (15.0, 20.0, 0), "s2": (30.0, 20.0, 0)},
             frames=60)
    k = {mode: centralities(w, CMetricParams(definition="paper", degree_mode=mode)).distinct for mode in ("ahead", "all")}
    col = {vid: n for n, vid in enumerate(w.ids)}
    assert k["ahead"][-1, col["fast"]] == 3
    assert np.all(np.diff(k["ahead"][:, col["fast"]]) >= 0)
    assert k["ahead"][:, col["s0"]].tolist() == [1] * 60  # s1, 15 m ahead from the start
    assert k["all"][-1, col["s0"]] == 2  # the authors' count adds the fast car that overtook s0


def _distinct_reference(w: TrajectoryWindow, params: CMetricParams) -> np.ndarray:
    """K_i(t) straight from the definition, with Python sets."""
    F, V = w.present.shape
    K = np.zeros((F, V), np.int64)
    for i in range(V):
        met, caught = set(), 0
        for f in range(F):
            if not w.present[f, i]:
                met, caught = set(), 0
                continue
            back = w.xy[f, i] - w.xy[f - 1, i] if f > 0 and w.present[f - 1, i] else None
            fwd = w.xy[f + 1, i] - w.xy[f, i] if f + 1 < F and w.present[f + 1, i] else None
            vel = [d / DT for d in (back, fwd) if d is not None]
            vel = sum(vel) / len(vel) if vel else None
            for j in range(V):
                near = j != i and w.present[f, j] and np.linalg.norm(w.xy[f, j] - w.xy[f, i]) < params.mu
                if near and j not in met:
                    met.add(j)
                    ahead = vel is not None and np.linalg.norm(vel) >= params.min_direction_speed and \
                        float(np.dot(w.xy[f, j] - w.xy[f, i], vel)) > 0
                    caught += params.degree_mode == "all" or ahead
            K[f, i] = caught
    return K


@pytest.mark.parametrize("mode", ["ahead", "all"])
def test_distinct_neighbours_equal_a_direct_count(rng, mode):
    params = CMetricParams(definition="paper", degree_mode=mode)
    for _ in range(3):
        w = _scene(rng, n=12, frames=40)
        xy = np.array(w.xy)
        xy[rng.random(xy.shape[:2]) < 0.1] = np.nan  # gaps: the count restarts
        xy[5:9, 0] = xy[5, 0]  # vehicle 0 stands still: it has no direction
        w = TrajectoryWindow(frames=w.frames, ids=w.ids, xy=xy, speed=w.speed, lane=w.lane, dt=DT)
        assert np.array_equal(centralities(w, params).distinct, _distinct_reference(w, params))


def test_distinct_neighbours_restart_when_a_vehicle_reenters():
    w = road({"a": (0.0, 25.0, 0), "b": (10.0, 25.0, 0)}, frames=30)
    xy = np.array(w.xy)
    xy[10:15, 0] = np.nan  # a leaves for 5 frames
    w = TrajectoryWindow(frames=w.frames, ids=w.ids, xy=xy, speed=w.speed, lane=w.lane, dt=DT)
    k = centralities(w).distinct[:, 0]
    assert k[:10].tolist() == [1] * 10 and k[10:15].tolist() == [0] * 5 and k[15:].tolist() == [1] * 15


# --------------------------------------------------------------------------------------------------
# driving scenes


def test_overtaking_several_slower_cars_scores_higher_than_cruising_in_lane():
    slow = {f"slow{k}": (25.0 * k, 22.0, 0) for k in range(6)}
    scores = cmetric(road({**slow, "overtaker": (-20.0, 32.0, 1), "cruiser": (-60.0, 22.0, 2)}), PAPER)
    z = {vid: s.zeta for vid, s in scores.items()}
    assert z["overtaker"] > 5.5
    assert z["overtaker"] > max(z[v] for v in z if v != "overtaker") + 2.0
    assert z["cruiser"] == pytest.approx(3.0)
    assert scores["overtaker"].parts["overtaking"].score > 0.1
    assert scores["overtaker"].parts["overspeeding"].score > 0.3


def test_in_a_noisy_flow_the_faster_car_scores_higher_and_the_slower_one_lowest(rng):
    # relative motion is symmetric; the speed gate and "ahead" make the faster car the aggressive one.
    # `pytest -s -k noisy_flow` prints the percentiles quoted in docs/cmetric.md
    z = {"fast": [], "slow": [], "flow": []}
    for _ in range(20):
        cars = {f"f{k}": (float(rng.uniform(-150, 150)), 25.0 + float(rng.normal(0, 0.5)), k % 3) for k in range(16)}
        cars["fast"] = (float(rng.uniform(-60, -20)), 31.0, 1)
        cars["slow"] = (float(rng.uniform(20, 60)), 19.0, 1)
        w = road(cars)
        xy = np.array(w.xy)
        xy[..., 0] += np.cumsum(rng.normal(0, 0.03, xy.shape[:2]), axis=0)  # speed noise
        scores = cmetric(TrajectoryWindow(frames=w.frames, ids=w.ids, xy=xy, speed=w.speed, lane=w.lane, dt=DT), PAPER)
        z["fast"].append(scores["fast"].zeta)
        z["slow"].append(scores["slow"].zeta)
        z["flow"] += [scores[f"f{k}"].zeta for k in range(16)]
    for name, values in z.items():
        print(name, "zeta 10/50/90 %:", np.round(np.percentile(values, [10, 50, 90]), 2))
    assert np.allclose(z["slow"], 3.0)
    assert np.median(z["flow"]) == pytest.approx(3.0)
    assert np.median(z["fast"]) > 4.0 and np.median(z["fast"]) > np.percentile(z["flow"], 90)


def test_weaving_scores_higher_than_a_steady_car():
    weave = lambda t: (1, 0, 1, 0, 1)[min(int(t / 1.0), 4)]  # noqa: E731  a lane change every second
    flow = {f"c{k}": (30.0 * k, 25.0, k % 2) for k in range(5)}
    scores = cmetric(road({**flow, "weaver": (40.0, 27.0, weave), "steady": (-30.0, 25.0, 1)}), PAPER)
    assert scores["weaver"].zeta > scores["steady"].zeta + 2.0
    assert scores["weaver"].parts["weaving"].likelihood > 0.9  # three reversals
    assert scores["weaver"].parts["sudden_lane_change"].likelihood > 0.9
    assert scores["steady"].zeta == pytest.approx(3.0)


def test_lane_index_change_at_an_edge_boundary_is_not_a_lane_change():
    w = road({"a": (0.0, 25.0, lambda t: 0 if t < 2.0 else 1), "b": (8.0, 25.0, 1)})
    road_code = np.where(np.arange(50)[:, None] < 20, 0, 1) * np.ones((1, 2), np.int64)  # new edge at 2 s
    renumbered = TrajectoryWindow(frames=w.frames, ids=w.ids, xy=w.xy, speed=w.speed, lane=w.lane, road=road_code,
                                  dt=DT)
    assert cmetric(w, PAPER)["a"].parts["sudden_lane_change"].likelihood > 0.5
    assert cmetric(renumbered, PAPER)["a"].parts["sudden_lane_change"].likelihood == 0.0


def test_a_lone_car_scores_the_minimum():
    weave = lambda t: int(t) % 2  # noqa: E731  even weaving alone: no neighbour is disturbed
    for w in (road({"lone": (0.0, 30.0, 0)}), road({"lone": (0.0, 30.0, weave)})):
        score = cmetric(w, PAPER)["lone"]
        assert score.enough_history and score.frames == 50
        assert score.zeta == pytest.approx(3.0)
        assert set(score.parts) == set(STYLES)


def test_entering_and_leaving_vehicles_are_scored_on_their_own_frames():
    w = road({"a": (0.0, 25.0, 0), "enters": (-15.0, 30.0, 1), "leaves": (20.0, 25.0, 1), "glimpse": (5.0, 25.0, 2)})
    xy = np.array(w.xy)
    xy[:20, 1] = np.nan  # enters at frame 20
    xy[35:, 2] = np.nan  # leaves after frame 34
    xy[:45, 3] = np.nan  # seen for 5 frames only
    w = TrajectoryWindow(frames=w.frames, ids=w.ids, xy=xy, speed=w.speed, lane=w.lane, dt=DT)
    scores = cmetric(w, PAPER)
    assert scores["enters"].frames == 30 and scores["leaves"].frames == 35
    assert not scores["glimpse"].enough_history and scores["glimpse"].zeta is None and scores["glimpse"].frames == 5
    for vid in ("a", "enters", "leaves"):
        assert scores[vid].enough_history and 3.0 <= scores[vid].zeta <= 8.0
    # a vehicle's score depends only on the frames of its run
    later = TrajectoryWindow(frames=w.frames[20:], ids=w.ids, xy=xy[20:], speed=w.speed[20:], lane=w.lane[20:], dt=DT)
    assert cmetric(later, PAPER)["enters"].zeta == pytest.approx(scores["enters"].zeta, abs=1e-12)


def test_a_vehicle_with_a_gap_is_scored_on_its_longest_run():
    w = road({"a": (0.0, 25.0, 0), "b": (10.0, 27.0, 1)})
    xy = np.array(w.xy)
    xy[18:21, 0] = np.nan
    w = TrajectoryWindow(frames=w.frames, ids=w.ids, xy=xy, speed=w.speed, lane=w.lane, dt=DT)
    assert cmetric(w, PAPER)["a"].frames == 29


def test_a_window_shorter_than_the_filter_is_not_enough_history():
    w = road({"a": (0.0, 25.0, 0), "b": (10.0, 27.0, 1)}, frames=10)
    assert CMetricParams().window_frames(DT) > 10
    scores = cmetric(w, PAPER)
    assert [s.enough_history for s in scores.values()] == [False, False]
    assert all(s.zeta is None and s.frames == 10 and not s.parts for s in scores.values())


def test_an_empty_window():
    w = TrajectoryWindow(frames=np.arange(5), ids=(), xy=np.zeros((5, 0, 2)), speed=np.zeros((5, 0)),
                         lane=np.zeros((5, 0), np.int64))
    assert cmetric(w, PAPER) == {}


# --------------------------------------------------------------------------------------------------
# invariances and bounds


def _scene(rng, n=14, frames=50):
    cars = {f"v{k}": (float(rng.uniform(-80, 80)), float(rng.uniform(18, 32)),
                      (lambda t, k=k: (k + int(t / 1.7)) % 3) if k % 4 == 0 else k % 3) for k in range(n)}
    return road(cars, frames=frames)


def test_rigid_motion_and_relabelling_do_not_change_zeta(rng):
    w = _scene(rng)
    base = {vid: s.zeta for vid, s in cmetric(w, PAPER).items()}
    a = 0.7
    rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    moved = TrajectoryWindow(frames=w.frames + 1000, ids=w.ids, xy=w.xy @ rot.T + np.array([3.0e4, -1.2e4]),
                             speed=w.speed, lane=w.lane, dt=DT)
    perm = rng.permutation(w.n_vehicles)
    shuffled = TrajectoryWindow(frames=w.frames, ids=[w.ids[k] for k in perm], xy=w.xy[:, perm], speed=w.speed[:, perm],
                                lane=w.lane[:, perm], dt=DT)
    for other in (moved, shuffled):
        for vid, s in cmetric(other, PAPER).items():
            assert s.zeta == pytest.approx(base[vid], abs=1e-9)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), frames=st.integers(1, 70), n=st.integers(1, 25),
       mu=st.floats(3.0, 60.0), absent=st.floats(0.0, 0.5))
def test_zeta_is_in_range_and_parts_in_unit_interval(seed, frames, n, mu, absent):
    rng = np.random.default_rng(seed)
    xy = np.cumsum(rng.normal(0, 1.5, (frames, n, 2)), axis=0) + rng.uniform(-50, 50, (1, n, 2))
    xy[rng.random((frames, n)) < absent] = np.nan
    w = TrajectoryWindow(frames=np.arange(frames), ids=[str(k) for k in range(n)], xy=xy,
                         speed=rng.uniform(0, 35, (frames, n)), lane=rng.integers(-1, 4, (frames, n)), dt=DT)
    params = CMetricParams(definition="paper", mu=mu)
    for s in cmetric(w, params).values():
        assert s.enough_history == (s.frames >= params.window_frames(DT))
        if s.enough_history:
            assert 3.0 <= s.zeta <= 8.0  # closed: saturation reaches 8.0 in floating point
            for part in s.parts.values():
                assert 0.0 <= part.likelihood <= 1.0 and 0.0 <= part.intensity <= 1.0
        else:
            assert s.zeta is None


# --------------------------------------------------------------------------------------------------
# sliding windows over a log


def test_score_log_is_the_mean_over_sliding_windows(rng):
    w = _scene(rng, n=8, frames=120)
    rows = np.nonzero(w.present)
    log = TrajectoryLog.from_arrays(w.frames[rows[0]], np.array(w.ids)[rows[1]], w.xy[rows][:, 0], w.xy[rows][:, 1],
                                    w.speed[rows], lane=w.lane[rows], dt=DT)
    scores = score_log(log, PAPER, window_s=5.0, stride_s=1.0)
    starts = range(0, 120 - 50 + 1, 10)
    assert len(starts) == 8
    per_window = [cmetric(log.window(s, 50), PAPER) for s in starts]
    for vid in w.ids:
        zs = [p[vid].zeta for p in per_window if vid in p and p[vid].enough_history]
        assert scores[vid].windows == len(zs) == 8
        assert scores[vid].zeta == pytest.approx(np.mean(zs), abs=1e-12)
        lik = [p[vid].parts["weaving"].likelihood for p in per_window]
        assert scores[vid].parts["weaving"].likelihood == pytest.approx(np.mean(lik), abs=1e-12)


def test_score_log_shorter_than_a_window_and_never_long_enough():
    log = TrajectoryLog.from_arrays(np.arange(30), ["a"] * 30, np.arange(30.0), np.zeros(30), np.full(30, 10.0))
    assert score_log(log, PAPER)["a"].windows == 1  # one (short) window of 3 s
    short = TrajectoryLog.from_arrays(np.arange(8), ["a"] * 8, np.arange(8.0), np.zeros(8), np.full(8, 10.0))
    s = score_log(short, PAPER)["a"]
    assert s.windows == 0 and s.zeta is None and not s.parts


# --------------------------------------------------------------------------------------------------
# parameters


def test_params_reject_unknown_keys_and_bad_values():
    assert CMetricParams.from_mapping({"mu": 25.0}).mu == 25.0
    with pytest.raises(ValueError, match="unknown CMetric parameter.*radiuss"):
        CMetricParams.from_mapping({"radiuss": 25.0})
    for bad in ({"mu": 0.0}, {"distance": "manhattan"}, {"degree_mode": "some"}, {"polyorder": 1},
                {"zeta_max": 2.0}, {"definition": "lane"}, {"radius": -1.0}, {"k_nearest": 0},
                {"min_confidence": 1.5}):
        with pytest.raises(ValueError):
            CMetricParams(**bad)


def test_window_frames_is_odd_and_longer_than_the_polynomial():
    p = CMetricParams()
    assert p.window_frames(0.1) == 15 and p.window_frames(0.04) == 39 and p.window_frames(1.0) == 5
