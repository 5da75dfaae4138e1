"""Validation of CMetric against ground truth: simulated drivers whose aggressiveness is known.

Three populations, each scored through a public reader (the path real data takes):

* ``sumo-highway``: the ``highway`` scenario, SUMO drives every vehicle (no ego, no planner);
  each human's true aggressiveness ``a`` in [0, 1] sets its vType (``sumo_scenarios.population``).
  Read back with ``read_log``.
* ``sumo-merge``: the ``merge`` scenario with background traffic, SUMO driving the ego too (the ego
  has no truth and is not scored). Read back with ``read_log``.
* ``highway-env``: a second, independent simulator (``experiments/highwayenv_population.py``:
  IDM/MOBIL drivers between a defensive and an aggressive class), written as NGSIM and read back
  with ``read_ngsim``. Needs the optional ``validation`` extra; without it those runs are skipped
  and the report says why.

Each human's zeta is ``score_log`` over its run (the one estimator: same windows and aggregation as
online), for the chosen definition and for the paper definition beside it. Trivial baselines from
the same log (one window over the whole run, ``models.cmetric_driver.driver_signals``): the mean
speed; the speed against the own lane's flow; the lane-change count; the time headway to the lane
leader (median, negated: shorter is more aggressive). The baselines' lane mates and leader are those
within 100 m (``BASELINE_PARAMS``), fixed whatever CMetric's own radii. A learned combination (scikit-learn logistic
regression on the six driver indicators, standardised) is fitted on the SUMO runs only and
applied to the highway-env runs (on SUMO it is in-sample, and marked so).

Per condition (population x lanes x density, pooled over its seeds): Spearman's rho between ``a``
and each score, and the ROC AUC of the score separating the most aggressive third (``a`` above the
condition's upper tercile) from the least aggressive third. The definition's tuning used SUMO seeds
200-211 (``models/cmetric_driver.py``); validation seeds start at 100 (SUMO) and 0 (highway-env).

``fastlane_run`` is the scene of the fast-lane check: three dense lanes, the left one with a higher
speed limit, every driver of the same aggressiveness.

Runs are cells of the project's one sweep engine (``experiments/sweep.py``, Dask, the engine of
``riskgame reproduce``): ``sweep_validation``; each cell's result is cached, keyed by the run, the
settings and a fingerprint of the scoring code. Pure functions otherwise; ``service/cli/validate.py``
is the command.
"""

from __future__ import annotations

import datetime as _dt
import shutil
import tempfile
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

SCHEMA = "riskgame.cmetric_validation/2"
SOURCES = ("sumo-highway", "sumo-merge", "highway-env")
BASELINES = ("mean_speed", "speed_vs_lane", "lane_changes", "time_headway")
SCORES = ("zeta", "zeta_paper") + BASELINES + ("learned",)


@dataclass(frozen=True, order=True)
class ValidationRun:
    """One simulated scene: ``source`` (``SOURCES``), seed, lanes, density [veh/km/lane], humans."""

    source: str
    seed: int
    lanes: int
    density: float
    humans: int

    @property
    def condition(self) -> str:
        return f"{self.source} lanes {self.lanes} density {self.density:g}"

    @property
    def key(self) -> str:
        return f"{self.source}_lanes{self.lanes}_dens{self.density:g}_seed{self.seed}"


@dataclass(frozen=True)
class ValidationSettings:
    duration_s: float = 60.0  # [s] simulated per SUMO run
    highwayenv_duration_s: float = 40.0  # [s] simulated per highway-env run
    window_s: float = 5.0  # [s] CMetric window
    stride_s: float = 1.0  # [s] CMetric window stride
    definition: str = "driver"  # CMetric definition under test (the paper one is scored beside it)


# the small-but-meaningful default set, and the full set (--full)
SUMO_LANES = (2, 3, 4)
SUMO_DENSITIES = (15.0, 40.0)
MERGE_DENSITIES = (20.0, 35.0)
HIGHWAYENV_LANES = (2, 3, 4)
HIGHWAYENV_DENSITIES = (15.0, 35.0)
SUMO_HUMANS = 20
MERGE_HUMANS = 10
HIGHWAYENV_VEHICLES = 24


