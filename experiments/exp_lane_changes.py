"""``lane-changes``: does a risk-seeking ego change lanes more often than a risk-averse one?

Claim 2 of the paper (docs/results/index.md) ("aggressive drivers, theta < 0, produce more lane changes than conservative
ones"), in closed loop: the planned ego (``planner.lane_choice``: every 0.5 s it plays the game for
its lane and the adjacent ones over a 6 s decision horizon and keeps the lane with the lowest
risk-sensitive criterion for itself, as the calibration runs do) drives in SUMO ``highway``
traffic with its theta swept over the grid, the humans' thetas estimated online (CMetric). Every
theta meets the same traffic: run ``r`` uses seed ``r`` (humans, their aggressiveness, SUMO) for
all thetas, so the comparison is paired.

The traffic is denser than the scenario's default (3 lanes, 20 humans, 30 veh/km/lane): with the
default eleven vehicles on four lanes the ego, at the speed limit, rarely meets a slower leader and
has no reason to change lanes. A lane change is counted when the ego settles (within 0.8 m of a
lane centre) in another lane than before (``metrics.lane_changes``).

Second view: the same runs against the estimated theta of the human the ego follows (the nearest
human ahead in its lane, averaged over the steps it has one with an estimate), grouped by the risk
map's classes.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from scipy import stats

from riskgame.models.risk_map import RiskMap

from . import report as R
from .cells import Cell
from .metrics import eta_squared, mean_ci, welch
from .truth import risk_map_spec

NAME = "lane-changes"
TITLE = "Lane changes against the ego's theta (highway, closed loop)"
SCENARIO = {"lanes": 3, "humans": 20, "density": 30.0, "ego_in_highway": True}
# lane decisions as in the calibration runs (experiments/calibration.py): every 5 steps, compared over 6 s
LANE_CHOICE = {"decide_every": 5, "decision_horizon": 60}
GRIDS = {
    "tiny": {"thetas": [-5.0, 5.0], "runs": 1, "duration_s": 15.0},
    # 12 seeds (36 + 36 runs on either side of 0): with 4 the verdict flipped with small planner
    # changes (p = 0.006 on one planner, 0.64 on the next); a 60 s run takes about 15-30 s of one core
    "full": {"thetas": [-5.0, -3.0, -1.0, 0.0, 1.0, 3.0, 5.0], "runs": 12, "duration_s": 60.0},
}


def cells(grid: str, runs: int | None, risk_map: RiskMap) -> list[Cell]:
    g = GRIDS[grid]
    n = g["runs"] if runs is None else runs
    return [Cell("closed_loop", {
        "scenario": "highway", "seed": r, "scenario_params": SCENARIO | {"duration_s": g["duration_s"]},
        "theta_ego": th, "humans_theta": {"kind": "cmetric", "map": risk_map_spec(risk_map)}, "lane_choice": LANE_CHOICE, "target_lane": None,
        "v_ref": None}) for th in g["thetas"] for r in range(n)]


def _class_of_theta(theta: float, m: RiskMap) -> str:
    """The risk map's class of the zeta that maps to ``theta`` (the line inverted)."""
    return m.classify((theta - m.beta0) / m.beta1)


