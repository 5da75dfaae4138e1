"""``baseline``: what assuming a neutral human (theta = 0) costs, against using the estimate.

Claim 5 of the paper (docs/results/index.md) (the paper's Fig. 6: assuming theta = 0 for the human instead of its
estimated theta errs in the minimum relative distance by at most 0.0425 m RMSE, about 10 %).

The merge of ``merge-distance`` (one human, same per-run noise: SUMO seed and start offset
``exp_merge.offset(r)``), the ego neutral (theta_1 = 0), humans from aggressive (a = 1) to
conservative (a = 0). Each run is driven three times, identical but for the human's theta in the
ego's game:

* ``true``: theta_true(a) (``experiments.truth``), the reference;
* ``neutral``: 0;
* ``estimated``: the online CMetric estimate (``CMetricTheta`` through the run's risk map: the
  shipped one unless ``--map``).

The error of a variant in a run is its minimum gap minus the reference's (the same metric as
``merge-distance``; pairs where a variant's cars never overlap across the road are left out and
counted). RMSE over all runs, relative RMSE = RMSE / mean reference gap; the RMSE difference's
interval is a paired bootstrap over runs (fixed seed).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from riskgame.models.risk_map import RiskMap

from . import report as R
from .cells import Cell
from .exp_merge import offset
from .metrics import mean_ci, paired_bootstrap_ci, rmse
from .truth import risk_map_spec, theta_of_aggressiveness

NAME = "baseline"
VARIANTS = ("true", "neutral", "estimated")
PAPER_RMSE_M = 0.0425
BOOTSTRAP = 2000
GRIDS = {
    "tiny": {"aggressiveness": [1.0, 0.0], "runs": 1, "duration_s": 25.0},
    "full": {"aggressiveness": [1.0, 0.75, 0.5, 0.25, 0.0], "runs": 10, "duration_s": 25.0},
}


def _humans_theta(variant: str, a: float, risk_map: RiskMap) -> dict:
    if variant == "true":
        return {"kind": "fixed", "theta": round(theta_of_aggressiveness(a), 4)}
    if variant == "neutral":
        return {"kind": "fixed", "theta": 0.0}
    return {"kind": "cmetric", "map": risk_map_spec(risk_map)}


def cells(grid: str, runs: int | None, risk_map: RiskMap) -> list[Cell]:
    g = GRIDS[grid]
    n = g["runs"] if runs is None else runs
    return [Cell("closed_loop", {
        "scenario": "merge", "seed": r,
        "scenario_params": {"humans": 1, "aggressiveness": a, "human_offset_m": offset(r), "duration_s": g["duration_s"]},
        "theta_ego": 0.0, "humans_theta": _humans_theta(v, a, risk_map), "target_lane": 0, "v_ref": None, "pair": "h0",
        "tag": v})
        for a in g["aggressiveness"] for r in range(n) for v in VARIANTS]


def analyse(cells_: list[Cell], results: list[dict], out: Path, context: dict) -> dict:
    runs: dict[tuple, dict] = {}
    for c, r in zip(cells_, results):
        a = c.params["scenario_params"]["aggressiveness"]
        runs.setdefault((a, c.params["seed"]), {})[c.params["tag"]] = r
    rows = []
    for (a, seed), by in sorted(runs.items(), key=lambda kv: (-kv[0][0], kv[0][1])):
        ref = by["true"]["min_gap_m"]
        row = {"aggressiveness": a, "theta_true": theta_of_aggressiveness(a), "seed": seed,
               "human_offset_m": offset(seed), "gap_true_m": ref}
        for v in VARIANTS:
            r = by[v]
            row[f"gap_{v}_m"] = r["min_gap_m"]
            row[f"box_{v}_m"] = r["min_box_distance_m"]
            row[f"collisions_{v}"] = r["ego_collisions"]
            row[f"merge_time_{v}_s"] = r["merge_time_s"]
            if v != "true":
                row[f"error_{v}_m"] = (None if ref is None or r["min_gap_m"] is None else r["min_gap_m"] - ref)
        row["theta_estimated_final"] = by["estimated"]["estimate_theta"]
        row["cmetric_estimated_final"] = by["estimated"]["estimate_cmetric"]
        rows.append(row)
    R.write_csv(out / "runs.csv", rows, list(rows[0]))

    per = []
    for a in sorted({r["aggressiveness"] for r in rows}, reverse=True):
        sel = [r for r in rows if r["aggressiveness"] == a]
        d = {"aggressiveness": a, "theta_true": theta_of_aggressiveness(a), "runs": len(sel),
             "gap_true_mean_m": mean_ci([r["gap_true_m"] for r in sel])[0]}
        for v in ("neutral", "estimated"):
            d[f"rmse_{v}_m"], d[f"n_{v}"] = rmse([r[f"error_{v}_m"] for r in sel])
        for v in VARIANTS:
            d[f"collisions_{v}"] = sum(r[f"collisions_{v}"] for r in sel)
            d[f"merge_time_{v}_mean_s"] = mean_ci([r[f"merge_time_{v}_s"] for r in sel])[0]
        d["theta_estimated_mean"] = mean_ci([r["theta_estimated_final"] for r in sel])[0]
        per.append(d)
    R.write_csv(out / "summary.csv", per, list(per[0]))

    en = np.array([np.nan if r["error_neutral_m"] is None else r["error_neutral_m"] for r in rows], float)
    ee = np.array([np.nan if r["error_estimated_m"] is None else r["error_estimated_m"] for r in rows], float)
    ref = np.array([np.nan if r["gap_true_m"] is None else r["gap_true_m"] for r in rows], float)
    ok = np.isfinite(en) & np.isfinite(ee)
    rm_n, n_n = rmse(en)
    rm_e, n_e = rmse(ee)
    ref_mean = float(np.nanmean(np.abs(ref))) if np.isfinite(ref).any() else math.nan
    boot = _bootstrap_rmse_diff(en[ok], ee[ok])
    _figure(out / "baseline.png", rows, per)

    rel_n = rm_n / ref_mean if ref_mean else math.nan
    rel_e = rm_e / ref_mean if ref_mean else math.nan
    verdict = R.verdict_from_interval(boot["diff"], boot["low"], boot["high"], +1)
    if not (np.isfinite(rm_n) and ok.sum() > 1):
        verdict = R.INCONCLUSIVE
    ours = (f"RMSE of the min gap vs the true-theta run: neutral {R.fmt(rm_n, 3)} m ({R.fmt(100 * rel_n, 1)} % of the "
            f"mean reference gap {R.fmt(ref_mean, 2)} m, {n_n} runs), estimated {R.fmt(rm_e, 3)} m "
            f"({R.fmt(100 * rel_e, 1)} %, {n_e} runs); neutral - estimated {R.fmt(boot['diff'], 3)} m "
            f"[95 % CI {R.fmt(boot['low'], 3)}, {R.fmt(boot['high'], 3)}]")
    est = [r["theta_estimated_final"] for r in rows if r["theta_estimated_final"] is not None]
    tru = [r["theta_true"] for r in rows if r["theta_estimated_final"] is not None]
    why = ("" if not est else
           f"the final estimates ranged {min(est):+.2f}..{max(est):+.2f} for true thetas {min(tru):+.2f}..{max(tru):+.2f}; "
           f"mean |estimate - true| {np.mean(np.abs(np.subtract(est, tru))):.2f} vs |0 - true| {np.mean(np.abs(tru)):.2f}")
    claims = [R.Claim("Assuming theta = 0 for the human errs in the minimum relative distance, more than using the "
                      "estimated theta (claim 5)", ours, f"neutral: at most {PAPER_RMSE_M} m RMSE, about 10 %",
                      verdict, why)]
    col = {v: sum(r[f"collisions_{v}"] for r in rows) for v in VARIANTS}
    mt = {v: mean_ci([r[f"merge_time_{v}_s"] for r in rows]) for v in VARIANTS}
    sections = [
        ("Per human aggressiveness", R.md_table(
            ("a", "theta_true", "runs", "ref gap [m]", "RMSE neutral [m]", "RMSE estimated [m]", "mean estimate",
             "collisions true/neutral/est.", "merge time true/neutral/est. [s]"),
            [(p["aggressiveness"], p["theta_true"], p["runs"], p["gap_true_mean_m"], p["rmse_neutral_m"],
              p["rmse_estimated_m"], p["theta_estimated_mean"],
              f"{p['collisions_true']}/{p['collisions_neutral']}/{p['collisions_estimated']}",
              "/".join(R.fmt(p[f"merge_time_{v}_mean_s"], 2) for v in VARIANTS)) for p in per])),
        ("Collisions and merge time", R.md_table(
            ("variant", "ego collisions (all runs)", "mean merge time [s]", "95 % CI"),
            [(v, col[v], mt[v][0], f"[{R.fmt(mt[v][1], 2)}, {R.fmt(mt[v][2], 2)}]") for v in VARIANTS])),
        ("Set-up", f"`merge`, one human, ego theta 0, {GRIDS[context['grid']]['duration_s']:.0f} s per run, "
                   f"aggressiveness {GRIDS[context['grid']]['aggressiveness']}; true theta = M(3 + 5 a) with the paper's "
                   "line (`experiments/truth.py`); the estimates use the run's risk map (below). Files: `runs.csv` (one row per run, all three variants), "
                   "`summary.csv`, `baseline.png`."),
    ]
    R.write_report(out / "report.md", "Baseline: neutral theta vs estimated theta for the human", claims, sections,
                   context)
    return {"verdict": verdict, "rmse_neutral_m": rm_n, "rmse_estimated_m": rm_e, "rel_neutral": rel_n,
            "rel_estimated": rel_e, "collisions": col}


def _rms_diff(en: np.ndarray, ee: np.ndarray, axis: int = -1) -> np.ndarray:
    """RMS(en) - RMS(ee) along ``axis``."""
    return np.sqrt(np.mean(en ** 2, axis=axis)) - np.sqrt(np.mean(ee ** 2, axis=axis))


def _bootstrap_rmse_diff(en: np.ndarray, ee: np.ndarray) -> dict:
    return paired_bootstrap_ci(_rms_diff, en, ee, resamples=BOOTSTRAP, seed=0)


def _figure(path: Path, rows: list[dict], per: list[dict]) -> None:
    plt = R.pyplot()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4))
    a = [p["aggressiveness"] for p in per]
    a1.plot(a, [p["rmse_neutral_m"] for p in per], "o-", label="assume theta = 0")
    a1.plot(a, [p["rmse_estimated_m"] for p in per], "s-", label="estimated theta (CMetric)")
    a1.axhline(PAPER_RMSE_M, color="0.5", ls=":", label=f"paper, neutral: {PAPER_RMSE_M} m")
    a1.set_xlabel("human aggressiveness a (1 aggressive ... 0 conservative)")
    a1.set_ylabel("RMSE of the min gap vs true theta [m]")
    a1.invert_xaxis()
    a1.legend(fontsize=8)
    a1.grid(alpha=0.3)
    for v, mk in (("true", "o"), ("neutral", "x"), ("estimated", "s")):
        a2.scatter([r["aggressiveness"] for r in rows], [r[f"gap_{v}_m"] if r[f"gap_{v}_m"] is not None else np.nan
                                                          for r in rows], marker=mk, label=v, alpha=0.6)
    a2.set_xlabel("human aggressiveness a")
    a2.set_ylabel("min gap [m]")
    a2.invert_xaxis()
    a2.legend(fontsize=8)
    a2.grid(alpha=0.3)
    fig.suptitle("baseline: the human's theta in the ego's game")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