def plan_runs(seeds_per_condition: int = 2, *, sources: Sequence[str] = SOURCES, first_seed: int = 100,
              sumo_lanes: Sequence[int] = SUMO_LANES, sumo_densities: Sequence[float] = SUMO_DENSITIES,
              merge_densities: Sequence[float] = MERGE_DENSITIES, he_lanes: Sequence[int] = HIGHWAYENV_LANES,
              he_densities: Sequence[float] = HIGHWAYENV_DENSITIES, first_he_seed: int = 0) -> list[ValidationRun]:
    """Every condition of the chosen sources with ``seeds_per_condition`` consecutive seeds each.

    SUMO seeds start at ``first_seed`` (100: held out from the calibration, seeds 0-7, and the
    tuning, 200-211) and count up over all SUMO runs; highway-env seeds start at ``first_he_seed``.
    """
    unknown = sorted(set(sources) - set(SOURCES))
    if unknown:
        raise ValueError(f"unknown source(s) {', '.join(unknown)} (known: {', '.join(SOURCES)})")
    runs: list[ValidationRun] = []
    seed = first_seed
    he_seed = first_he_seed
    for k in range(seeds_per_condition):
        if "sumo-highway" in sources:
            for lanes in sumo_lanes:
                for d in sumo_densities:
                    runs.append(ValidationRun("sumo-highway", seed, int(lanes), float(d), SUMO_HUMANS))
                    seed += 1
        if "sumo-merge" in sources:
            for d in merge_densities:
                runs.append(ValidationRun("sumo-merge", seed, 2, float(d), MERGE_HUMANS))
                seed += 1
        if "highway-env" in sources:
            for lanes in he_lanes:
                for d in he_densities:
                    runs.append(ValidationRun("highway-env", he_seed, int(lanes), float(d), HIGHWAYENV_VEHICLES))
                    he_seed += 1
    return runs


# --------------------------------------------------------------------------------------------------
# scoring one run


def _baseline_params():
    from riskgame.models.cmetric import CMetricParams

    return CMetricParams(flow_radius=100.0, leader_radius=100.0)


BASELINE_PARAMS = _baseline_params()
"""The trivial baselines' lane mates and lane leader: within 100 m, fixed (not the tuned CMetric radii),
so that the baselines stay the same definitions whatever CMetric's parameters."""


def baselines(log, params) -> dict[str, dict[str, float]]:
    """The trivial baselines of every vehicle of ``log`` (module docstring), one window over the whole log."""
    from riskgame.models.cmetric import _lane_changes
    from riskgame.models.cmetric_driver import driver_signals

    win = log.to_window()
    sig = driver_signals(win, params)
    changes = (_lane_changes(win.lane, win.road) != 0).sum(axis=0)
    out = {}
    for c, vid in enumerate(win.ids):
        dv = sig.dv[:, c][np.isfinite(sig.dv[:, c])]
        hw = sig.headway[:, c][np.isfinite(sig.headway[:, c])]
        out[vid] = {"mean_speed": float(np.nanmean(win.speed[:, c])),
                    "speed_vs_lane": float(dv.mean()) if dv.size else 0.0,
                    "lane_changes": float(changes[c]),
                    "time_headway": -float(np.median(hw)) if hw.size else -10.0}
    return out


def score_trajectories(log, truth: dict[str, float], settings: ValidationSettings) -> list[dict]:
    """Every human of ``truth``: its zeta (definition under test and paper), confidence, indicators, baselines."""
    from riskgame.models.cmetric import CMetricParams, score_log

    params = CMetricParams(definition=settings.definition)
    scores = score_log(log, params, window_s=settings.window_s, stride_s=settings.stride_s)
    paper = score_log(log, CMetricParams(definition="paper"), window_s=settings.window_s, stride_s=settings.stride_s)
    driver = scores if settings.definition == "driver" else score_log(
        log, CMetricParams(), window_s=settings.window_s, stride_s=settings.stride_s)
    base = baselines(log, BASELINE_PARAMS)
    humans = []
    for vid, a in sorted(truth.items()):
        s = scores.get(vid)
        humans.append({"id": vid, "aggressiveness": float(a),
                       "zeta": None if s is None else s.zeta,
                       "confidence": 0.0 if s is None else s.confidence,
                       "windows": 0 if s is None else s.windows,
                       "zeta_paper": None if vid not in paper else paper[vid].zeta,
                       "indicators": {} if vid not in driver else dict(driver[vid].indicators),
                       "baselines": base.get(vid, {})})
    return humans


