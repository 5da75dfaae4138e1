"""The map M fitted on drivers of known aggressiveness: SUMO's human population (``riskgame calibrate
--source population``).

Chandra et al. (ICRA 2022, Fig. 3a) fit ``theta = beta1 zeta + beta0`` and four KMeans classes on
drivers whose theta is known. The planner-driven version of that (``experiments.calibration``: the
ego drives with a fixed theta and is scored) is flat on our closed loop (``docs/calibration.md``):
the ego's zeta follows its traffic, not its theta. Here the drivers of known risk attitude are SUMO's
humans instead. Each has an aggressiveness ``a`` (``sumo_scenarios.population``), and the
experiments fix what it means as a theta (``experiments.truth``)::

    theta_true(a) = M_paper(3 + 5 a)      (the paper's line on the driver's nominal zeta)

A calibration run is a SUMO scene of the CMetric validation (``experiments.cmetric_validation``:
highway with 2-4 lanes at two densities, and the merge), simulated without an ego and scored with
the online estimator (``score_log``: the definition, window and stride the service uses). Every
human whose estimate reaches ``CMetricParams.min_confidence`` (the planner uses no other) is a
point ``(zeta, theta_true(a))``. The line is a least-squares fit, the classes a KMeans (k = 4) on
zeta alone, as for the planner-driven calibration (``models.risk_map.fit_risk_map``; its boundaries
are the midpoints between the cluster centres).

Seeds: SUMO seeds from 300 (the planner calibration uses 0-7, the validation table 100-147, the
CMetric tuning 200-247, the theta-vs-cmetric experiment 1000-1019). The runs of the last seed
repetition are held out of the fit and scored: R^2, Spearman and the 4-class accuracy against the
experiments' true class (``experiments.truth.true_class``). highway-env drivers, another simulator,
can be scored beside them (``--sources``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from riskgame.models.risk_map import RiskMap

FIRST_SEED = 300  # SUMO seeds of the population calibration (module docstring)
FIRST_HIGHWAYENV_SEED = 2000  # highway-env seeds scored beside the fit (the validation uses 0-35, tuning 1000-1035)
SOURCES = ("sumo-highway", "sumo-merge")  # fitted on; highway-env may be scored beside (never fitted)


@dataclass(frozen=True)
class PopulationPoint:
    """One human: its run's source and seed, measured zeta, confidence and true aggressiveness a."""

    source: str
    seed: int
    condition: str
    zeta: float
    confidence: float
    aggressiveness: float

    @property
    def theta_true(self) -> float:
        from .truth import theta_of_aggressiveness

        return theta_of_aggressiveness(self.aggressiveness)


@dataclass(frozen=True)
class PopulationCalibration:
    """The fitted map and how it scores: ``summary`` is JSON-able (fit, held-out and per-source figures)."""

    risk_map: RiskMap
    train: np.ndarray  # [N, 2] (zeta, theta_true) of the fitted humans
    test: np.ndarray  # [M, 2] of the held-out SUMO humans
    summary: dict


def plan_population_runs(seeds_per_condition: int = 6, *, sources: Sequence[str] = SOURCES,
                         first_seed: int = FIRST_SEED) -> list:
    """The validation scenes (``cmetric_validation.plan_runs``) on the calibration's own seeds."""
    from .cmetric_validation import plan_runs

    if seeds_per_condition < 2:
        raise ValueError("seeds_per_condition must be at least 2 (the last repetition is held out)")
    return plan_runs(seeds_per_condition, sources=sources, first_seed=first_seed)


def held_out_seeds(runs: Sequence, seeds_per_condition: int) -> frozenset:
    """(source, seed) of the runs of the last repetition: every condition once."""
    per_rep = len(runs) // seeds_per_condition
    return frozenset((r.source, r.seed) for r in runs[(seeds_per_condition - 1) * per_rep:])


def population_points(records: Sequence[dict], min_confidence: float) -> list[PopulationPoint]:
    """Every scored human of the validation ``records`` whose confidence reaches ``min_confidence``."""
    pts = []
    for rec in records:
        run = rec["run"]
        for h in rec["humans"]:
            if h["zeta"] is None or h["confidence"] < min_confidence:
                continue
            pts.append(PopulationPoint(run["source"], int(run["seed"]), rec["condition"], float(h["zeta"]),
                                       float(h["confidence"]), float(h["aggressiveness"])))
    return pts



def score_points(risk_map, points: Sequence[PopulationPoint]) -> dict:
    """How ``risk_map`` predicts ``points``: n, R^2 and RMSE of theta, Spearman(zeta, a), the k-class
    accuracy against the true class (``truth.true_class``) and the accuracy of the side (aggressive or
    conservative), each beside chance (the largest true class' share)."""
    from .calibration import _spearman
    from .truth import true_class

    if not points:
        return {"n": 0}
    z = np.array([p.zeta for p in points])
    t = np.array([p.theta_true for p in points])
    a = np.array([p.aggressiveness for p in points])
    pred = np.array([risk_map.theta(v)[0] for v in z])
    ss_res, ss_tot = float(np.sum((t - pred) ** 2)), float(np.sum((t - t.mean()) ** 2))
    true = [true_class(v) for v in a]
    est = [risk_map.classify(v) for v in z]
    names = list(risk_map.classes)
    half = len(names) // 2
    side = [(names.index(e) >= half) == (names.index(c) >= half) for e, c in zip(est, true)]
    shares = [true.count(c) / len(true) for c in names]
    return {"n": len(points), "r2": None if ss_tot == 0 else 1.0 - ss_res / ss_tot,
            "rmse_theta": math.sqrt(ss_res / len(points)), "spearman_zeta_a": _spearman(z, a),
            "class_accuracy": float(np.mean([e == c for e, c in zip(est, true)])),
            "class_chance": float(max(shares)), "side_accuracy": float(np.mean(side)),
            "true_class_counts": {c: true.count(c) for c in names}}