def analyse(cells_: list[Cell], results: list[dict], out: Path, context: dict) -> dict:
    rmap = context["risk_map"]
    rows = []
    for c, r in zip(cells_, results):
        lt = r.get("leader_theta_mean")
        rows.append({"theta_ego": c.params["theta_ego"], "seed": c.params["seed"], "lane_changes": r["lane_changes"],
                     "lane_switches": r["lane_switches"], "ego_collisions": r["ego_collisions"],
                     "ego_shrink_plans": r["ego_shrink_plans"], "theta_ego_used_mean": r["theta_ego_used_mean"],
                     "leader_theta_mean": lt, "leader_class": None if lt is None else _class_of_theta(lt, rmap),
                     "leader_steps": r["leader_steps"], "distance_m": r["ego_distance_m"], "plans": r["plans"],
                     "fallback_plans": r["fallback_plans"]})
    R.write_csv(out / "runs.csv", rows, list(rows[0]))
    thetas = sorted({r["theta_ego"] for r in rows})
    per = []
    for th in thetas:
        sel = [r for r in rows if r["theta_ego"] == th]
        m, lo, hi, n = mean_ci([r["lane_changes"] for r in sel])
        per.append({"theta_ego": th, "runs": n, "lane_changes_mean": m, "ci95_low": lo, "ci95_high": hi,
                    "ego_collisions_mean": float(np.mean([r["ego_collisions"] for r in sel])),
                    "theta_ego_used_mean": float(np.mean([r["theta_ego_used_mean"] for r in sel]))})
    R.write_csv(out / "summary.csv", per, list(per[0]))
    classes = list(rmap.classes)
    by_class = []
    for cl in classes:
        sel = [r["lane_changes"] for r in rows if r["leader_class"] == cl]
        m, lo, hi, n = mean_ci(sel)
        by_class.append({"leader_class": cl, "runs": n, "lane_changes_mean": m, "ci95_low": lo, "ci95_high": hi})
    R.write_csv(out / "by_leader_class.csv", by_class, list(by_class[0]))

    seeking = [r["lane_changes"] for r in rows if r["theta_ego"] < 0]
    averse = [r["lane_changes"] for r in rows if r["theta_ego"] > 0]
    w = welch(seeking, averse)
    x = np.array([r["theta_ego"] for r in rows], float)
    y = np.array([r["lane_changes"] for r in rows], float)
    slope = stats.linregress(x, y) if np.unique(x).size > 1 and np.ptp(y) > 0 else None
    with_leader = [(r["leader_theta_mean"], r["lane_changes"]) for r in rows if r["leader_theta_mean"] is not None]
    rho = (stats.spearmanr(*zip(*with_leader)) if len(with_leader) > 2
           and np.ptp([a for a, _ in with_leader]) > 0 and np.ptp([b for _, b in with_leader]) > 0 else None)

    _figure(out / "lane_changes.png", per, rows, by_class)
    gaps_section, gaps_summary = _accepted_gaps(cells_, results)
    verdict = R.verdict_from_interval(w["diff"], w["low"], w["high"], +1)
    ours = (f"{np.mean(seeking):.2f} lane changes per {GRIDS[context['grid']]['duration_s']:.0f} s run at theta < 0 vs "
            f"{np.mean(averse):.2f} at theta > 0; difference {w['diff']:+.2f} [95 % CI {R.fmt(w['low'], 2)}, "
            f"{R.fmt(w['high'], 2)}], Welch p = {R.fmt(w['p'], 3)} ({w['n_a']} + {w['n_b']} runs)")
    lc = [float(r["lane_changes"]) for r in rows]
    e_theta, e_seed = eta_squared(lc, [r["theta_ego"] for r in rows]), eta_squared(lc, [r["seed"] for r in rows])
    why = ("no variance in the lane-change counts" if math.isnan(e_theta) else
           f"share of the lane-change count's variance explained by theta_ego {100 * e_theta:.0f} %, by the traffic "
           f"(seed) {100 * e_seed:.0f} %; see 'Reading'")
    collisions = float(np.mean([r["ego_collisions"] for r in rows]))
    claims = [R.Claim("Aggressive (theta < 0) egos make more lane changes than conservative ones (claim 2)",
                      ours, "qualitative (no number we could check)", verdict, why)]
    slope_txt = ("n/a (no variation)" if slope is None else
                 f"{slope.slope:+.3f} lane changes per unit theta (standard error {slope.stderr:.3f}, p = {slope.pvalue:.3f})")
    rho_txt = "n/a" if rho is None else f"Spearman rho = {rho.statistic:+.2f} (p = {rho.pvalue:.3f}, {len(with_leader)} runs)"
    sections = [
        ("Lane changes per theta", R.md_table(("theta_ego", "runs", "mean lane changes", "95 % CI", "ego collisions / run",
                                               "theta used (mean, after breakdown shrinking)"),
                                              [(p["theta_ego"], p["runs"], p["lane_changes_mean"],
                                                f"[{R.fmt(p['ci95_low'], 2)}, {R.fmt(p['ci95_high'], 2)}]",
                                                p["ego_collisions_mean"], p["theta_ego_used_mean"]) for p in per])
         + f"\n\nLinear fit over all runs: slope {slope_txt}."),
        ("Against the estimated theta of the human followed", R.md_table(
            ("class of the followed human (mean estimated theta)", "runs", "mean lane changes", "95 % CI"),
            [(b["leader_class"], b["runs"], b["lane_changes_mean"],
              f"[{R.fmt(b['ci95_low'], 2)}, {R.fmt(b['ci95_high'], 2)}]") for b in by_class])
         + f"\n\nLane changes vs the followed human's mean estimated theta: {rho_txt}."),
        ("Gaps accepted at lane changes (an analysis beside the claim)", gaps_section),
        ("Reading", _reading(per, collisions)),
        ("Set-up", f"`highway` with {SCENARIO['lanes']} lanes, {SCENARIO['humans']} humans (aggressiveness "
                   f"uniform on [0, 1] per seed), {SCENARIO['density']:.0f} veh/km/lane, "
                   f"{GRIDS[context['grid']]['duration_s']:.0f} s; ego at the speed limit, lane choice every 0.5 s over a 6 s horizon "
                   "(`planner/lane_choice.py`), humans' theta from CMetric through the run's risk map. Files: `runs.csv` (one row "
                   "per run), `summary.csv`, `by_leader_class.csv`, `lane_changes.png`."),
    ]
    R.write_report(out / "report.md", TITLE, claims, sections, context)
    return {"verdict": verdict, "diff": w["diff"], "low": w["low"], "high": w["high"], "p": w["p"],
            "seeking_mean": float(np.mean(seeking)) if seeking else math.nan,
            "averse_mean": float(np.mean(averse)) if averse else math.nan, "ego_collisions_per_run": collisions,
            **gaps_summary}