def score_run(run: ValidationRun, settings: ValidationSettings = ValidationSettings()) -> dict:
    """Simulate one run and score every human. SUMO runs need their own process (libsumo): run it as a
    sweep cell (``run_cell``)."""
    t0 = time.perf_counter()
    tmp = tempfile.mkdtemp(prefix=f"riskgame-validate-{run.key}-")
    collisions = None
    try:
        if run.source == "highway-env":
            from riskgame.experiments.highwayenv_population import HighwayEnvRun, run_to_ngsim
            from riskgame.models.trajectory_io import read_ngsim

            path, truth = run_to_ngsim(HighwayEnvRun(run.seed, run.lanes, run.density, run.humans,
                                                     settings.highwayenv_duration_s), tmp)
            log = read_ngsim(path)
        else:
            from riskgame.models.trajectory_io import read_log
            from riskgame.sumo_scenarios import run_headless

            name = "highway" if run.source == "sumo-highway" else "merge"
            params = {"density": run.density, "duration_s": settings.duration_s, "humans": run.humans}
            if name == "highway":
                params["lanes"] = run.lanes
            res = run_headless(name, seed=run.seed, log_dir=tmp, controller=None, scenario_params=params)
            truth = res.scenario.true_aggressiveness()
            collisions = res.counters.collisions
            log = read_log(f"{tmp}/trajectories.csv")
        humans = score_trajectories(log, truth, settings)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return {"run": asdict(run), "key": run.key, "condition": run.condition, "humans": humans,
            "collisions": collisions, "wall_s": round(time.perf_counter() - t0, 3)}


CELL_KIND = "cmetric_validation"  # the sweep's cell kind (experiments/cells.py)
SCORING_SOURCES = ("models/cmetric.py", "models/cmetric_driver.py", "models/_cmetric_kernels.py",
                   "models/trajectory.py", "models/trajectory_io.py", "experiments/cmetric_validation.py",
                   "experiments/highwayenv_population.py")
"""Files (under the package) whose source a cell's result depends on, besides the simulators."""


def scoring_fingerprint() -> str:
    """16 hex digits of the SHA-256 of ``SCORING_SOURCES``: part of every cell, so a cached result is
    reused only while the code that scores it is unchanged."""
    import hashlib

    root = Path(__file__).resolve().parent.parent
    h = hashlib.sha256()
    for rel in SCORING_SOURCES:
        h.update(rel.encode())
        h.update((root / rel).read_bytes())
    return h.hexdigest()[:16]


def validation_cells(runs: Sequence[ValidationRun], settings: ValidationSettings = ValidationSettings(), *,
                     fastlane: bool = False) -> list:
    """The sweep cells: one per run (``score_run``), and the fast-lane scene last if ``fastlane``."""
    from .cells import Cell

    code = scoring_fingerprint()
    cells = [Cell(CELL_KIND, {"task": "run", "run": asdict(r), "settings": asdict(settings), "code": code})
             for r in runs]
    if fastlane:
        cells.append(Cell(CELL_KIND, {"task": "fastlane", "seed": 0, "code": code}))
    return cells


def run_cell(params: dict) -> dict:
    """One cell (``validation_cells``): a run scored (``score_run``), or the fast-lane scene scored with
    both definitions (``{"fastlane": {definition: fastlane_ranking}}``). Needs its own process (libsumo)."""
    if params["task"] == "fastlane":
        t0 = time.perf_counter()
        from riskgame.models.cmetric import CMetricParams
        from riskgame.models.trajectory_io import read_log

        tmp = tempfile.mkdtemp(prefix="riskgame-fastlane-")
        try:
            fastlane_run(int(params["seed"]), tmp)
            log = read_log(Path(tmp) / "trajectories.csv")
            ranks = {d: fastlane_ranking(log, CMetricParams(definition=d)) for d in ("driver", "paper")}
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        return {"fastlane": ranks, "wall_s": round(time.perf_counter() - t0, 3)}
    return score_run(ValidationRun(**params["run"]), ValidationSettings(**params["settings"]))


