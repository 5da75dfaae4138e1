"""Calibration of the map M: zeta -> theta, as in Chandra et al. (ICRA 2022, Sec. V-A, Fig. 3a).

The planner drives the ego on the ``highway`` scenario (``ego_in_highway=True``) with a **fixed,
known** theta; the ego's own trajectory is scored with CMetric; a line through the (zeta, theta)
pairs of many such runs, over varied traffic, is the map (``models.risk_map.fit_risk_map``).

One *cell* is one run: ``(theta, lanes, density, seed)``.

* The ego is planned every step (0.1 s, lock-step) by the planning core with
  ``PlannerConfig(theta_ego=theta, target_lane=None)`` through ``planner.lane_choice.LaneChooser``
  (``lane_choice=True``, the default): every ``decide_every`` steps the game is solved for the
  current lane and each adjacent lane over ``decision_horizon`` steps (6 s: within the planner's
  3 s a lane change never pays off), and the lowest risk-sensitive ego criterion picks the target.
  Without it (``lane_choice=False``) the ego keeps its lane, as ``plan_step`` does with
  ``target_lane=None``. The iLEQ time budget is raised (``ileq_time_budget_s``) so that no solve is
  cut short by machine load: runs are reproducible.
* The humans are SUMO drivers with sampled aggressiveness; the planner gives each of them the
  neutral theta 0 (the calibration must not depend on a previous map).
* ``zeta`` of the cell is the ego's windowed-mean CMetric over the whole run (``score_log``,
  5 s windows, 1 s stride: the same definition that scores humans online).

The grid runs on the one sweep engine (``experiments.sweep``: Dask, a worker runs one cell at a
time and closes its SUMO simulation before the next), each run a ``calibration`` cell
(``experiments.cells``) whose key hashes the run and the shared settings; every result is cached
as one JSON file (atomically), so an interrupted calibration resumes.

Functions here are pure (no argument parsing, no printing); ``service/cli/calibrate.py`` is the
command. Results and what they mean: ``docs/calibration.md``.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import hashlib
import json
import logging
import math
import shutil
import tempfile
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


CELL_SCHEMA = "riskgame.calibration_cell/1"
SCENARIO = "highway"
EGO = "ego"
_LOG = logging.getLogger(__name__)


@dataclass(frozen=True, order=True)
class Cell:
    """One calibration run: the ego's theta and the traffic (lanes, density [veh/km/lane], seed)."""

    theta: float
    lanes: int
    density: float
    seed: int

    @property
    def key(self) -> str:
        return f"theta{self.theta:+.2f}_lanes{self.lanes}_dens{self.density:g}_seed{self.seed}"

    def to_json(self) -> dict:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class CellSettings:
    """What every cell of one calibration shares (part of the cache key)."""

    duration_s: float = 60.0  # [s] simulated per run
    lane_choice: bool = True  # the ego may change lanes (planner.lane_choice); False: keeps its lane
    decide_every: int = 5  # [steps] lane decision period while not committed to a change
    decision_horizon: int = 60  # [steps] horizon of the candidate games of a lane decision (6 s; the plan: 3 s)
    window_s: float = 5.0  # [s] CMetric window
    stride_s: float = 1.0  # [s] CMetric window stride
    ileq_time_budget_s: float = 5.0  # [s] per solve: far above the typical 10-60 ms, so runs are reproducible
    humans: int | None = None  # SUMO humans in the scene (None: the scenario's default, 11)

    def to_json(self) -> dict:
        d = dataclasses.asdict(self)
        if d["humans"] is None:  # left out: the cache keys of the grids from before the field stay valid
            del d["humans"]
        return d

    @property
    def digest(self) -> str:
        text = json.dumps(self.to_json(), sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:10]