def fit_population(records: Sequence[dict], test: frozenset = frozenset(), *, extra: Sequence[dict] = (),
                   min_confidence: float | None = None, command: str | None = None, run_info: dict | None = None,
                   window_s: float = 5.0, stride_s: float = 1.0, definition: str = "driver") -> PopulationCalibration:
    """Fit M on the humans of ``records`` whose (source, seed) is not in ``test``; score it on those that
    are, and on ``extra`` (records of another simulator, never fitted), per source.

    ``min_confidence``: None takes ``CMetricParams().min_confidence``, the planner's threshold.
    """
    from riskgame.models.cmetric import CMetricParams
    from riskgame.models.risk_map import fit_risk_map

    if min_confidence is None:
        min_confidence = CMetricParams().min_confidence
    pts = population_points(records, min_confidence)
    train = [p for p in pts if (p.source, p.seed) not in test]
    held = [p for p in pts if (p.source, p.seed) in test]
    if len(train) < 8:
        raise ValueError(f"need at least 8 confidently scored humans to fit, got {len(train)}")
    seeds_info = {"scenarios": sorted({p.source for p in train}),
                  "train_seeds": sorted({p.seed for p in train}), "test_seeds": sorted({s for _, s in test}),
                  "humans_train": len(train), "humans_test": len(held), "min_confidence": min_confidence,
                  "runs": run_info}
    notes = ("Fitted on SUMO humans of known aggressiveness a, theta_true(a) = M_paper(3 + 5 a) "
             "(experiments/truth.py), not on planner-driven runs (those are flat: docs/calibration.md). "
             "Classes: KMeans on zeta (k = 4).")
    m = fit_risk_map([p.zeta for p in train], [p.theta_true for p in train], seeds_info, features="zeta",
                     command=command, notes=notes, source="population calibration",
                     cmetric={"definition": definition, "window_s": window_s, "stride_s": stride_s})
    extra_pts = population_points(extra, min_confidence)
    by_source = {}
    for src in sorted({p.source for p in pts} | {p.source for p in extra_pts}):
        by_source[src] = {"train": score_points(m, [p for p in train if p.source == src]),
                          "test": score_points(m, [p for p in held + extra_pts if p.source == src])}
    summary = {"fit": {"beta1": m.beta1, "beta0": m.beta0, "r2": m.r2, "thresholds": list(m.thresholds),
                       "centers": [list(c) for c in m.centers]},
               "train": score_points(m, train), "test": score_points(m, held),
               "other_simulator": score_points(m, extra_pts) if extra_pts else None,
               "by_source": by_source, "min_confidence": min_confidence,
               "humans_below_confidence": sum(1 for r in list(records) + list(extra) for h in r["humans"]
                                              if h["zeta"] is None or h["confidence"] < min_confidence)}
    return PopulationCalibration(m, _pairs(train), _pairs(held), summary)


def _pairs(points: Sequence[PopulationPoint]) -> np.ndarray:
    """[N, 2] (zeta, theta_true) of ``points``."""
    return np.array([(p.zeta, p.theta_true) for p in points], dtype=float).reshape(-1, 2)



def run_population(seeds_per_condition: int = 6, *, other_simulator: bool = False, jobs: int = 1, cache_dir=None,
                   scheduler: str | None = None, progress: bool = False, command: str | None = None,
                   duration_s: float = 60.0):
    """Simulate and score the population runs on the project's sweep engine (cached per run in
    ``cache_dir``), then fit (``fit_population``). ``other_simulator``: also score highway-env drivers
    (the same seeds per condition, never fitted). Returns ``(PopulationCalibration, runs, stats, records)``:
    the runs simulated (SUMO first), the sweep's ``SweepStats`` and every run's scored record."""
    import dataclasses

    from .cmetric_validation import ValidationSettings, plan_runs, sweep_validation

    settings = dataclasses.replace(ValidationSettings(), duration_s=float(duration_s))
    runs = plan_population_runs(seeds_per_condition)
    he = plan_runs(seeds_per_condition, sources=("highway-env",), first_he_seed=FIRST_HIGHWAYENV_SEED) \
        if other_simulator else []
    records, _, stats = sweep_validation(runs + he, settings, jobs=jobs, cache_dir=cache_dir, scheduler=scheduler,
                                         progress=progress)
    sumo, extra = records[:len(runs)], records[len(runs):]
    info = {"seeds_per_condition": seeds_per_condition, "first_seed": FIRST_SEED,
            "highway_env_first_seed": FIRST_HIGHWAYENV_SEED if other_simulator else None,
            "duration_s": settings.duration_s, "window_s": settings.window_s, "stride_s": settings.stride_s,
            "conditions": sorted({r.condition for r in runs + he})}
    cal = fit_population(sumo, held_out_seeds(runs, seeds_per_condition), extra=extra, command=command,
                         run_info=info, window_s=settings.window_s, stride_s=settings.stride_s,
                         definition=settings.definition)
    return cal, runs + he, stats, records
