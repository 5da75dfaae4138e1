"""CMetric for 100 vehicles x 50 frames: both definitions; the paper one against networkx graphs built per frame.

The headline figure and the target (``meets_target``) are the default, driver definition
(``models/cmetric_driver.py``, its pair signals compiled with numba: the first call in a fresh cache
compiles them, the warm-up below absorbs it); the paper definition is timed beside it
(``paper_meets_target``) and checked against the networkx implementation.

``python -m benchmarks.bench_cmetric`` prints the medians and writes ``benchmarks/results/cmetric.json``.

The scene is a straight four-lane highway (3.2 m lanes) with 100 vehicles at 20-33 m/s spread over
``length_m`` (2 km by default: 12.5 vehicles per km and lane), a quarter of them changing lane once,
sampled at 10 Hz for 5 s. The networkx baseline builds each frame's proximity graph as an
``nx.Graph`` and takes ``closeness_centrality`` / neighbour sets from it; both then share the same
style stage (``score_centralities``), and their zetas are checked to agree.
"""

from __future__ import annotations

import json
import os
import platform
import statistics
import time
from datetime import datetime, timezone
from pathlib import Path

import networkx as nx
import numpy as np
import scipy

from riskgame.models.cmetric import CMetricParams, Centralities, centralities, cmetric, score_centralities
from riskgame.models.trajectory import TrajectoryWindow

RESULTS = Path(__file__).resolve().parent / "results" / "cmetric.json"
TARGET_MS = 5.0  # [ms] for 100 vehicles x 50 frames


