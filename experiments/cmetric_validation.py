"""Validation of CMetric against ground truth: SUMO humans whose aggressiveness is known.

On ``highway`` runs where SUMO drives every vehicle (no ego, no planner), each human has a true
aggressiveness ``a`` in [0, 1] (``sumo_scenarios.population``: one scale for speedFactor, accel,
tau, minGap, sigma and the lane-change eagerness). Each human's zeta is its windowed-mean CMetric
over the run (``score_log``, the same as online). Pooled over runs:

* Spearman's rho between ``a`` and zeta (``scipy.stats.spearmanr``);
* the ROC AUC of zeta separating the most aggressive third of the humans (``a`` above the pooled
  upper tercile) from the least aggressive third (below the lower tercile)
  (``sklearn.metrics.roc_auc_score``); the middle third is left out.

Also per run (within one traffic scene) the Spearman rho, whose mean says how much of the pooled
figure is lost to differences between scenes. Seeds default to 100.. so that they are held out
from the calibration (seeds 0..7).

Pure functions; ``service/cli/validate.py`` is the command.
"""

from __future__ import annotations

import datetime as _dt
import math
import shutil
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field

import numpy as np

SCHEMA = "riskgame.cmetric_validation/1"


@dataclass(frozen=True, order=True)
class ValidationRun:
    seed: int
    lanes: int
    density: float

    @property
    def key(self) -> str:
        return f"lanes{self.lanes}_dens{self.density:g}_seed{self.seed}"


@dataclass(frozen=True)
class ValidationSettings:
    duration_s: float = 60.0  # [s] simulated per run
    humans: int | None = None  # None: the scenario's default (11 vehicles)
    window_s: float = 5.0
    stride_s: float = 1.0


DEFAULT_SEEDS = tuple(range(100, 112))
DEFAULT_LANES = (2, 3, 4)
DEFAULT_DENSITIES = (12.0, 20.0, 35.0, 50.0)