def _accepted_gaps(cells_: list[Cell], results: list[dict]) -> tuple[str, dict]:
    """The bumper gap the ego accepted at each lane change (``metrics.lane_change_gaps``: the
    tighter of the gaps ahead and behind in the lane entered; an empty lane counts as no gap
    constraint and is left out) per theta, and whether it grows with theta (Spearman over the lane
    changes; theta < 0 against theta > 0, Welch): does theta change which gaps the ego takes, where
    it hardly changes how often it changes lanes? Results without the field (older cells) are left
    out."""
    by_theta: dict[float, list[float]] = {}
    for c, r in zip(cells_, results):
        if "lane_change_gaps_m" not in r:
            continue
        by_theta.setdefault(c.params["theta_ego"], []).extend(g for g in r["lane_change_gaps_m"] if g is not None)
    pts = [(th, g) for th, gs in by_theta.items() for g in gs]
    if len(pts) < 3:
        return "Not measured in these runs (no lane changes with a vehicle in the lane entered).", {}
    table = [(th, len(gs), R.fmt(float(np.median(gs)), 1) if gs else "", R.fmt(float(np.mean(gs)), 1) if gs else "",
              R.fmt(float(np.min(gs)), 1) if gs else "") for th, gs in sorted(by_theta.items())]
    rho = stats.spearmanr([a for a, _ in pts], [b for _, b in pts])
    w = welch([g for th, g in pts if th < 0], [g for th, g in pts if th > 0])
    text = R.md_table(("theta_ego", "lane changes with a vehicle in the lane entered", "median gap [m]", "mean [m]",
                       "smallest [m]"), table)
    text += (f"\n\nSpearman(theta_ego, accepted gap) over the lane changes = {rho.statistic:+.2f} "
             f"(p = {R.fmt(rho.pvalue, 3)}, n = {len(pts)}); mean gap at theta < 0 minus theta > 0 "
             f"{w['diff']:+.1f} m [95 % CI {R.fmt(w['low'], 1)}, {R.fmt(w['high'], 1)}], Welch p = {R.fmt(w['p'], 3)}. "
             "The tighter of the bumper gaps to the nearest vehicle ahead and behind in the lane entered, at the step "
             "the ego's centre crosses into it (negative: a vehicle alongside); lane changes are not independent "
             "within a run, so the p-values are optimistic.")
    return text, {"gap_spearman": float(rho.statistic), "gap_spearman_p": float(rho.pvalue), "gap_changes": len(pts),
                  "gap_diff_m": w["diff"], "gap_diff_low": w["low"], "gap_diff_high": w["high"]}


def _reading(per: list[dict], collisions: float) -> str:
    shrunk = [p for p in per if p["theta_ego"] != 0 and abs(p["theta_ego_used_mean"]) < 0.9 * abs(p["theta_ego"])]
    txt = ""
    if shrunk:
        txt += ("For theta = " + ", ".join(f"{p['theta_ego']:+g} (used {p['theta_ego_used_mean']:+.2f})" for p in shrunk)
                + " the risk-sensitive recursion broke down in many steps and the planner halved theta (Wang et "
                  "al.), so those rows were played with a smaller theta than their label. ")
    if collisions > 0:
        txt += (f"The ego collides {collisions:.2f} times per run on average in this dense traffic (see `runs.csv`; "
                "in the runs we inspected, it rear-ends a slower human while sliding sideways instead of braking): "
                "the game's soft proximity cost is cheaper than braking, a planner issue beyond this experiment "
                "that also limits how far lane changes can be read as deliberate choices.")
    return txt or "Nothing further to note."


def _figure(path: Path, per: list[dict], rows: list[dict], by_class: list[dict]) -> None:
    plt = R.pyplot()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4))
    th = [p["theta_ego"] for p in per]
    m = np.array([p["lane_changes_mean"] for p in per])
    lo = np.array([p["ci95_low"] for p in per])
    hi = np.array([p["ci95_high"] for p in per])
    a1.errorbar(th, m, yerr=[m - lo, hi - m], fmt="o-", capsize=4, label="mean, 95 % CI over seeds")
    a1.scatter([r["theta_ego"] for r in rows], [r["lane_changes"] for r in rows], s=10, alpha=0.4, color="0.4",
               label="runs")
    a1.set_xlabel("ego theta (< 0 risk-seeking, > 0 risk-averse)")
    a1.set_ylabel("lane changes per run")
    a1.legend(fontsize=8)
    a1.grid(alpha=0.3)
    x = [r["leader_theta_mean"] for r in rows if r["leader_theta_mean"] is not None]
    y = [r["lane_changes"] for r in rows if r["leader_theta_mean"] is not None]
    sc = a2.scatter(x, y, c=[r["theta_ego"] for r in rows if r["leader_theta_mean"] is not None], cmap="coolwarm",
                    s=18)
    fig.colorbar(sc, ax=a2, label="ego theta")
    a2.set_xlabel("estimated theta of the human followed (mean over the run)")
    a2.set_ylabel("lane changes per run")
    a2.grid(alpha=0.3)
    fig.suptitle("ego lane changes in highway traffic")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