def sweep_validation(runs: Sequence[ValidationRun], settings: ValidationSettings = ValidationSettings(), *,
                     fastlane: bool = False, jobs: int = 1, cache_dir=None, scheduler: str | None = None,
                     progress: bool = False):
    """Every run (and the fast-lane scene) as cells of the project's one sweep engine
    (``experiments.sweep.run_sweep``, Dask): ``jobs`` local worker processes, or an existing
    ``scheduler``. Results are cached per cell in ``cache_dir`` (None: a temporary folder, removed
    after), keyed by the run, the settings and ``scoring_fingerprint``.

    Returns ``(records, fastlane, stats)``: the run records in the order of ``runs``, the fast-lane
    rankings (None unless ``fastlane``), the ``SweepStats``.
    """
    from .sweep import run_sweep

    if jobs < 1:
        raise ValueError("jobs must be at least 1")
    cells = validation_cells(runs, settings, fastlane=fastlane)
    tmp = None
    if cache_dir is None:
        cache_dir = tmp = tempfile.mkdtemp(prefix="riskgame-validate-cache-")
    try:
        results, stats = run_sweep(cells, cache_dir, scheduler=scheduler, workers=max(1, min(jobs, len(cells))),
                                   progress=progress, desc="validation")
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    fast = results.pop()["fastlane"] if fastlane else None
    return results, fast, stats


def run_all(runs: Sequence[ValidationRun], settings: ValidationSettings = ValidationSettings(), *, jobs: int = 1,
            progress: bool = False, cache_dir=None, scheduler: str | None = None) -> list[dict]:
    """The records of ``runs`` in their order (``sweep_validation`` without the fast-lane scene)."""
    return sweep_validation(runs, settings, jobs=jobs, progress=progress, cache_dir=cache_dir,
                            scheduler=scheduler)[0]


# --------------------------------------------------------------------------------------------------
# evaluation


def _rho(a, z) -> float | None:
    from scipy.stats import spearmanr

    a, z = np.asarray(a, float), np.asarray(z, float)
    if a.size < 3 or np.ptp(a) == 0 or np.ptp(z) == 0:
        return None
    return float(spearmanr(a, z).statistic)


def _auc(a, z) -> float | None:
    """ROC AUC of ``z`` separating the upper from the lower tercile of ``a``."""
    from sklearn.metrics import roc_auc_score

    a, z = np.asarray(a, float), np.asarray(z, float)
    if a.size < 3:
        return None
    lo, hi = np.quantile(a, [1 / 3, 2 / 3])
    sel = (a <= lo) | (a >= hi)
    labels = (a[sel] >= hi).astype(int)
    if not 0 < labels.sum() < labels.size:
        return None
    return float(roc_auc_score(labels, z[sel]))


def _score_value(h: dict, name: str) -> float | None:
    if name in ("zeta", "zeta_paper", "learned"):
        return h.get(name)
    return h.get("baselines", {}).get(name)


def fit_learned(records: Sequence[dict]):
    """Logistic regression of "above the median aggressiveness of its condition" on the driver
    indicators of the SUMO humans of ``records``; None without SUMO humans. Returns (model, names)."""
    from sklearn.linear_model import LogisticRegression
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    from riskgame.models.cmetric_driver import INDICATORS

    X, y = [], []
    by_cond: dict[str, list] = {}
    for rec in records:
        if not rec["run"]["source"].startswith("sumo"):
            continue
        for h in rec["humans"]:
            if h["indicators"]:
                by_cond.setdefault(rec["condition"], []).append(h)
    for hs in by_cond.values():
        med = np.median([h["aggressiveness"] for h in hs])
        for h in hs:
            X.append([h["indicators"][k] for k in INDICATORS])
            y.append(int(h["aggressiveness"] > med))
    if len(set(y)) < 2:
        return None
    model = make_pipeline(StandardScaler(), LogisticRegression(C=1.0)).fit(np.asarray(X), np.asarray(y))
    return model