def highway_window(n_vehicles: int = 100, n_frames: int = 50, length_m: float = 2000.0, seed: int = 0,
                   dt: float = 0.1) -> TrajectoryWindow:
    """The benchmark scene (module docstring)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n_frames) * dt
    x0 = rng.uniform(0.0, length_m, n_vehicles)
    v = rng.uniform(20.0, 33.0, n_vehicles)
    lane0 = rng.integers(0, 4, n_vehicles)
    lane = np.repeat(lane0[None], n_frames, axis=0)
    changers = rng.random(n_vehicles) < 0.25
    when = rng.integers(5, n_frames - 5, n_vehicles)
    step = np.where(lane0 == 3, -1, 1)
    lane = np.where(changers[None] & (np.arange(n_frames)[:, None] >= when[None]), lane + step[None], lane)
    xy = np.stack([x0[None] + v[None] * t[:, None], 3.2 * lane], axis=-1)
    return TrajectoryWindow(frames=np.arange(n_frames), ids=[f"h{k}" for k in range(n_vehicles)], xy=xy,
                            speed=np.repeat(v[None], n_frames, axis=0), lane=lane, dt=dt)


def networkx_centralities(window: TrajectoryWindow, params: CMetricParams) -> Centralities:
    """The straightforward version: one nx.Graph per frame, Python sets for the distinct neighbours."""
    F, V = window.n_frames, window.n_vehicles
    xy, present = window.xy, window.present
    closeness = np.zeros((F, V))
    distinct = np.zeros((F, V), np.int64)
    neighbour_speed = np.full((F, V), np.nan)
    met: dict[int, set] = {}  # neighbours met in the vehicle's current run
    caught: dict[int, int] = {}  # of which were caught up with
    for f in range(F):
        g = nx.Graph()
        nodes = [i for i in range(V) if present[f, i]]
        g.add_nodes_from(nodes)
        for a in nodes:
            for b in nodes:
                if a < b:
                    d = float(np.hypot(*(xy[f, a] - xy[f, b])))
                    if d < params.mu:
                        g.add_edge(a, b, weight=max(d, 1e-3))
        for i, c in nx.closeness_centrality(g, distance="weight", wf_improved=False).items():
            closeness[f, i] = c
        for i in nodes:
            if f == 0 or not present[f - 1, i]:
                met[i], caught[i] = set(), 0  # a new run
            nbrs = list(g.neighbors(i))
            if nbrs:
                neighbour_speed[f, i] = float(np.mean([window.speed[f, j] for j in nbrs]))
            back = (xy[f, i] - xy[f - 1, i]) / window.dt if f > 0 and present[f - 1, i] else None
            fwd = (xy[f + 1, i] - xy[f, i]) / window.dt if f + 1 < F and present[f + 1, i] else None
            vel = 0.5 * (back + fwd) if back is not None and fwd is not None else back if back is not None else fwd
            moving = vel is not None and float(np.hypot(*vel)) >= params.min_direction_speed
            for j in nbrs:
                if j in met[i]:
                    continue
                met[i].add(j)
                if params.degree_mode == "all" or (moving and float(np.dot(xy[f, j] - xy[f, i], vel)) > 0):
                    caught[i] += 1
            distinct[f, i] = caught[i]
    return Centralities(closeness=closeness, distinct=distinct, neighbour_speed=neighbour_speed)


def _median_ms(fn, repeats: int) -> tuple[float, float]:
    fn()  # warm-up (caches, imports)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(1e3 * (time.perf_counter() - t0))
    return statistics.median(times), float(np.percentile(times, 90))


def measure(repeats: int = 50, nx_repeats: int = 3, write: bool = True) -> dict:
    """The figures (module docstring); written to ``RESULTS`` when ``write``."""
    driver = CMetricParams()
    params = CMetricParams(definition="paper")
    window = highway_window()
    drv_ms, drv_p90 = _median_ms(lambda: cmetric(window, driver), repeats)
    ours_ms, ours_p90 = _median_ms(lambda: cmetric(window, params), repeats)
    cent_ms, _ = _median_ms(lambda: centralities(window, params), repeats)
    cent = centralities(window, params)
    style_ms, _ = _median_ms(lambda: score_centralities(window, cent, params), repeats)
    nx_ms, _ = _median_ms(lambda: score_centralities(window, networkx_centralities(window, params), params), nx_repeats)
    ours = cmetric(window, params)
    theirs = score_centralities(window, networkx_centralities(window, params), params)
    diff = max(abs(ours[i].zeta - theirs[i].zeta) for i in ours if ours[i].zeta is not None)
    denser = []
    for length in (1000.0, 500.0):
        w = highway_window(length_m=length)
        ms, _ = _median_ms(lambda: cmetric(w, params), max(repeats // 2, 5))
        ms_d, _ = _median_ms(lambda: cmetric(w, driver), max(repeats // 2, 5))
        denser.append({"length_m": length, "vehicles_per_km_lane": 100 / (length / 1000) / 4, "median_ms": round(ms_d, 3),
                       "paper_median_ms": round(ms, 3)})
    result = {
        "benchmark": "cmetric",
        "command": "python -m benchmarks.bench_cmetric",
        "vehicles": window.n_vehicles,
        "frames": window.n_frames,
        "scene": {"lanes": 4, "length_m": 2000.0, "vehicles_per_km_lane": 12.5, "mu_m": params.mu, "radius_m": driver.radius,
                  "speeds_mps": [20.0, 33.0], "lane_changers": 0.25},
        "definition": "driver",
        "median_ms": round(drv_ms, 3),
        "p90_ms": round(drv_p90, 3),
        "paper_median_ms": round(ours_ms, 3),
        "paper_p90_ms": round(ours_p90, 3),
        "stages_median_ms": {"centralities": round(cent_ms, 3), "styles": round(style_ms, 3)},
        "networkx_median_ms": round(nx_ms, 1),
        "paper_speedup_vs_networkx": round(nx_ms / ours_ms, 1),
        "max_abs_zeta_diff_vs_networkx": diff,
        "target_ms": TARGET_MS,
        "meets_target": drv_ms <= TARGET_MS,  # the default (driver) definition, the target
        "paper_meets_target": ours_ms <= TARGET_MS,
        "denser_scenes": denser,
        "repeats": repeats,
        "machine": {"python": platform.python_version(), "numpy": np.__version__, "scipy": scipy.__version__,
                    "networkx": nx.__version__, "cpus": os.cpu_count(), "platform": platform.platform(),
                    "load_average_1min": round(os.getloadavg()[0], 2) if hasattr(os, "getloadavg") else None},
        "date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
    }
    print(f"CMetric {window.n_vehicles} vehicles x {window.n_frames} frames: driver definition median {drv_ms:.2f} ms "
          f"(p90 {drv_p90:.2f}); paper definition median {ours_ms:.2f} ms (p90 {ours_p90:.2f}; centralities "
          f"{cent_ms:.2f}, styles {style_ms:.2f}); target {TARGET_MS} ms (driver): "
          f"{'met' if result['meets_target'] else 'NOT met'}, paper: {'met' if result['paper_meets_target'] else 'NOT met'}")
    print(f"networkx per frame: median {nx_ms:.0f} ms -> {nx_ms / ours_ms:.0f}x; max |zeta difference| {diff:.1e}")
    for d in denser:
        print(f"  denser: {d['vehicles_per_km_lane']:.0f} vehicles/km/lane: driver median {d['median_ms']:.2f} ms, "
              f"paper {d['paper_median_ms']:.2f} ms")
    if write:
        RESULTS.parent.mkdir(parents=True, exist_ok=True)
        RESULTS.write_text(json.dumps(result, indent=2) + "\n")
        print(f"wrote {RESULTS}")
    return result


def main(argv=None) -> dict:
    """Command line (``make bench`` calls it with ``[]``, as every benchmark)."""
    import argparse

    ap = argparse.ArgumentParser(prog="python -m benchmarks.bench_cmetric")
    ap.add_argument("--repeats", type=int, default=50, help="timed repeats per figure")
    ap.add_argument("--nx-repeats", type=int, default=3, help="repeats of the networkx reference")
    args = ap.parse_args(argv)
    return measure(args.repeats, args.nx_repeats)


if __name__ == "__main__":
    main()