def plan_runs(seeds: Sequence[int], lanes: Sequence[int] = DEFAULT_LANES,
              densities: Sequence[float] = DEFAULT_DENSITIES) -> list[ValidationRun]:
    """One run per seed, cycling through lane counts and (more slowly) densities."""
    return [ValidationRun(int(s), int(lanes[k % len(lanes)]), float(densities[(k // len(lanes)) % len(densities)]))
            for k, s in enumerate(seeds)]


def score_run(run: ValidationRun, settings: ValidationSettings = ValidationSettings()) -> dict:
    """Run one SUMO-only highway scene and score every human. Needs its own process (libsumo)."""
    from riskgame.models.cmetric import score_log
    from riskgame.models.trajectory_io import read_log
    from riskgame.sumo_scenarios import read_trajectory_log, run_headless

    t0 = time.perf_counter()
    tmp = tempfile.mkdtemp(prefix=f"riskgame-validate-{run.key}-")
    try:
        params = {"lanes": run.lanes, "density": run.density, "duration_s": settings.duration_s}
        if settings.humans is not None:
            params["humans"] = settings.humans
        res = run_headless("highway", seed=run.seed, log_dir=tmp, controller=None, scenario_params=params)
        truth = res.scenario.true_aggressiveness()
        scores = score_log(read_log(f"{tmp}/trajectories.csv"), window_s=settings.window_s,
                           stride_s=settings.stride_s)
        table = read_trajectory_log(tmp)
        speed = {vid: float(np.mean(table.vehicle(vid).speed)) for vid in truth}
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    humans = [{"id": vid, "aggressiveness": float(a), "zeta": None if vid not in scores else scores[vid].zeta,
               "windows": 0 if vid not in scores else scores[vid].windows, "speed_mean": speed.get(vid),
               "parts": {} if vid not in scores or scores[vid].zeta is None
               else {k: v.to_json() for k, v in scores[vid].parts.items()}}
              for vid, a in sorted(truth.items())]
    return {"run": asdict(run), "key": run.key, "humans": humans, "collisions": res.counters.collisions,
            "wall_s": round(time.perf_counter() - t0, 3)}


def _task(run: ValidationRun, settings: ValidationSettings) -> dict:
    return score_run(run, settings)


def run_all(runs: Sequence[ValidationRun], settings: ValidationSettings = ValidationSettings(), *, jobs: int = 1,
            progress: bool | Callable = False) -> list[dict]:
    """Every run in its own spawned process (one libsumo simulation per process), ``jobs`` at a time;
    results in the order of ``runs``."""
    import concurrent.futures as cf
    import multiprocessing as mp

    if jobs < 1:
        raise ValueError("jobs must be at least 1")
    out: dict[ValidationRun, dict] = {}
    bar = None
    if progress is True:
        from tqdm import tqdm
        bar = tqdm(total=len(runs), unit="run", desc="validation", dynamic_ncols=True)
    with cf.ProcessPoolExecutor(max_workers=max(1, min(jobs, len(runs))), mp_context=mp.get_context("spawn"),
                                max_tasks_per_child=1) as pool:
        futures = {pool.submit(_task, r, settings): r for r in runs}
        for fut in cf.as_completed(futures):
            out[futures[fut]] = fut.result()
            if bar is not None:
                bar.update(1)
            elif callable(progress):
                progress(len(out), len(runs))
    if bar is not None:
        bar.close()
    return [out[r] for r in runs]


def _rho(a, z) -> float | None:
    from scipy.stats import spearmanr

    a, z = np.asarray(a, float), np.asarray(z, float)
    if a.size < 3 or np.ptp(a) == 0 or np.ptp(z) == 0:
        return None
    return float(spearmanr(a, z).statistic)


@dataclass
class ValidationResult:
    rho: float | None
    rho_p: float | None
    auc: float | None
    n: int
    n_unscored: int
    terciles: tuple[float, float]
    rho_per_run_mean: float | None
    rho_per_run: dict = field(default_factory=dict)
    by_density: dict = field(default_factory=dict)
    by_lanes: dict = field(default_factory=dict)
    zeta_at_floor: float = 0.0  # share of humans scoring zeta_min (no style expressed at all)
    rho_speed: float | None = None  # baseline: Spearman rho(a, mean speed over the run)
    auc_speed: float | None = None  # baseline: tercile AUC of the mean speed

    def to_json(self) -> dict:
        return asdict(self) | {"terciles": list(self.terciles)}


def evaluate(records: Sequence[dict]) -> ValidationResult:
    """Spearman rho, tercile AUC and their breakdowns from the runs' records."""
    from scipy.stats import spearmanr
    from sklearn.metrics import roc_auc_score

    a, z, dens, lanes, spd = [], [], [], [], []
    unscored = 0
    per_run = {}
    for rec in records:
        ra, rz = [], []
        for h in rec["humans"]:
            if h["zeta"] is None:
                unscored += 1
                continue
            a.append(h["aggressiveness"])
            z.append(h["zeta"])
            dens.append(rec["run"]["density"])
            lanes.append(rec["run"]["lanes"])
            spd.append(h.get("speed_mean", math.nan) if h.get("speed_mean") is not None else math.nan)
            ra.append(h["aggressiveness"])
            rz.append(h["zeta"])
        per_run[rec["key"]] = _rho(ra, rz)
    a, z, dens, lanes, spd = map(np.asarray, (a, z, dens, lanes, spd))
    if a.size < 3:
        return ValidationResult(None, None, None, int(a.size), unscored, (math.nan, math.nan), None, per_run)
    rho, p = (None, None)
    if np.ptp(a) > 0 and np.ptp(z) > 0:
        r = spearmanr(a, z)
        rho, p = float(r.statistic), float(r.pvalue)
    lo, hi = (float(q) for q in np.quantile(a, [1 / 3, 2 / 3]))
    sel = (a <= lo) | (a >= hi)
    labels = (a[sel] >= hi).astype(int)
    auc = float(roc_auc_score(labels, z[sel])) if 0 < labels.sum() < labels.size else None
    finite = [v for v in per_run.values() if v is not None]
    rho_speed = auc_speed = None
    if np.all(np.isfinite(spd)):
        rho_speed = _rho(a, spd)
        if 0 < labels.sum() < labels.size:
            auc_speed = float(roc_auc_score(labels, spd[sel]))

    def breakdown(key_arr):
        return {f"{k:g}": {"n": int((key_arr == k).sum()), "rho": _rho(a[key_arr == k], z[key_arr == k])}
                for k in np.unique(key_arr)}

    return ValidationResult(rho=rho, rho_p=p, auc=auc, n=int(a.size), n_unscored=unscored, terciles=(lo, hi),
                            rho_per_run_mean=float(np.mean(finite)) if finite else None, rho_per_run=per_run,
                            by_density=breakdown(dens), by_lanes=breakdown(lanes),
                            zeta_at_floor=float(np.mean(z <= 3.0 + 1e-9)), rho_speed=rho_speed, auc_speed=auc_speed)


def points(records: Sequence[dict]) -> np.ndarray:
    """[N, 4] (aggressiveness, zeta, density, lanes) of the scored humans."""
    rows = [(h["aggressiveness"], h["zeta"], rec["run"]["density"], rec["run"]["lanes"])
            for rec in records for h in rec["humans"] if h["zeta"] is not None]
    return np.array(rows, dtype=float).reshape(-1, 4)


def plot_validation(records: Sequence[dict], result: ValidationResult, path) -> "Path":
    """PNG: zeta against true aggressiveness, one colour per density, tercile bounds dashed."""
    from pathlib import Path

    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    pts = points(records)
    fig = Figure(figsize=(6.4, 4.6), dpi=120)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    dens = np.unique(pts[:, 2]) if len(pts) else []
    markers = {2: "s", 3: "^", 4: "o"}
    for k, d in enumerate(dens):
        for ln in np.unique(pts[:, 3]):
            m = (pts[:, 2] == d) & (pts[:, 3] == ln)
            if m.any():
                ax.scatter(pts[m, 0], pts[m, 1], s=18, alpha=0.75, color=f"C{k}", marker=markers.get(int(ln), "o"),
                           label=f"{d:g} veh/km/lane, {int(ln)} lanes")
    for q in result.terciles:
        if math.isfinite(q):
            ax.axvline(q, color="0.6", ls="--", lw=0.8)
    rho = "n/a" if result.rho is None else f"{result.rho:.3f}"
    auc = "n/a" if result.auc is None else f"{result.auc:.3f}"
    ax.set_title(f"CMetric vs true aggressiveness: Spearman rho {rho}, tercile AUC {auc} (n = {result.n})",
                 fontsize=8.5)
    ax.set_xlabel("true aggressiveness a (SUMO population scale)")
    ax.set_ylabel("CMetric zeta (windowed mean over the run)")
    ax.grid(alpha=0.3)
    if len(pts):
        ax.legend(fontsize=6, loc="upper left", ncol=2)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, format="png")
    return path


def report_markdown(result: ValidationResult, runs: Sequence[ValidationRun], settings: ValidationSettings,
                    command: str, wall_s: float, figure: str | None, json_path: str | None) -> str:
    """The short report of docs/cmetric_validation.md."""
    from riskgame.models.risk_map import _package_version

    def f(x, nd=3):
        return "n/a" if x is None else f"{x:.{nd}f}"

    ok_rho = result.rho is not None and result.rho >= 0.8
    ok_auc = result.auc is not None and result.auc >= 0.9
    lines = [
        "# CMetric validation against known aggressiveness",
        "",
        "SUMO drives every vehicle of the `highway` scenario (no ego, no planner). Each human's true",
        "aggressiveness `a` in [0, 1] is known (`sumo_scenarios/population.py`); its zeta is its CMetric",
        f"averaged over {settings.window_s:g} s windows (stride {settings.stride_s:g} s) over a "
        f"{settings.duration_s:g} s run. Seeds are held out from the calibration (which uses seeds 0-7).",
        "",
        "Regenerate with:",
        "",
        "```",
        command,
        "```",
        "",
        f"({len(runs)} runs, {wall_s:.0f} s wall time; {_dt.date.today().isoformat()}, riskgame {_package_version()}.)",
        "",
        "| measure | value | target |",
        "|---|---|---|",
        f"| Spearman rho(a, zeta), pooled | **{f(result.rho)}** | >= 0.8 {'(met)' if ok_rho else '(NOT met)'} |",
        f"| ROC AUC, top vs bottom third of a | **{f(result.auc)}** | >= 0.9 {'(met)' if ok_auc else '(NOT met)'} |",
        f"| Spearman rho within one run, mean over runs | {f(result.rho_per_run_mean)} | |",
        f"| humans scored (not scored) | {result.n} ({result.n_unscored}) | |",
        f"| share of humans at the floor zeta = 3 (no style expressed) | {f(100 * result.zeta_at_floor, 1)} % | |",
        f"| tercile bounds of a | {f(result.terciles[0])}, {f(result.terciles[1])} | |",
        f"| baseline: mean speed over the run, Spearman rho / AUC | {f(result.rho_speed)} / {f(result.auc_speed)} | |",
        "",
        "By density [veh/km/lane]: " + ", ".join(f"{k}: rho {f(v['rho'])} (n {v['n']})"
                                                  for k, v in result.by_density.items()) + ".",
        "",
        "By lane count: " + ", ".join(f"{k}: rho {f(v['rho'])} (n {v['n']})" for k, v in result.by_lanes.items()) + ".",
        "",
        "Runs (seed, lanes, density): " + ", ".join(f"({r.seed}, {r.lanes}, {r.density:g})" for r in runs) + ".",
        "",
    ]
    if figure:
        lines += [f"![zeta vs true aggressiveness]({figure})", ""]
    if json_path:
        lines += [f"Every human's point and style parts: `{json_path}`.", ""]
    return "\n".join(lines)