def apply_learned(records: Sequence[dict], model) -> None:
    """Set ``learned`` (the model's decision function) on every human with indicators, in place."""
    from riskgame.models.cmetric_driver import INDICATORS

    for rec in records:
        for h in rec["humans"]:
            h["learned"] = (None if model is None or not h["indicators"] else
                            float(model.decision_function(np.asarray([[h["indicators"][k] for k in INDICATORS]]))[0]))


@dataclass
class ValidationResult:
    """Per condition (and pooled per source) ``{score: {"rho", "auc"}}`` with ``n``; the targets' verdicts."""

    conditions: dict = field(default_factory=dict)  # condition -> {"n", "source", "scores": {name: {rho, auc}}}
    n: int = 0
    n_unscored: int = 0
    learned_coefficients: dict | None = None

    def to_json(self) -> dict:
        return asdict(self)

    def verdict(self, condition: str) -> dict:
        """Targets on one condition: rho >= 0.8, AUC >= 0.9, and at least the best trivial baseline."""
        c = self.conditions[condition]["scores"]
        z = c["zeta"]
        best_rho = max((c[b]["rho"] for b in BASELINES if c[b]["rho"] is not None), default=None)
        best_auc = max((c[b]["auc"] for b in BASELINES if c[b]["auc"] is not None), default=None)
        ok = lambda x, t: x is not None and x >= t  # noqa: E731
        return {"rho_target": ok(z["rho"], 0.8), "auc_target": ok(z["auc"], 0.9),
                "beats_baselines": (z["rho"] is not None and best_rho is not None and z["rho"] >= best_rho - 1e-12
                                    and z["auc"] is not None and best_auc is not None and z["auc"] >= best_auc - 1e-12),
                "best_baseline_rho": best_rho, "best_baseline_auc": best_auc}


def evaluate(records: Sequence[dict], *, learned: bool = True) -> ValidationResult:
    """Spearman rho and tercile AUC of every score, per condition and pooled per source."""
    if learned:
        model = fit_learned(records)
        apply_learned(records, model)
    else:
        model = None
    groups: dict[str, list] = {}
    unscored = 0
    for rec in records:
        for h in rec["humans"]:
            if h["zeta"] is None:
                unscored += 1
                continue
            groups.setdefault(rec["condition"], []).append((rec["run"]["source"], h))
            groups.setdefault(f"{rec['run']['source']} (all)", []).append((rec["run"]["source"], h))
    res = ValidationResult(n=sum(len(v) for k, v in groups.items() if not k.endswith("(all)")), n_unscored=unscored)
    for cond in sorted(groups):
        hs = [h for _, h in groups[cond]]
        a = [h["aggressiveness"] for h in hs]
        scores = {}
        for name in SCORES:
            vals = [_score_value(h, name) for h in hs]
            if any(v is None for v in vals):
                scores[name] = {"rho": None, "auc": None}
                continue
            scores[name] = {"rho": _rho(a, vals), "auc": _auc(a, vals)}
        res.conditions[cond] = {"n": len(hs), "source": groups[cond][0][0], "scores": scores}
    if model is not None:
        from riskgame.models.cmetric_driver import INDICATORS

        lr = model[-1]
        res.learned_coefficients = {k: float(c / s) for k, c, s in zip(INDICATORS, lr.coef_[0], model[0].scale_)}
    return res


# --------------------------------------------------------------------------------------------------
# the fast-lane scene


FASTLANE_SPEEDS = (25.0, 25.0, 36.0)  # [m/s] speed limit per lane, 0 = rightmost: the left lane is faster