@dataclass(frozen=True)
class Grid:
    """A calibration grid: thetas x traffic conditions ``(lanes, density, seed)``; the conditions
    whose seed is in ``test_seeds`` are held out of the fit (the filled markers of the figure)."""

    name: str
    thetas: tuple[float, ...]
    conditions: tuple[tuple[int, float, int], ...]
    test_seeds: tuple[int, ...]
    settings: CellSettings = CellSettings()

    def cells(self) -> list[Cell]:
        return [Cell(float(t), int(l), float(d), int(s)) for (l, d, s) in self.conditions for t in self.thetas]

    @property
    def seeds(self) -> tuple[int, ...]:
        return tuple(sorted({s for _, _, s in self.conditions}))

    def to_json(self) -> dict:
        return {"name": self.name, "thetas": list(self.thetas), "conditions": [list(c) for c in self.conditions],
                "test_seeds": list(self.test_seeds), "settings": self.settings.to_json()}


def _conditions(seeds: Iterable[int], lanes: Sequence[int], densities: Sequence[float]) -> tuple:
    """One traffic condition per seed, cycling through lanes and (more slowly) densities, so that
    every lane count meets every density over len(lanes) * len(densities) seeds."""
    out = []
    for k, s in enumerate(seeds):
        out.append((int(lanes[k % len(lanes)]), float(densities[(k // len(lanes)) % len(densities)]), int(s)))
    return tuple(out)


THETAS_FULL = tuple(float(t) for t in np.linspace(-5.0, 5.0, 11))
GRIDS = {
    # about 6 minutes at --jobs 2
    "small": Grid("small", (-5.0, -2.5, 0.0, 2.5, 5.0), _conditions(range(4), (2, 3, 4), (15.0, 30.0)),
                  test_seeds=(3,), settings=CellSettings(duration_s=40.0)),
    # about 25-30 minutes at --jobs 2
    "full": Grid("full", THETAS_FULL, _conditions(range(8), (2, 3, 4), (15.0, 25.0, 40.0)), test_seeds=(2, 6)),
    # the scene in which theta changes what the planner does (the lane-changes experiment's traffic:
    # 3 lanes, 20 humans, 30 veh/km/lane, 60 s), on seeds of its own; fixed before it was measured
    "dense": Grid("dense", THETAS_FULL, tuple((3, 30.0, s) for s in range(100, 106)), test_seeds=(104, 105),
                  settings=CellSettings(humans=20)),
}


# --------------------------------------------------------------------------------------------
# one cell (runs in a worker process)


class CalibrationController:
    """The bridge controller of one cell: the planning loop (``planner.loop.PlannerLoop``,
    optionally with lane choice) for the ego, the neutral theta for every human. Collects planner
    statistics."""

    def __init__(self, road, theta: float, settings: CellSettings):
        from riskgame.planner.core import PlannerConfig
        from riskgame.planner.estimates import FixedTheta
        from riskgame.planner.lane_choice import LaneChooser
        from riskgame.planner.loop import PlannerLoop
        from riskgame.solvers.ileq import IleqSettings

        self.config = PlannerConfig(theta_ego=float(theta), target_lane=None,
                                    ileq=IleqSettings(time_budget_s=settings.ileq_time_budget_s))
        self.road = road
        self.chooser = LaneChooser(EGO, road, self.config, decide_every=settings.decide_every,
                                   decision_horizon=settings.decision_horizon) if settings.lane_choice else None
        self.loop = PlannerLoop(EGO, road, self.config, FixedTheta(0.0), history_s=settings.window_s,
                                chooser=self.chooser)
        self.stats = {"plans": 0, "fallback_plans": 0, "not_converged": 0, "breakdown_shrinks": 0,
                      "theta_ego_used_min": float(theta), "solve_ms": []}

    def __call__(self, ws):
        from riskgame.planner.loop import StateRefused

        if not self.loop.has_ego(ws):
            return {}
        try:
            out = self.loop.step(ws)
        except StateRefused as exc:  # an implausible state: no plan, SUMO drives this step
            self.stats["refused"] = self.stats.get("refused", 0) + 1
            _LOG.warning("step %d: no plan: %s", ws.step, exc)
            return {}
        s = out.plan.solver
        st = self.stats
        st["plans"] += 1
        st["fallback_plans"] += int(s.fallback)
        st["not_converged"] += int(not s.converged and not s.fallback)
        st["breakdown_shrinks"] += int(EGO in s.breakdown_clamped)
        if not s.fallback:
            st["solve_ms"].append(s.solve_ms)
            if abs(out.plan.theta_ego) < abs(st["theta_ego_used_min"]):
                st["theta_ego_used_min"] = out.plan.theta_ego
        return {EGO: out.plan}


def _ego_driving_stats(log_dir: Path) -> dict:
    """Lane changes, speed and distances of the ego from the run's trajectories.csv."""
    from riskgame.sumo_scenarios.runlog import read_trajectory_log

    table = read_trajectory_log(log_dir)
    e = table.vehicle(EGO)
    if len(e) == 0:
        return {"frames": 0}
    lane = np.asarray(e.lane_index)
    changes = int(np.count_nonzero((lane[1:] != lane[:-1]) & (lane[1:] >= 0) & (lane[:-1] >= 0)))
    others = table.select(np.asarray(table.id) != EGO)
    nearest, ahead_gap = [], []
    for k, step in enumerate(e.step):
        m = np.asarray(others.step) == step
        if not m.any():
            continue
        dx = np.asarray(others.x)[m] - e.x[k]
        dy = np.asarray(others.y)[m] - e.y[k]
        nearest.append(float(np.hypot(dx, dy).min()))
        same = (np.abs(dy) < 1.6) & (dx > 0)
        if same.any():
            ahead_gap.append(float(dx[same].min()))
    return {
        "frames": int(len(e)),
        "lane_changes": changes,
        "speed_mean": float(np.mean(e.speed)),
        "speed_std": float(np.std(e.speed)),
        "nearest_distance_mean": float(np.mean(nearest)) if nearest else None,
        "nearest_distance_min": float(np.min(nearest)) if nearest else None,
        "leader_distance_median": float(np.median(ahead_gap)) if ahead_gap else None,
    }


def run_cell(cell: Cell, settings: CellSettings = CellSettings(), *, keep_dir: str | Path | None = None) -> dict:
    """Run one cell and return its JSON record (``riskgame.calibration_cell/1``).

    The scenario and its log go to a temporary folder, removed afterwards (to ``keep_dir`` if
    given, kept). Needs its own process: it starts a libsumo simulation.
    """
    from riskgame.models.cmetric import CMetricParams, score_log
    from riskgame.models.trajectory_io import read_log
    from riskgame.solvers.riccati import warm_up
    from riskgame.sumo_scenarios import CoSimulation, make_scenario, run_loop

    from riskgame.sumo_scenarios.roads import road_from_geometry

    warm_up()
    t0 = time.perf_counter()
    tmp = None
    if keep_dir is None:
        tmp = tempfile.mkdtemp(prefix=f"riskgame-calib-{cell.key}-")
        run_dir = Path(tmp)
    else:
        run_dir = Path(keep_dir)
        run_dir.mkdir(parents=True, exist_ok=True)
    try:
        crowd = {} if settings.humans is None else {"humans": settings.humans}
        scenario = make_scenario(SCENARIO, cell.seed, lanes=cell.lanes, density=cell.density, ego_in_highway=True,
                                 duration_s=settings.duration_s, out_dir=run_dir, **crowd)
        controller = CalibrationController(road_from_geometry(scenario.geometry), cell.theta, settings)
        with CoSimulation(scenario, run_dir) as sim:
            counters = run_loop(sim, controller, scenario.steps)
        log = read_log(run_dir / "trajectories.csv")
        params = CMetricParams()
        scores = score_log(log, params, window_s=settings.window_s, stride_s=settings.stride_s)
        ego = scores.get(EGO)
        truth = scenario.true_aggressiveness()
        driving = _ego_driving_stats(run_dir)
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    st = controller.stats
    ms = st.pop("solve_ms")
    from riskgame.models.risk_map import _package_version

    return {
        "schema": CELL_SCHEMA,
        "cell": cell.to_json(),
        "key": cell.key,
        "settings": settings.to_json(),
        "settings_digest": settings.digest,
        "zeta": None if ego is None else ego.zeta,
        "windows": 0 if ego is None else ego.windows,
        "parts": {} if ego is None or ego.zeta is None else {k: v.to_json() for k, v in ego.parts.items()},
        "driving": driving,
        "lane_changes_chosen": None if controller.chooser is None else controller.chooser.lane_changes,
        "planner": st | {"solve_ms_median": float(np.median(ms)) if ms else None,
                         "solve_ms_max": float(np.max(ms)) if ms else None},
        "bridge": {"collisions": counters.collisions, "fallback_steps": counters.fallback_steps,
                   "plans_applied": counters.plans_applied, "steps": counters.steps},
        "humans": {vid: {"zeta": s.zeta, "aggressiveness": truth.get(vid)} for vid, s in sorted(scores.items())
                   if vid != EGO},
        "wall_s": round(time.perf_counter() - t0, 3),
        "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "package_version": _package_version(),
    }


# --------------------------------------------------------------------------------------------
# the grid on the sweep engine (experiments/sweep.py)


def sweep_cell(cell: Cell, settings: CellSettings):
    """The sweep engine's cell (kind ``calibration``) of one calibration run: its key hashes the
    run and the shared settings, so a cache entry is reused only for the same settings."""
    from .cells import Cell as SweepCell

    return SweepCell("calibration", {"run": cell.to_json(), "settings": settings.to_json()})


def run_sweep_cell(params: dict) -> dict:
    """The ``calibration`` cell kind (``experiments.cells``): one run's record."""
    logging.getLogger("riskgame").setLevel(logging.ERROR)  # a failing step is counted, not printed
    return run_cell(Cell(**params["run"]), CellSettings(**params["settings"]))


@dataclass
class GridRun:
    """Records of a grid (in the grid's order) and how many cells were computed vs cached."""

    records: list[dict]
    computed: int
    cached: int
    failed: list[tuple[str, str]] = field(default_factory=list)  # (cell key, error)
    wall_s: float = 0.0


def run_grid(cells: Sequence[Cell], settings: CellSettings, cache_dir: str | Path, *, workers: int = 1,
             scheduler: str | None = None, isolate: bool = False, progress: bool = False) -> GridRun:
    """Run every cell not yet cached on the sweep engine (``experiments.sweep.run_sweep``: a Dask
    ``LocalCluster`` of ``workers`` processes, or the ``scheduler`` at that address), one JSON per
    run in ``cache_dir``. A failed run is reported in ``failed``; the others are returned."""
    from .sweep import SweepError, load_cached, run_sweep

    t0 = time.perf_counter()
    jobs = [sweep_cell(c, settings) for c in cells]
    cache = Path(cache_dir)
    cache.mkdir(parents=True, exist_ok=True)
    cached = sum(load_cached(cache, j) is not None for j in jobs)
    failed: list[tuple[str, str]] = []
    try:
        results, _ = run_sweep(jobs, cache, scheduler=scheduler, workers=workers, isolate=isolate,
                               progress=progress, desc="calibration")
    except SweepError as exc:  # the successes are cached
        results = [load_cached(cache, j) for j in jobs]
        by_key = {j.key: c.key for j, c in zip(jobs, cells)}
        failed = [(by_key.get(k, k), err) for k, err in sorted(exc.failures.items())]
    records = [r for r in results if r is not None]
    return GridRun(records, computed=len(records) - cached, cached=cached, failed=failed,
                   wall_s=time.perf_counter() - t0)


# --------------------------------------------------------------------------------------------
# the fit


@dataclass(frozen=True)
class Calibration:
    """The fitted map and what it was fitted on."""

    risk_map: object  # models.risk_map.RiskMap
    train: np.ndarray  # [N, 2] (zeta, theta)
    test: np.ndarray  # [M, 2]
    summary: dict


def _points(records: Iterable[dict]) -> np.ndarray:
    pts = [(r["zeta"], r["cell"]["theta"]) for r in records if r.get("zeta") is not None]
    return np.array(pts, dtype=float).reshape(-1, 2)


def _spearman(x, y) -> float | None:
    from scipy.stats import spearmanr

    if len(x) < 3 or np.ptp(x) == 0 or np.ptp(y) == 0:
        return None
    return float(spearmanr(x, y).statistic)


def class_accuracy(risk_map, points: np.ndarray) -> dict:
    """The k-class accuracy on held-out runs ``points`` [M, 2] (zeta, theta): a run's predicted class
    is the map's class of its zeta (``classify``); its true class the one whose training runs' mean
    theta (``centers``) is nearest to the theta it drove with. Chance: 1/k for balanced classes."""
    if risk_map.centers is None or not len(points):
        return {"class_accuracy": None, "classes_n": 0}
    centre_theta = np.array([t for _, t in risk_map.centers])
    names = list(risk_map.classes)
    hits = [names.index(risk_map.classify(float(z))) == int(np.argmin(np.abs(centre_theta - t))) for z, t in points]
    return {"class_accuracy": float(np.mean(hits)), "classes_n": len(names)}


def fit_calibration(records: Sequence[dict], test_seeds: Iterable[int] = (), *, command: str | None = None,
                    grid: dict | None = None, n_clusters: int = 4) -> Calibration:
    """Fit ``theta = beta1 zeta + beta0`` (and the KMeans classes) on the records whose seed is not
    in ``test_seeds``; evaluate it on the others. The provenance says loudly when the fit does not
    show the paper's relation (slope not negative, or R^2 below 0.1)."""
    from riskgame.models.risk_map import fit_risk_map

    test_seeds = set(int(s) for s in test_seeds)
    train_rec = [r for r in records if r["cell"]["seed"] not in test_seeds]
    test_rec = [r for r in records if r["cell"]["seed"] in test_seeds]
    train, test = _points(train_rec), _points(test_rec)
    if len(train) < 2:
        raise ValueError(f"need at least 2 scored training runs, got {len(train)}")
    k = min(n_clusters, int(np.unique(train[:, 0]).size))
    if k < 2:
        raise ValueError("the training runs' zeta values are all equal: no line can be fitted")
    seeds_info = {
        "scenario": SCENARIO,
        "train_seeds": sorted({r["cell"]["seed"] for r in train_rec}),
        "test_seeds": sorted(test_seeds),
        "cells": len(records),
        "grid": grid,
    }
    m = fit_risk_map(train[:, 0], train[:, 1], seeds_info, n_clusters=k, command=command)
    warnings = []
    if abs(m.beta1) < 1e-9:
        warnings.append("FLAT: the fitted slope is 0 (zeta did not change with theta in these runs)")
    elif m.beta1 > 0:
        warnings.append(f"WRONG SIGN: the fitted slope is {m.beta1:+.3f} (the paper: theta falls as zeta rises, "
                        f"about -0.76)")
    if m.r2 is not None and m.r2 < 0.1:
        warnings.append(f"TINY R^2 = {m.r2:.3f}: zeta explains almost none of theta in these runs")
    zeta_span = float(np.ptp(train[:, 0]))
    if zeta_span < 1.0:
        warnings.append(f"NARROW ZETA RANGE: the ego's zeta spans only {zeta_span:.2f} "
                        f"({train[:, 0].min():.2f}..{train[:, 0].max():.2f}; the paper's drivers span about 3..8)")
    if k < n_clusters:
        warnings.append(f"only {k} distinct zeta values: {k} classes instead of {n_clusters}")
    test_stats = {}
    if len(test):
        pred = np.array([m.beta1 * z + m.beta0 for z in test[:, 0]])
        ss_res = float(np.sum((test[:, 1] - pred) ** 2))
        ss_tot = float(np.sum((test[:, 1] - test[:, 1].mean()) ** 2))
        test_stats = {"n": int(len(test)), "r2": None if ss_tot == 0 else 1.0 - ss_res / ss_tot,
                      "rmse_theta": math.sqrt(ss_res / len(test)), "spearman": _spearman(test[:, 0], test[:, 1]),
                      **class_accuracy(m, test)}
    per_theta = {}
    for r in records:
        if r.get("zeta") is None:
            continue
        per_theta.setdefault(r["cell"]["theta"], []).append(r)
    by_theta = []
    for t in sorted(per_theta):
        rs = per_theta[t]
        z = np.array([r["zeta"] for r in rs])
        lc = [r["driving"].get("lane_changes", 0) for r in rs]
        gap = [r["driving"].get("leader_distance_median") for r in rs if r["driving"].get("leader_distance_median")]
        by_theta.append({"theta": t, "n": len(rs), "zeta_mean": float(z.mean()), "zeta_std": float(z.std()),
                         "lane_changes_mean": float(np.mean(lc)),
                         "leader_distance_median": float(np.median(gap)) if gap else None,
                         "speed_mean": float(np.mean([r["driving"].get("speed_mean", math.nan) for r in rs])),
                         "collisions": int(sum(r["bridge"]["collisions"] for r in rs))})
    by_condition, flat = [], 0
    groups: dict[tuple, list[dict]] = {}
    for r in records:
        if r.get("zeta") is not None:
            c = r["cell"]
            groups.setdefault((c["lanes"], c["density"], c["seed"]), []).append(r)
    within_num = within_den = 0.0
    for (lanes, density, seed), rs in sorted(groups.items(), key=lambda kv: kv[0][2]):
        t = np.array([r["cell"]["theta"] for r in rs])
        z = np.array([r["zeta"] for r in rs])
        spread = float(np.ptp(z))
        flat += spread < 1e-6
        slope = None
        if np.ptp(t) > 0:
            slope = float(np.sum((t - t.mean()) * (z - z.mean())) / np.sum((t - t.mean()) ** 2))
            within_num += float(np.sum((t - t.mean()) * (z - z.mean())))
            within_den += float(np.sum((t - t.mean()) ** 2))
        by_condition.append({"lanes": lanes, "density": density, "seed": seed, "n": len(rs),
                             "test": seed in test_seeds, "zeta_min": float(z.min()), "zeta_max": float(z.max()),
                             "dzeta_dtheta": slope, "spearman": _spearman(t, z),
                             "lane_changes": int(sum(r["driving"].get("lane_changes", 0) for r in rs)),
                             "collisions": int(sum(r["bridge"]["collisions"] for r in rs))})
    within = within_num / within_den if within_den > 0 else None
    if flat:
        warnings.append(f"FLAT IN {flat} OF {len(groups)} TRAFFIC CONDITIONS: there the ego's zeta is the same for "
                        f"every theta (it never drove differently); the zeta differences are between traffic "
                        f"conditions, not between thetas")
    summary = {
        "n_train": int(len(train)), "n_test": int(len(test)), "n_unscored": sum(r.get("zeta") is None for r in records),
        "beta1": m.beta1, "beta0": m.beta0, "r2": m.r2, "thresholds": list(m.thresholds),
        "centers": [list(c) for c in m.centers], "classes": list(m.classes),
        "spearman_train": _spearman(train[:, 0], train[:, 1]),
        "zeta_range_train": [float(train[:, 0].min()), float(train[:, 0].max())],
        "test": test_stats, "by_theta": by_theta, "by_condition": by_condition,
        "dzeta_dtheta_within_conditions": within, "flat_conditions": int(flat), "warnings": warnings,
    }
    note = ("Calibration (experiments/calibration.py): the planner drove the ego on 'highway' with a fixed theta per run; "
            "zeta is the ego's windowed-mean CMetric over the run; humans neutral (theta 0) in the planner's game. "
            + ("Lane choice: on (planner/lane_choice.py). " if (grid or {}).get("settings", {}).get("lane_choice", True)
               else "Lane choice: off (the ego keeps its lane). "))
    if warnings:
        note += "WARNING: " + " | ".join(warnings) + ". "
    if within is not None:
        note += (f"Within one traffic condition zeta changes by {within:+.4f} per unit of theta "
                 f"(the paper's line implies {1 / -0.76:+.2f}). ")
    if test_stats:
        r2t = test_stats["r2"]
        note += (f"Held-out seeds {sorted(test_seeds)}: R^2 {r2t:.3f}, " if r2t is not None else "") + \
                f"theta RMSE {test_stats['rmse_theta']:.2f}."
    prov = dict(m.provenance)
    prov["notes"] = note.strip()
    prov["warnings"] = warnings
    prov["test"] = test_stats
    prov["by_theta"] = by_theta
    prov["by_condition"] = by_condition
    prov["dzeta_dtheta_within_conditions"] = within
    risk_map = dataclasses.replace(m, provenance=prov)
    return Calibration(risk_map, train, test, summary)
