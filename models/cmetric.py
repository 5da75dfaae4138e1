r"""CMetric: a driving-behaviour measure from centrality functions (Chandra et al., IROS 2020).

A window of trajectories (default 5 s at 10 Hz) of all vehicles around the scored ones gives each
vehicle a scalar ``zeta`` in ``[3, 8]`` (higher = more aggressive) and its parts: the likelihood and
intensity of four driving styles. The full rationale, and what is taken from the paper versus chosen
here, is in ``docs/cmetric.md``.

Two definitions (``CMetricParams.definition``): ``"driver"``, the default, is defined in
``models/cmetric_driver.py`` (local graphs, indicators against the own lane, an edge weight and a
confidence); ``"paper"``, the CMetric paper's construction kept exactly for comparison, is the one
below: this docstring is its exact definition. ``score_log`` (end of this module) is the one
estimator over a log for both, online and offline.

Definition
----------
Notation: frames ``t`` of period ``dt``; ``p_i(t)`` position [m], ``v_i(t)`` speed [m/s],
``l_i(t)`` lane index of vehicle ``i``; ``mu`` the proximity radius [m].

1. Proximity graph (Chandra et al.'s "dynamic geometric graph"). Per frame ``t`` the
   undirected graph ``G_t`` on the vehicles present, with an edge ``(i, j)`` iff
   ``|p_i(t) - p_j(t)| < mu``, weighted by that Euclidean length (floored at 1 mm).
   ``N_i(t)`` = neighbours of ``i`` in ``G_t``.

2. Closeness centrality (Chandra et al.'s closeness, on graph distances)::

       c_i(t) = (r_i(t) - 1) / sum_{j in R_i(t)} delta_t(i, j)        (0 if r_i(t) = 1)

   ``delta_t`` the shortest-path distance in ``G_t`` (sum of edge lengths [m]; ``distance="hops"``
   counts edges instead), ``R_i(t)`` the vehicles reachable from ``i`` (``r_i`` of them, with ``i``).
   This is networkx's ``closeness_centrality(G_t, distance="weight", wf_improved=False)``. It is
   used dimensionless, ``C_i = mu * c_i`` (closeness in units of ``1/mu``).

3. Degree centrality, as distinct neighbours caught up with (Chandra et al.'s degree; the authors'
   code counts the distinct neighbours a vehicle has had up to frame ``t``)::

       K_i(t) = | { j : s_ij = min {s in [t0_i(t), t] : j in N_i(s)} exists, and j is ahead of i at s_ij } |

   ``t0_i(t)`` the first frame of the run of consecutive frames in which ``i`` is present that
   contains ``t`` (the count restarts when a vehicle re-enters); ``s_ij`` the frame ``i`` first met
   ``j`` in that run. "``j`` ahead of ``i``" is ``(p_j - p_i) . w_i > 0`` with ``w_i`` the
   displacement velocity of ``i`` (central difference of positions), and is false when
   ``|w_i| < min_direction_speed``: a neighbour that comes from behind (overtakes ``i``) is never
   counted for ``i``. ``degree_mode="all"`` drops the "ahead" condition (the authors' count: any
   distinct neighbour).

4. Smoothing and derivatives. Each vehicle is scored on its longest run of ``n`` consecutive present
   frames. ``C_i`` and ``K_i`` are differentiated on that run with a Savitzky-Golay filter
   (``scipy.signal.savgol_filter``, window ``w = smooth_s / dt`` frames made odd, polynomial order
   ``polyorder``, ``mode="interp"``): ``C'``, ``C''`` [1/s, 1/s^2], ``K'`` [vehicles/s]. A run shorter
   than ``w`` frames is "not enough history": no score (``enough_history=False``, ``zeta=None``).

5. Styles: likelihood ``L`` in [0, 1] and intensity ``I`` in [0, 1]; ``sat(x, ref) = 1 - exp(-x/ref)``;
   ``mean_A`` a mean over the frames of the set ``A`` (0 if ``A`` is empty); ``vbar_i(t)`` the mean
   speed of ``N_i(t)``; ``eps_c = closeness_rate_eps``, ``eps_k = degree_rate_eps``.

   ============== ==================================================== ==========================================
   style          likelihood L                                         intensity I
   ============== ==================================================== ==========================================
   overspeeding   ``|O| / n``, ``O = {t: C'(t) > eps_c, v_i > vbar_i}`` ``sat(mean_O C', closeness_rate_ref)``
   overtaking     ``|T| / n``, ``T = {t: K'(t) > eps_k}``              ``sat(mean_T K', degree_rate_ref)``
   sudden lane    ``sat(m, lane_changes_ref)``, ``m`` lane changes      ``sat(mean over changes of max |C''| within
   change                                                               +- lane_change_window_s, closeness_accel_ref)``
   weaving        ``sat(q, reversals_ref)``, ``q`` lane changes in the  ``sat(z, flip_rate_ref)``, ``z`` sign
                  direction opposite to the previous one                changes of ``C'`` per second (``|C'| <=
                                                                        eps_c`` counts as no sign)
   ============== ==================================================== ==========================================

   A lane change is a frame whose lane index differs from the last known one on the same road
   (``TrajectoryWindow.road``); its direction is the sign of the index difference.

6. CMetric (probabilistic OR of the styles, mapped onto the paper's range)::

       P_s  = L_s * I_s
       zeta = zeta_min + (zeta_max - zeta_min) * (1 - prod_s (1 - P_s))        in [zeta_min, zeta_max]

   with ``zeta_min = 3``, ``zeta_max = 8`` (the range of zeta in Chandra et al., ICRA 2022, Fig. 3a).
   A vehicle that expresses none of the styles (alone, or cruising with the flow) scores 3.

Implementation: all frames' graphs are one edge list (one KD-tree over all frames, each shifted along
x past the others, finds every pair closer than ``mu`` in every frame at once); shortest paths run
per connected component: batched Floyd-Warshall on components of up to 32 vehicles, scipy's
Dijkstra on larger ones. No per-frame Python graph objects.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from types import MappingProxyType
from functools import lru_cache
from typing import Mapping, NamedTuple

import numpy as np
from scipy import sparse
from scipy.ndimage import maximum_filter1d
from scipy.signal import savgol_filter
from scipy.sparse.csgraph import connected_components, dijkstra
from scipy.spatial import cKDTree

from .trajectory import TrajectoryLog, TrajectoryWindow

__all__ = [
    "STYLES", "DEFINITIONS", "NOT_ENOUGH_CONTEXT", "window_frames_of", "CMetricParams", "StylePart", "CMetricScore",
    "WindowedScore", "ProximityGraphs",
    "Centralities", "TrajectoryWindow", "proximity_graphs", "closeness_centrality", "degree_centrality",
    "centralities", "score_centralities", "cmetric", "score_log",
]

STYLES = ("overspeeding", "overtaking", "sudden_lane_change", "weaving")
DEFINITIONS = ("driver", "paper")  # "driver": models/cmetric_driver.py (default); "paper": steps 1-6 below

MIN_EDGE_LENGTH = 1e-3  # [m] coincident vehicles (a collision) are treated as 1 mm apart
FW_MAX_SIZE = 32  # components up to this size: batched Floyd-Warshall; larger: Dijkstra
_FW_BUCKETS = ((3, 4), (5, 8), (9, 16), (17, FW_MAX_SIZE))  # component sizes batched together
DIJKSTRA_BATCH = 512  # max vehicles per Dijkstra call (its output is dense: batch x batch)


@dataclass(frozen=True)
class CMetricParams:
    """Parameters of CMetric; see the module docstring for where each enters."""

    definition: str = "driver"  # "driver" (models/cmetric_driver.py, the default) | "paper" (this module's steps 1-6)
    mu: float = 20.0  # [m] paper definition: proximity radius, edge when two vehicles are closer than mu
    distance: str = "euclidean"  # graph distance for closeness: "euclidean" (edge lengths) | "hops"
    degree_mode: str = "ahead"  # distinct neighbours counted: "ahead" (caught up with) | "all" (authors)
    smooth_s: float = 1.5  # [s] Savitzky-Golay window (rounded to an odd number of frames)
    polyorder: int = 3  # Savitzky-Golay polynomial order (>= 2: the second derivative is used)
    closeness_rate_eps: float = 0.2  # [1/s] |C'| below this is "flat" (overspeeding, weaving)
    degree_rate_eps: float = 0.05  # [vehicles/s] K' above this is "catching up" (overtaking)
    closeness_rate_ref: float = 2.0  # [1/s] overspeeding intensity saturation scale
    degree_rate_ref: float = 1.0  # [vehicles/s] overtaking intensity saturation scale
    closeness_accel_ref: float = 2.0  # [1/s^2] sudden-lane-change intensity saturation scale
    flip_rate_ref: float = 0.5  # [1/s] weaving intensity saturation scale
    lane_changes_ref: float = 1.0  # [-] lane changes in a window for likelihood 1 - 1/e
    reversals_ref: float = 1.0  # [-] direction reversals in a window for likelihood 1 - 1/e
    lane_change_window_s: float = 1.0  # [s] half-width around a lane change for the max |C''|
    min_direction_speed: float = 0.5  # [m/s] below it a vehicle has no direction: nothing is "ahead"
    zeta_min: float = 3.0  # [-] zeta of a vehicle expressing no style
    zeta_max: float = 8.0  # [-] zeta with every style at full likelihood and intensity
    # driver definition (models/cmetric_driver.py)
    radius: float = 50.0  # [m] local graph: neighbours closer than this (at most k_nearest of them)
    k_nearest: int = 8  # [-] local graph: at most this many nearest neighbours
    flow_radius: float = 125.0  # [m] lane mates: same lane, at most this far ahead or behind
    leader_radius: float = 250.0  # [m] lane leader: the nearest vehicle ahead in the own lane, at most this far
    lane_width: float = 3.6  # [m] same lane by lateral offset < lane_width / 2 where lane indices are not comparable
    direction_s: float = 1.0  # [s] half-span of the displacement giving the direction of travel
    speed_eps: float = 1.0  # [m/s] a pass counts as an overtake when this much faster than the own lane
    pass_band: float = 5.0  # [m] passes are sign changes of the longitudinal offset within +-pass_band
    closeness_cap: float = 3.0  # [1/s] closeness to the leader capped at 1 / (this) s of time gap
    standstill: float = 7.0  # [m] centre distance of two stopped cars (length + minimum gap), off the time gap
    min_gap: float = 0.5  # [m] floor of the bumper gap beyond the standstill distance in the time gap
    w_speed: float = 1.0  # [s/m] weight of the speed against the own lane
    w_closeness: float = 4.0  # [s] weight of the closeness to the lane leader, against the lane's
    w_overtake: float = 6.0  # [-] weight of one net overtake
    w_lane_change: float = 0.3  # [-] weight of one lane change
    w_reversal: float = 10.0  # [-] weight of one direction reversal (weaving)
    w_cut_in: float = 2.0  # [1/s] weight of the cut-in tightness (time gap short of cut_in_gap accepted at a lane change)
    cut_in_gap: float = 4.0  # [s] time gap to the new lane leader at or above which a lane change is not a cut-in
    s_center: float = 0.3  # [-] weighted sum mapped to the middle of [zeta_min, zeta_max]
    s_scale: float = 1.0  # [-] logistic scale of the weighted sum
    min_neighbours: int = 2  # [-] neighbours in the local graph for full context in a frame
    min_confidence: float = 0.5  # [-] below this confidence the planner says "not enough context" (theta 0)

    def __post_init__(self):
        positive = ("mu", "smooth_s", "closeness_rate_eps", "degree_rate_eps", "closeness_rate_ref",
                    "degree_rate_ref", "closeness_accel_ref", "flip_rate_ref", "lane_changes_ref",
                    "reversals_ref", "lane_change_window_s")
        for name in positive:
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"CMetricParams.{name} must be a positive number, got {value!r}")
        if self.min_direction_speed < 0:
            raise ValueError("CMetricParams.min_direction_speed must be >= 0")
        if self.distance not in ("euclidean", "hops"):
            raise ValueError(f"CMetricParams.distance must be 'euclidean' or 'hops', got {self.distance!r}")
        if self.degree_mode not in ("ahead", "all"):
            raise ValueError(f"CMetricParams.degree_mode must be 'ahead' or 'all', got {self.degree_mode!r}")
        if int(self.polyorder) != self.polyorder or self.polyorder < 2:
            raise ValueError("CMetricParams.polyorder must be an integer >= 2")
        if not self.zeta_max > self.zeta_min:
            raise ValueError("CMetricParams.zeta_max must exceed zeta_min")
        if self.definition not in DEFINITIONS:
            raise ValueError(f"CMetricParams.definition must be one of {', '.join(DEFINITIONS)}, "
                             f"got {self.definition!r}")
        for name in ("radius", "flow_radius", "lane_width", "direction_s", "s_scale", "closeness_cap", "min_gap",
                     "pass_band", "cut_in_gap", "leader_radius"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"CMetricParams.{name} must be a positive number, got {value!r}")
        for name in ("k_nearest", "min_neighbours"):
            if int(getattr(self, name)) != getattr(self, name) or getattr(self, name) < 1:
                raise ValueError(f"CMetricParams.{name} must be an integer >= 1")
        if not 0.0 <= self.min_confidence <= 1.0:
            raise ValueError("CMetricParams.min_confidence must be in [0, 1]")

    @property
    def local_radius(self) -> float:
        """[m] the radius of the chosen definition's graph: ``radius`` (driver) or ``mu`` (paper)."""
        return self.radius if self.definition == "driver" else self.mu

    @classmethod
    def from_mapping(cls, values: Mapping) -> "CMetricParams":
        """Parameters from a config mapping; unknown keys are an error (not silently ignored)."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"unknown CMetric parameter(s): {', '.join(unknown)} (known: {', '.join(sorted(known))})")
        return cls(**dict(values))

    def window_frames(self, dt: float) -> int:
        """Savitzky-Golay window length [frames]: ``smooth_s / dt`` rounded, made odd, > polyorder."""
        w = max(int(round(self.smooth_s / dt)), self.polyorder + 1)
        return w + 1 if w % 2 == 0 else w


class StylePart(NamedTuple):
    """Likelihood and intensity of one driving style, both in [0, 1]."""

    likelihood: float
    intensity: float

    @property
    def score(self) -> float:
        """``P_s = likelihood * intensity`` (module docstring, step 6)."""
        return self.likelihood * self.intensity

    def to_json(self) -> dict:
        return {"likelihood": self.likelihood, "intensity": self.intensity}


def _parts_json(parts: Mapping[str, StylePart]) -> dict:
    return {name: part.to_json() for name, part in parts.items()}


@dataclass(frozen=True)
class CMetricScore:
    """CMetric of one vehicle in one window.

    ``zeta`` is None and ``parts`` empty when ``enough_history`` is False (the vehicle's longest
    present run is shorter than the smoothing filter). ``frames`` is the length of that run.
    ``confidence`` in [0, 1] says how much context the score rests on (driver definition: frames,
    observed neighbourhood, neighbours; paper definition: frames and neighbours).
    ``parts`` are the paper definition's style likelihoods and intensities; ``indicators`` the
    driver definition's per-style indicators (``models.cmetric_driver.INDICATORS``).
    """

    zeta: float | None
    parts: Mapping[str, StylePart]
    enough_history: bool
    frames: int
    confidence: float = 0.0
    definition: str = "paper"
    indicators: Mapping[str, float] = field(default_factory=dict)

    def to_json(self) -> dict:
        return {"cmetric": self.zeta, "parts": _parts_json(self.parts), "enough_history": self.enough_history,
                "frames": self.frames, "confidence": self.confidence, "definition": self.definition,
                "indicators": dict(self.indicators)}


@dataclass(frozen=True)
class WindowedScore:
    """CMetric of one vehicle over a log: the aggregate of the sliding windows in which it had enough history.

    ``zeta`` is None and ``parts`` empty when ``windows == 0``. Aggregation (``score_log``): the
    driver definition takes the confidence-weighted mean over the windows (the plain mean when all
    confidences are 0), the paper definition the plain mean; ``confidence`` is the mean window
    confidence. ``window_s``, ``stride_s`` and ``definition`` say how the score was made.
    """

    zeta: float | None
    parts: Mapping[str, StylePart]
    windows: int
    confidence: float = 0.0
    definition: str = "paper"
    window_s: float = 5.0
    stride_s: float = 1.0
    indicators: Mapping[str, float] = field(default_factory=dict)

    def to_json(self) -> dict:
        return {"cmetric": self.zeta, "parts": _parts_json(self.parts), "windows": self.windows,
                "confidence": self.confidence, "definition": self.definition, "window_s": self.window_s,
                "stride_s": self.stride_s, "indicators": dict(self.indicators)}


NOT_ENOUGH_CONTEXT = "neutral (not enough context)"  # class of an estimate below CMetricParams.min_confidence


def window_frames_of(window_s: float, dt: float) -> int:
    """Frames of a ``window_s`` window at period ``dt`` (at least 1): the one rounding every path uses."""
    return max(int(round(window_s / dt)), 1)


_NO_PARTS: Mapping[str, StylePart] = MappingProxyType({})


# --------------------------------------------------------------------------------------------------
# Graph stage


@dataclass(frozen=True)
class ProximityGraphs:
    """The proximity graphs of all frames of a window as one undirected edge list.

    Attributes
    ----------
    present : [F, V] bool
        Nodes of each frame's graph.
    frame, i, j : [E] int64
        Edge ``e`` joins vehicles ``i[e] < j[e]`` in frame ``frame[e]``.
    length : [E] float64
        Edge weight [m] (Euclidean length, or any positive weight for :func:`closeness_centrality`).
    """

    present: np.ndarray
    frame: np.ndarray
    i: np.ndarray
    j: np.ndarray
    length: np.ndarray

    @property
    def shape(self) -> tuple[int, int]:
        return self.present.shape


def proximity_graphs(xy: np.ndarray, mu: float) -> ProximityGraphs:
    """Per-frame proximity graphs: an edge when two present vehicles are closer than ``mu``.

    Parameters
    ----------
    xy : [F, V, 2] float
        Positions [m], NaN where absent.
    mu : float
        Radius [m].
    """
    xy = np.asarray(xy, dtype=np.float64)
    if xy.ndim != 3 or xy.shape[-1] != 2:
        raise ValueError(f"xy must have shape [F, V, 2], got {xy.shape}")
    F, V, _ = xy.shape
    present = np.isfinite(xy).all(axis=-1)
    nodes = np.flatnonzero(present.ravel())
    empty = np.zeros(0, np.int64)
    if nodes.size < 2:
        return ProximityGraphs(present, empty, empty, empty, np.zeros(0))
    pts = xy.reshape(-1, 2)[nodes]
    # all frames in one 2-D tree: frame k shifted by k * (x extent + 4 mu) along x, so no pair
    # spans two frames; lengths are then taken from the unshifted positions
    shift = (nodes // V) * (np.ptp(pts[:, 0]) + 4.0 * mu)
    pairs = cKDTree(np.column_stack([pts[:, 0] + shift, pts[:, 1]]), balanced_tree=False).query_pairs(
        mu, output_type="ndarray")
    if pairs.size == 0:
        return ProximityGraphs(present, empty, empty, empty, np.zeros(0))
    a, b = nodes[pairs[:, 0]], nodes[pairs[:, 1]]  # a < b, same frame, so vehicle(a) < vehicle(b)
    d = pts[pairs[:, 0]] - pts[pairs[:, 1]]
    length = np.hypot(d[:, 0], d[:, 1])
    keep = length < mu  # query_pairs includes distance == mu; the edge rule is strict
    a, b, length = a[keep], b[keep], length[keep]
    return ProximityGraphs(present, a // V, a % V, b % V, np.maximum(length, MIN_EDGE_LENGTH))


def _graphs_from_weights(weights: np.ndarray, present: np.ndarray | None) -> ProximityGraphs:
    w = np.asarray(weights, dtype=np.float64)
    if w.ndim != 3 or w.shape[1] != w.shape[2]:
        raise ValueError(f"weights must have shape [F, V, V], got {w.shape}")
    F, V, _ = w.shape
    present = np.ones((F, V), bool) if present is None else np.asarray(present, bool)
    if present.shape != (F, V):
        raise ValueError(f"present must have shape [F, V] = {(F, V)}, got {present.shape}")
    edge = np.isfinite(w) & ~np.eye(V, dtype=bool)[None]
    if not np.array_equal(edge, edge.transpose(0, 2, 1)) or not np.array_equal(
            np.where(edge, w, 0), np.where(edge, w, 0).transpose(0, 2, 1)):
        raise ValueError("weights must be symmetric (undirected graphs)")
    if np.any(edge & ~(present[:, :, None] & present[:, None, :])):
        raise ValueError("an edge touches a vehicle that is not present")
    f, i, j = np.nonzero(np.triu(edge, 1))
    length = w[f, i, j]
    if np.any(length <= 0):
        raise ValueError("edge weights must be positive")
    return ProximityGraphs(present, f, i, j, length)


def _component_distance_sums(n_nodes: int, u: np.ndarray, v: np.ndarray, w: np.ndarray):
    """Per node: size of its connected component and the sum of shortest-path distances within it.

    ``u, v, w`` [E]: undirected edges between node indices with positive weights.
    """
    if n_nodes == 0:
        return np.zeros(0, np.int64), np.zeros(0)
    graph = sparse.csr_matrix((w, (u, v)), shape=(n_nodes, n_nodes))
    n_comp, label = connected_components(graph, directed=False)
    size = np.bincount(label, minlength=n_comp)
    dist_sum = np.zeros(n_nodes)
    order = np.argsort(label, kind="stable")  # nodes grouped by component
    start = np.concatenate(([0], np.cumsum(size)[:-1]))
    local = np.empty(n_nodes, np.int64)
    local[order] = np.arange(n_nodes) - start[label[order]]
    edge_comp = label[u]

    def members(comps: np.ndarray) -> np.ndarray:
        return order[np.repeat(start[comps], size[comps]) + _ranges(size[comps])]

    # pairs: the distance is the edge
    pair = size[edge_comp] == 2
    dist_sum[u[pair]] = w[pair]
    dist_sum[v[pair]] = w[pair]
    # small components: batched Floyd-Warshall on [C, s, s], s the largest size in the bucket
    for lo, hi in _FW_BUCKETS:
        comps = np.flatnonzero((size >= lo) & (size <= hi))
        if comps.size == 0:
            continue
        s = int(size[comps].max())
        slot = np.full(n_comp, -1, np.int64)
        slot[comps] = np.arange(comps.size)
        D = np.full((comps.size, s, s), np.inf)
        D[:, np.arange(s), np.arange(s)] = 0.0
        e = np.flatnonzero(slot[edge_comp] >= 0)
        sl, lu, lv = slot[edge_comp[e]], local[u[e]], local[v[e]]
        D[sl, lu, lv] = w[e]
        D[sl, lv, lu] = w[e]
        for k in range(s):  # Floyd-Warshall, relaxing through intermediate k for all components at once
            np.minimum(D, D[:, :, k, None] + D[:, None, k, :], out=D)
        D[np.isinf(D)] = 0.0  # padding rows/columns are unreachable
        nodes = members(comps)
        dist_sum[nodes] = D.sum(axis=2)[slot[label[nodes]], local[nodes]]
    # large components: Dijkstra, several components (at most DIJKSTRA_BATCH vehicles) per call
    batches: list[list[int]] = []
    total = 0
    for c in np.flatnonzero(size > FW_MAX_SIZE):
        if not batches or total + size[c] > DIJKSTRA_BATCH:
            batches.append([])
            total = 0
        batches[-1].append(c)
        total += size[c]
    for comps in batches:
        nodes = members(np.asarray(comps))
        index = np.full(n_nodes, -1, np.int64)
        index[nodes] = np.arange(nodes.size)
        e = np.flatnonzero(index[u] >= 0)
        sub = sparse.csr_matrix((w[e], (index[u[e]], index[v[e]])), shape=(nodes.size, nodes.size))
        dist = dijkstra(sub, directed=False)
        dist[~np.isfinite(dist)] = 0.0  # other components of the batch
        dist_sum[nodes] = dist.sum(axis=1)
    return size[label], dist_sum


def _ranges(lengths: np.ndarray) -> np.ndarray:
    """``concatenate([arange(n) for n in lengths])``."""
    total = int(lengths.sum())
    if total == 0:
        return np.zeros(0, np.int64)
    ends = np.cumsum(lengths)
    return np.arange(total) - np.repeat(ends - lengths, lengths)


def _closeness(graphs: ProximityGraphs, hops: bool, wf_improved: bool) -> np.ndarray:
    F, V = graphs.shape
    u = graphs.frame * V + graphs.i
    v = graphs.frame * V + graphs.j
    w = np.ones_like(graphs.length) if hops else graphs.length
    reach, dist_sum = _component_distance_sums(F * V, u, v, w)
    with np.errstate(divide="ignore", invalid="ignore"):
        c = np.where(dist_sum > 0, (reach - 1) / dist_sum, 0.0)
    c = c.reshape(F, V)
    if wf_improved:
        n = graphs.present.sum(axis=1, keepdims=True)
        c = c * np.where(n > 1, (reach.reshape(F, V) - 1) / np.maximum(n - 1, 1), 0.0)
    return np.where(graphs.present, c, 0.0)


def _degree(graphs: ProximityGraphs) -> np.ndarray:
    F, V = graphs.shape
    deg = np.bincount(graphs.frame * V + graphs.i, minlength=F * V) + np.bincount(graphs.frame * V + graphs.j,
                                                                                    minlength=F * V)
    return deg.reshape(F, V)


def closeness_centrality(weights: np.ndarray, present: np.ndarray | None = None, *, hops: bool = False,
                         wf_improved: bool = False) -> np.ndarray:
    """Closeness centrality of every vehicle in every frame (module docstring, step 2).

    Parameters
    ----------
    weights : [F, V, V] float
        Symmetric edge weights (> 0), ``inf`` where there is no edge; the diagonal is ignored.
    present : [F, V] bool, optional
        Nodes of each frame's graph (default all); absent vehicles get 0.
    hops : bool
        Count edges instead of summing weights.
    wf_improved : bool
        Scale by ``(r - 1) / (n - 1)`` (Wasserman-Faust; networkx's default), ``n`` the vehicles
        present in the frame. CMetric uses False: a far-away vehicle entering the window must not
        change everyone's closeness.

    Returns
    -------
    [F, V] float
        Equal to ``networkx.closeness_centrality(G_t, distance=None if hops else "weight",
        wf_improved=wf_improved)`` for each frame's graph ``G_t``.
    """
    return _closeness(_graphs_from_weights(weights, present), hops, wf_improved)


def degree_centrality(weights: np.ndarray, present: np.ndarray | None = None) -> np.ndarray:
    """Degree centrality ``deg_t(i) / (n_t - 1)`` per frame (networkx's; 0 when ``n_t <= 1``, where networkx says 1).

    Parameters and shapes as :func:`closeness_centrality`; returns [F, V].
    """
    graphs = _graphs_from_weights(weights, present)
    n = graphs.present.sum(axis=1, keepdims=True)
    return np.where(graphs.present & (n > 1), _degree(graphs) / np.maximum(n - 1, 1), 0.0)


# --------------------------------------------------------------------------------------------------
# Per-frame quantities for the styles


@dataclass(frozen=True)
class Centralities:
    """What the style stage needs from the graphs, per frame and vehicle.

    Attributes
    ----------
    closeness : [F, V] float
        ``c_i(t)`` [1/m] (``[1/hop]`` with ``distance="hops"``); 0 where absent or isolated.
    distinct : [F, V] int
        ``K_i(t)``, distinct neighbours caught up with since the start of the current run.
    neighbour_speed : [F, V] float
        Mean speed of ``N_i(t)`` [m/s], NaN without neighbours.
    degree : [F, V] int or None
        ``|N_i(t)|``; enters only the confidence.
    """

    closeness: np.ndarray
    distinct: np.ndarray
    neighbour_speed: np.ndarray
    degree: np.ndarray | None = None  # [F, V] int, |N_i(t)| (None: unknown, counted as 0 for the confidence)


def _run_starts(present: np.ndarray) -> np.ndarray:
    """[F, V] bool: the frame starts a run of consecutive present frames."""
    return present & ~np.vstack([np.zeros((1, present.shape[1]), bool), present[:-1]])


def _run_ids(present: np.ndarray) -> np.ndarray:
    """[F, V] int: index of the run of consecutive present frames containing each frame (-1 if absent)."""
    return np.where(present, np.cumsum(_run_starts(present), axis=0) - 1, -1)


def _travel_velocity(xy: np.ndarray, dt: float) -> np.ndarray:
    """[F, V, 2] displacement velocity [m/s]: central difference, one-sided at run ends, NaN alone."""
    step = (xy[1:] - xy[:-1]) / dt  # NaN unless both frames present
    pad = np.full((1,) + xy.shape[1:], np.nan)
    back, fwd = np.concatenate([pad, step]), np.concatenate([step, pad])
    both = np.isfinite(back) & np.isfinite(fwd)
    return np.where(both, 0.5 * (back + fwd), np.where(np.isfinite(back), back, fwd))


def _distinct_neighbours(window: TrajectoryWindow, graphs: ProximityGraphs, mode: str,
                         min_speed: float) -> np.ndarray:
    """[F, V] ``K_i(t)`` (module docstring, step 3)."""
    F, V = graphs.shape
    src = np.concatenate([graphs.i, graphs.j])
    dst = np.concatenate([graphs.j, graphs.i])
    fr = np.concatenate([graphs.frame, graphs.frame])
    run_all = _run_ids(window.present)
    # one key per (vehicle, run, neighbour), with the frame in the lowest digits: after sorting,
    # the first entry of each key is the frame the neighbour was first met in that run
    key = np.sort((((src * (F + 1) + run_all[fr, src]) * V + dst) * F) + fr)
    first = key[np.concatenate(([True], np.diff(key // F) != 0))] if key.size else key
    first_frame, first_src, first_dst = first % F, first // (F * V * (F + 1)), (first // F) % V
    if mode == "ahead":  # caught up with: the neighbour was ahead when first met
        vel = _travel_velocity(window.xy, window.dt)[first_frame, first_src]
        rel = window.xy[first_frame, first_dst] - window.xy[first_frame, first_src]
        moving = np.hypot(vel[:, 0], vel[:, 1]) >= max(min_speed, 1e-12)  # NaN compares False
        ahead = moving & ((rel * vel).sum(axis=1) > 0)
        first_frame, first_src = first_frame[ahead], first_src[ahead]
    new = np.bincount(first_frame * V + first_src, minlength=F * V).reshape(F, V)
    # cumulative count, restarted at the start of each run
    total = np.cumsum(new, axis=0)
    base = np.where(_run_starts(window.present), total - new, 0)
    base = np.maximum.accumulate(base, axis=0)  # total before the current run began (non-decreasing)
    return np.where(window.present, total - base, 0)


def centralities(window: TrajectoryWindow, params: CMetricParams = CMetricParams()) -> Centralities:
    """The per-frame graph quantities of a window (module docstring, steps 1-3)."""
    graphs = proximity_graphs(window.xy, params.mu)
    F, V = graphs.shape
    closeness = _closeness(graphs, hops=params.distance == "hops", wf_improved=False)
    deg = _degree(graphs)
    speed = np.where(window.present, window.speed, 0.0)
    fi, fj = graphs.frame * V + graphs.i, graphs.frame * V + graphs.j
    speed_sum = (np.bincount(fi, weights=speed.ravel()[fj], minlength=F * V)
                 + np.bincount(fj, weights=speed.ravel()[fi], minlength=F * V)).reshape(F, V)
    with np.errstate(invalid="ignore", divide="ignore"):
        neighbour_speed = np.where(deg > 0, speed_sum / deg, np.nan)
    distinct = _distinct_neighbours(window, graphs, params.degree_mode, params.min_direction_speed)
    return Centralities(closeness=closeness, distinct=distinct, neighbour_speed=neighbour_speed, degree=deg)


# --------------------------------------------------------------------------------------------------
# Style stage


def _longest_runs(present: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """[V] start and stop (exclusive) of each vehicle's longest run of present frames (0, 0 if never)."""
    F, V = present.shape
    padded = np.zeros((V, F + 2), np.int8)
    padded[:, 1:-1] = present.T
    d = np.diff(padded, axis=1)
    sv, st = np.nonzero(d == 1)  # v-major, ascending t
    _, en = np.nonzero(d == -1)
    start, stop = np.zeros(V, np.int64), np.zeros(V, np.int64)
    if sv.size:
        pick = np.lexsort((st, -(en - st), sv))  # per vehicle: longest first, then earliest
        vs, first = np.unique(sv[pick], return_index=True)
        start[vs], stop[vs] = st[pick][first], en[pick][first]
    return start, stop


def _sat(x: np.ndarray, ref: float) -> np.ndarray:
    return 1.0 - np.exp(-np.maximum(x, 0.0) / ref)


def _reversals(sign: np.ndarray) -> np.ndarray:
    """[g] per column: how often a nonzero entry differs from the previous nonzero one. ``sign`` [n, g]."""
    n, g = sign.shape
    idx = np.where(sign != 0, np.arange(n)[:, None], -1)
    last = np.maximum.accumulate(idx, axis=0)
    prev = np.vstack([np.full((1, g), -1), last[:-1]])
    prev_sign = np.take_along_axis(sign, np.maximum(prev, 0), axis=0)
    return ((sign != 0) & (prev >= 0) & (sign != prev_sign)).sum(axis=0)


def _lane_changes(lane: np.ndarray, road: np.ndarray) -> np.ndarray:
    """[n, g] direction of the lane change at each frame (+1 / -1, 0 = none). ``lane, road`` [n, g]."""
    n, g = lane.shape
    known = lane >= 0
    idx = np.maximum.accumulate(np.where(known, np.arange(n)[:, None], -1), axis=0)
    prev = np.vstack([np.full((1, g), -1), idx[:-1]])
    p = np.maximum(prev, 0)
    prev_lane = np.take_along_axis(lane, p, axis=0)
    prev_road = np.take_along_axis(road, p, axis=0)
    same_road = (road == prev_road) | (road < 0) | (prev_road < 0)
    change = known & (prev >= 0) & same_road & (lane != prev_lane)
    return np.where(change, np.sign(lane - prev_lane), 0)


@lru_cache(maxsize=64)
def _savgol_operators(n: int, w: int, polyorder: int, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """[n, n] matrices of the first and second Savitzky-Golay derivatives on n samples.

    ``savgol_filter`` (``mode="interp"``) is linear in its input, so applying it to the identity
    gives the operator once; a window then costs a matrix product instead of the edge fits.
    """
    eye = np.eye(n)
    ops = tuple(savgol_filter(eye, w, polyorder, deriv=d, delta=dt, axis=0, mode="interp") for d in (1, 2))
    for op in ops:
        op.setflags(write=False)
    return ops


def _style_parts(C: np.ndarray, K: np.ndarray, v: np.ndarray, vbar: np.ndarray, lane: np.ndarray,
                 road: np.ndarray, dt: float, params: CMetricParams) -> np.ndarray:
    """[4, 2, g] likelihood and intensity of each style for g vehicles sharing a run of n frames.

    ``C`` [n, g] dimensionless closeness, ``K`` [n, g] distinct neighbours, ``v``, ``vbar`` [n, g]
    speeds [m/s], ``lane``, ``road`` [n, g].
    """
    n, g = C.shape
    D1, D2 = _savgol_operators(n, params.window_frames(dt), params.polyorder, dt)
    C1, C2, K1 = D1 @ C, D2 @ C, D1 @ K
    out = np.zeros((4, 2, g))

    def frames_mean(mask, x):
        k = mask.sum(axis=0)
        return k / n, np.where(k > 0, (x * mask).sum(axis=0) / np.maximum(k, 1), 0.0)

    # overspeeding: closeness rising while faster than the neighbours
    with np.errstate(invalid="ignore"):
        faster = v > vbar  # NaN (no neighbours) is False
    lik, mean = frames_mean((C1 > params.closeness_rate_eps) & faster, C1)
    out[0] = lik, _sat(mean, params.closeness_rate_ref)
    # overtaking: distinct neighbours caught up with, rising
    lik, mean = frames_mean(K1 > params.degree_rate_eps, K1)
    out[1] = lik, _sat(mean, params.degree_rate_ref)
    # sudden lane change: lane changes, intensity from the closeness curvature around them
    direction = _lane_changes(lane, road)
    changes = direction != 0
    m = changes.sum(axis=0)
    h = max(int(round(params.lane_change_window_s / dt)), 0)
    peak = maximum_filter1d(np.abs(C2), size=2 * h + 1, axis=0, mode="nearest")
    mean_peak = np.where(m > 0, (peak * changes).sum(axis=0) / np.maximum(m, 1), 0.0)
    out[2] = _sat(m, params.lane_changes_ref), _sat(mean_peak, params.closeness_accel_ref)
    # weaving: lane changes reversing direction, intensity from sign changes of C'
    q = _reversals(direction)
    flips = _reversals(np.where(np.abs(C1) > params.closeness_rate_eps, np.sign(C1), 0).astype(np.int64))
    out[3] = _sat(q, params.reversals_ref), _sat(flips / (n * dt), params.flip_rate_ref)
    return out


def _zeta(parts: np.ndarray, params: CMetricParams) -> np.ndarray:
    """[g] zeta from [4, 2, g] parts (module docstring, step 6)."""
    p = parts[:, 0] * parts[:, 1]
    return params.zeta_min + (params.zeta_max - params.zeta_min) * (1.0 - np.prod(1.0 - p, axis=0))


def score_centralities(window: TrajectoryWindow, cent: Centralities,
                       params: CMetricParams = CMetricParams()) -> dict[str, CMetricScore]:
    """CMetric of every vehicle of ``window`` from its per-frame centralities (module docstring, steps 4-6)."""
    start, stop = _longest_runs(window.present)
    length = stop - start
    w = params.window_frames(window.dt)
    scale = params.mu if params.distance == "euclidean" else 1.0  # closeness in units of 1/mu (or 1/hop)
    scores: dict[str, CMetricScore] = {}
    deg = np.asarray(cent.degree if cent.degree is not None else np.zeros(window.present.shape))
    n_present = window.present.sum(axis=0)
    confidence = (np.minimum(1.0, n_present / max(window.n_frames, 1))
                  * np.minimum(1.0, deg / params.min_neighbours).sum(axis=0) / np.maximum(n_present, 1))
    for v in np.flatnonzero(length < w):
        scores[window.ids[v]] = CMetricScore(None, _NO_PARTS, False, int(length[v]), 0.0, "paper")
    ok = np.flatnonzero(length >= w)
    if ok.size:
        runs = np.stack([start[ok], stop[ok]], axis=1)
        groups, group = np.unique(runs, axis=0, return_inverse=True)
        group = group.reshape(-1)
        for k, (s0, s1) in enumerate(groups):
            cols = ok[group == k]
            sl = slice(s0, s1)
            parts = _style_parts(scale * cent.closeness[sl, cols], cent.distinct[sl, cols],
                                 window.speed[sl, cols], cent.neighbour_speed[sl, cols], window.lane[sl, cols],
                                 window.road[sl, cols], window.dt, params)
            zeta = _zeta(parts, params)
            for col, c in enumerate(cols):
                named = {s: StylePart(float(parts[k_s, 0, col]), float(parts[k_s, 1, col]))
                         for k_s, s in enumerate(STYLES)}
                scores[window.ids[c]] = CMetricScore(float(zeta[col]), MappingProxyType(named), True, int(s1 - s0),
                                                     float(confidence[c]), "paper")
    return {i: scores[i] for i in window.ids}


def _driver_cmetric(window: TrajectoryWindow, params: CMetricParams) -> dict[str, CMetricScore]:
    """The driver definition (``models/cmetric_driver.py``) for every vehicle of ``window``."""
    from .cmetric_driver import INDICATORS, driver_scores

    start, stop = _longest_runs(window.present)
    length = stop - start
    enough = length >= params.window_frames(window.dt)
    direction = _lane_changes(window.lane, window.road)
    zeta, ind, conf = driver_scores(window, params, direction, _reversals(direction))
    out: dict[str, CMetricScore] = {}
    for c, vid in enumerate(window.ids):
        if not enough[c]:
            out[vid] = CMetricScore(None, _NO_PARTS, False, int(length[c]), 0.0, "driver")
            continue
        out[vid] = CMetricScore(float(zeta[c]), _NO_PARTS, True, int(length[c]), float(conf[c]), "driver",
                                MappingProxyType({k: float(ind[n, c]) for n, k in enumerate(INDICATORS)}))
    return out


def cmetric(window: TrajectoryWindow, params: CMetricParams = CMetricParams()) -> dict[str, CMetricScore]:
    """CMetric of every vehicle in a window of trajectories.

    Parameters
    ----------
    window : TrajectoryWindow
        ``F`` frames (5 s at 10 Hz is the intended use) of all vehicles around the scored ones.
    params : CMetricParams
        ``params.definition`` chooses the driver definition (``models/cmetric_driver.py``, the
        default) or the paper definition (this module's steps 1-6).

    Returns
    -------
    dict id -> CMetricScore
        One entry per column of the window, in its order. A vehicle whose longest present run is
        shorter than the smoothing filter has ``enough_history=False`` and ``zeta=None``.
    """
    if not isinstance(window, TrajectoryWindow):
        raise TypeError(f"cmetric expects a TrajectoryWindow, got {type(window).__name__}")
    if params.definition == "driver":
        return _driver_cmetric(window, params)
    return score_centralities(window, centralities(window, params), params)


def score_log(log: TrajectoryLog, params: CMetricParams = CMetricParams(), *, window_s: float = 5.0,
              stride_s: float = 1.0) -> dict[str, WindowedScore]:
    """CMetric over a whole log: windows of ``window_s`` sliding by ``stride_s``, aggregated per vehicle.

    The one estimator of the project: the planner's online source (``planner/cmetric_source.py``,
    on the kept history), ``riskgame cmetric`` and the experiments all call it. Windows end at the
    log's last step and every ``stride`` frames before it while a whole window fits (a log shorter
    than one window is scored as one window): over the planner's 5 s history that is the one
    newest window. A vehicle's ``zeta`` is the confidence-weighted mean over
    the windows in which it had enough history (driver definition; the plain mean for the paper
    definition), ``confidence`` the mean window confidence, ``windows`` their number.

    Parameters
    ----------
    log : TrajectoryLog
    params : CMetricParams
    window_s, stride_s : float
        Window length and stride [s], rounded to whole frames of ``log.dt`` (``window_frames_of``).
    """
    if not (window_s > 0 and stride_s > 0):
        raise ValueError("window_s and stride_s must be positive")
    if log.n_rows == 0:
        return {}
    W = window_frames_of(window_s, log.dt)
    stride = window_frames_of(stride_s, log.dt)
    n = log.last_step - log.first_step + 1
    driver = params.definition == "driver"
    from .cmetric_driver import INDICATORS

    names = INDICATORS if driver else tuple(f"{st}.{k}" for st in STYLES for k in ("likelihood", "intensity"))
    rows: dict[str, list] = {i: [] for i in log.ids}
    # windows end at the log's last step and every stride before it (online, the last window is the newest)
    starts = range(log.last_step - min(W, n) + 1, log.first_step - 1, -stride)
    for first in reversed(starts):
        for vid, s in cmetric(log.window(first, min(W, n)), params).items():
            if not s.enough_history:
                continue
            values = ([s.indicators[k] for k in INDICATORS] if driver else
                      [x for st in STYLES for x in (s.parts[st].likelihood, s.parts[st].intensity)])
            rows[vid].append([s.zeta, s.confidence] + values)
    out: dict[str, WindowedScore] = {}
    for vid in log.ids:
        if not rows[vid]:
            out[vid] = WindowedScore(None, _NO_PARTS, 0, 0.0, params.definition, window_s, stride_s)
            continue
        r = np.asarray(rows[vid], dtype=np.float64)
        conf = r[:, 1]
        weight = conf if (driver and conf.sum() > 0) else np.ones(len(r))
        mean = weight @ r / weight.sum()
        if driver:
            parts, indicators = _NO_PARTS, MappingProxyType({k: float(mean[2 + m]) for m, k in enumerate(names)})
        else:
            parts = MappingProxyType({st: StylePart(float(mean[2 + 2 * k]), float(mean[3 + 2 * k]))
                                      for k, st in enumerate(STYLES)})
            indicators = MappingProxyType({})
        out[vid] = WindowedScore(float(mean[0]), parts, len(r), float(conf.mean()), params.definition, window_s,
                                 stride_s, indicators)
    return out


def warm_up() -> float:
    """Load (or compile) the driver definition's compiled kernels (``models/_cmetric_kernels.py``)
    by scoring a tiny synthetic scene; returns the seconds it took. A service calls it at start-up,
    so that the first estimate of a human does not stall planning while numba compiles (cold, on a
    fresh install, about 10-30 s)."""
    import time

    t0 = time.perf_counter()
    frames, dt = 12, 0.1
    t = np.arange(frames) * dt
    xy = np.zeros((frames, 3, 2))
    for k, (x0, v, y) in enumerate(((0.0, 25.0, 0.0), (15.0, 24.0, 0.0), (5.0, 27.0, 3.2))):
        xy[:, k, 0], xy[:, k, 1] = x0 + v * t, y
    speed = np.tile([25.0, 24.0, 27.0], (frames, 1))
    lane = np.tile(np.array([0, 0, 1], dtype=np.int64), (frames, 1))
    cmetric(TrajectoryWindow(frames=np.arange(frames), ids=["a", "b", "c"], xy=xy, speed=speed, lane=lane, dt=dt))
    return time.perf_counter() - t0