def fastlane_run(seed: int, log_dir: str | Path, *, humans: int = 30, density: float = 40.0,
                 duration_s: float = 40.0, aggressiveness: float = 0.5):
    """A dense three-lane SUMO highway whose left lane is faster for every car (``FASTLANE_SPEEDS``).

    The ``highway`` scenario's vehicles and routes (all humans of the same ``aggressiveness``) on a
    net built from the same nodes with per-lane speed limits. Returns the log directory; the run
    log is ``trajectories.csv`` there. Needs its own process (libsumo).
    """
    import xml.etree.ElementTree as ET

    from riskgame.sumo_scenarios import BridgeConfig, CoSimulation, make_scenario, run_loop
    from riskgame.sumo_scenarios.netbuild import build_net
    from riskgame.sumo_scenarios.scenarios import DATA_DIR, NETCONVERT_OPTIONS

    log_dir = Path(log_dir)
    log_dir.mkdir(parents=True, exist_ok=True)
    scenario = make_scenario("highway", seed, lanes=len(FASTLANE_SPEEDS), humans=humans, density=density,
                             duration_s=duration_s, aggressiveness=aggressiveness, out_dir=log_dir)
    edges = log_dir / "fastlane.edg.xml"
    lanes = "".join(f'<lane index="{k}" speed="{v:.1f}"/>' for k, v in enumerate(FASTLANE_SPEEDS))
    edges.write_text('<?xml version="1.0" encoding="UTF-8"?>\n<edges><edge id="hw" from="hw_start" to="hw_end" '
                     f'priority="3" numLanes="{len(FASTLANE_SPEEDS)}" speed="{min(FASTLANE_SPEEDS):.1f}" width="3.2" '
                     f'spreadType="center">{lanes}</edge></edges>\n')
    net = build_net("highway-fastlane", {"--node-files": DATA_DIR / "highway" / "highway.nod.xml",
                                         "--edge-files": edges}, NETCONVERT_OPTIONS)
    tree = ET.parse(scenario.files.cfg)
    tree.getroot().find("input/net-file").set("value", str(net))
    tree.write(scenario.files.cfg, encoding="UTF-8", xml_declaration=True)
    with CoSimulation(scenario, log_dir, BridgeConfig()) as sim:
        run_loop(sim, None, scenario.steps)
    return log_dir


def fastlane_ranking(log, params, *, window_s: float = 5.0, stride_s: float = 1.0, fast_lane: int = 2,
                     share: float = 0.9) -> dict:
    """How the drivers who kept to the fast lane rank: AUC of zeta for "fast-lane driver" vs the others.

    A fast-lane driver spent at least ``share`` of its frames in ``fast_lane``. With drivers of
    equal aggressiveness, 0.5 is the right answer and 1.0 means the lane is scored, not the driver.
    """
    from sklearn.metrics import roc_auc_score

    from riskgame.models.cmetric import score_log

    scores = score_log(log, params, window_s=window_s, stride_s=stride_s)
    fast, z = [], []
    for k, vid in enumerate(log.ids):
        s = scores[vid]
        if s.zeta is None:
            continue
        lanes = log.lane[log.vehicle == k]
        fast.append(bool(np.mean(lanes == fast_lane) >= share))
        z.append(s.zeta)
    fast, z = np.asarray(fast), np.asarray(z)
    auc = float(roc_auc_score(fast, z)) if 0 < fast.sum() < fast.size else None
    return {"auc_fast_lane": auc, "n_fast": int(fast.sum()), "n": int(fast.size),
            "zeta_fast_mean": float(z[fast].mean()) if fast.any() else None,
            "zeta_other_mean": float(z[~fast].mean()) if (~fast).any() else None}


# --------------------------------------------------------------------------------------------------
# figure and report


def plot_validation(records: Sequence[dict], result: ValidationResult, path) -> Path:
    """PNG: zeta against true aggressiveness, one panel per source."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    sources = [s for s in SOURCES if any(r["run"]["source"] == s for r in records)]
    fig = Figure(figsize=(4.0 * max(len(sources), 1), 3.6), dpi=110)
    FigureCanvasAgg(fig)
    for k, src in enumerate(sources):
        ax = fig.add_subplot(1, len(sources), k + 1)
        conds = sorted({r["condition"] for r in records if r["run"]["source"] == src})
        for m, cond in enumerate(conds):
            pts = [(h["aggressiveness"], h["zeta"]) for r in records if r["condition"] == cond
                   for h in r["humans"] if h["zeta"] is not None]
            if pts:
                p = np.asarray(pts)
                ax.scatter(p[:, 0], p[:, 1], s=10, alpha=0.7, color=f"C{m}", label=cond.replace(src + " ", ""))
        allc = result.conditions.get(f"{src} (all)", {}).get("scores", {}).get("zeta", {})
        rho = "n/a" if allc.get("rho") is None else f"{allc['rho']:.2f}"
        ax.set_title(f"{src}: pooled rho {rho}", fontsize=8)
        ax.set_xlabel("true aggressiveness a", fontsize=8)
        ax.set_ylabel("zeta (score_log)", fontsize=8)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=5.5, loc="upper left")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, format="png")
    return path


def report_markdown(result: ValidationResult, runs: Sequence[ValidationRun], settings: ValidationSettings,
                    command: str, wall_s: float, figure: str | None, json_path: str | None,
                    skipped: str | None = None, fastlane: dict | None = None) -> str:
    """The generated part of docs/cmetric_validation.md."""
    from riskgame.models.risk_map import _package_version

    def f(x, nd=2):
        return "n/a" if x is None else f"{x:.{nd}f}"

    lines = [
        "# CMetric validation against known aggressiveness",
        "",
        f"Definition under test: `{settings.definition}`; zeta = `score_log` over {settings.window_s:g} s windows, "
        f"stride {settings.stride_s:g} s (the same estimator as online). SUMO runs of {settings.duration_s:g} s, "
        f"highway-env runs of {settings.highwayenv_duration_s:g} s.",
        "",
        "Regenerate with:",
        "",
        "```",
        command,
        "```",
        "",
        f"({len(runs)} runs, {wall_s:.0f} s wall time; {_dt.date.today().isoformat()}, riskgame {_package_version()}.)",
        "",
    ]
    if skipped:
        lines += [f"**Skipped:** {skipped}", ""]
    lines += [
        "Per condition: Spearman rho / tercile AUC against the true aggressiveness. Targets: zeta rho >= 0.8, "
        "AUC >= 0.9, and at least the best trivial baseline on both. `learned` is fitted on the SUMO humans "
        "(in-sample there), out of sample on highway-env.",
        "",
        "| condition | n | zeta | paper | mean speed | speed vs lane | lane changes | time headway | learned | targets |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for cond, c in result.conditions.items():
        s = c["scores"]
        cells = [f"{f(s[k]['rho'])} / {f(s[k]['auc'])}" for k in SCORES]
        if cond.endswith("(all)"):
            verdict = "(pooled)"
        else:
            v = result.verdict(cond)
            verdict = ", ".join(x for x in ("rho" if v["rho_target"] else "**rho NOT met**",
                                            "AUC" if v["auc_target"] else "**AUC NOT met**",
                                            "beats baselines" if v["beats_baselines"] else "**below a baseline**"))
        lines.append(f"| {cond} | {c['n']} | **{cells[0]}** | " + " | ".join(cells[1:]) + f" | {verdict} |")
    lines.append("")
    if result.learned_coefficients:
        lines += ["Learned combination, logistic-regression weights per unit of each indicator: "
                  + ", ".join(f"{k} {v:+.3g}" for k, v in result.learned_coefficients.items()) + ".", ""]
    if fastlane:
        lines += ["Fast-lane scene (`fastlane_run`: 3 dense lanes, the left one 36 m/s against 25 m/s, all drivers "
                  "of aggressiveness 0.5): AUC of zeta for the drivers who kept to the fast lane against the others "
                  "(0.5 = the lane is not scored; 1 = the lane is scored): "
                  + ", ".join(f"{k} {f(v.get('auc_fast_lane'))} (n {v.get('n')}, {v.get('n_fast')} in the fast lane)"
                              for k, v in fastlane.items()) + ".", ""]
    lines.append("Runs (source, seed, lanes, density): " + ", ".join(
        f"({r.source}, {r.seed}, {r.lanes}, {r.density:g})" for r in runs) + ".")
    lines.append("")
    if figure:
        lines += [f"![zeta vs true aggressiveness]({figure})", ""]
    if json_path:
        lines += [f"Every human's scores, indicators and baselines: `{json_path}`.", ""]
    return "\n".join(lines)
