"""``theta-vs-cmetric``: the calibration figure with held-out SUMO humans, and how well their
cluster label matches their true aggressiveness class (claim 1).

SUMO-only ``highway`` runs (no ego; eleven humans on four lanes, aggressiveness uniform on [0, 1])
on seeds from HELD_OUT_SEED on, which no risk map is fitted on here. Every human is scored by
CMetric over its whole run (``models.cmetric.score_log``, 5 s windows, 1 s stride), mapped by the
map of the run (by default the one that ships, ``models.risk_map.default_risk_map()``: whatever
``riskgame calibrate`` left there; ``riskgame reproduce --map FILE`` for another) to theta and a
class. Its true class is the paper line's class of ``zeta_nominal(a) = 3 + 5 a`` and its true
theta ``M(zeta_nominal(a))``, M the paper's line (``experiments.truth``), whatever map the
estimates use: a perfect CMetric with the paper's map would classify every human right.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy import stats

from riskgame.models.risk_map import RiskMap

from . import report as R
from .cells import Cell
from .metrics import proportion_ci
from .truth import theta_of_aggressiveness, true_class, truth_map, zeta_nominal

NAME = "theta-vs-cmetric"
HELD_OUT_SEED = 1000
GRIDS = {"tiny": {"runs": 2, "duration_s": 30.0}, "full": {"runs": 20, "duration_s": 60.0}}
AGGRESSIVE_SIDE = ("aggressive", "very aggressive")


def cells(grid: str, runs: int | None, risk_map: RiskMap | None = None) -> list[Cell]:
    """The SUMO-only runs, scored with the CMetric definition the map was fitted on (as the planner)."""
    from riskgame.models.risk_map import default_risk_map

    g = GRIDS[grid]
    n = g["runs"] if runs is None else runs
    definition = (risk_map or default_risk_map()).cmetric_definition
    return [Cell("sumo_only", {"scenario": "highway", "seed": HELD_OUT_SEED + r,
                               "scenario_params": {"duration_s": g["duration_s"]}, "window_s": 5.0, "stride_s": 1.0,
                               **({"definition": definition} if definition != "paper" else {})})
            for r in range(n)]


def analyse(cells_: list[Cell], results: list[dict], out: Path, context: dict) -> dict:
    m = context["risk_map"]
    rows = []
    for c, r in zip(cells_, results):
        for vid, h in r["humans"].items():
            z = h["cmetric"]
            a = h["aggressiveness"]
            row = {"seed": c.params["seed"], "id": vid, "aggressiveness": a, "zeta": z, "windows": h["windows"],
                   "zeta_nominal": zeta_nominal(a), "theta_true": theta_of_aggressiveness(a),
                   "class_true": true_class(a), "theta_est": None if z is None else m.theta(z)[0],
                   "class_est": None if z is None else m.classify(z)}
            row["correct"] = None if z is None else row["class_est"] == row["class_true"]
            row["side_correct"] = None if z is None else ((row["class_est"] in AGGRESSIVE_SIDE)
                                                          == (row["class_true"] in AGGRESSIVE_SIDE))
            rows.append(row)
    R.write_csv(out / "humans.csv", rows, list(rows[0]))
    scored = [r for r in rows if r["zeta"] is not None]
    n = len(scored)
    k = sum(r["correct"] for r in scored)
    ks = sum(r["side_correct"] for r in scored)
    acc = proportion_ci(k, n)
    side = proportion_ci(ks, n)
    classes = list(m.classes)
    confusion = [{"true \\ estimated": ct, **{ce: sum(1 for r in scored if r["class_true"] == ct and r["class_est"] == ce)
                                             for ce in classes}} for ct in classes]
    R.write_csv(out / "confusion.csv", confusion, ["true \\ estimated"] + classes)
    z = np.array([r["zeta"] for r in scored], float)
    a = np.array([r["aggressiveness"] for r in scored], float)
    tt = np.array([r["theta_true"] for r in scored], float)
    fit_t = stats.linregress(z, tt) if n > 2 and np.ptp(z) > 0 else None
    fit_z = stats.linregress(a, z) if n > 2 and np.ptp(a) > 0 else None
    rho = stats.spearmanr(a, z) if n > 2 and np.ptp(z) > 0 else None
    _figure(out / "theta_vs_cmetric.png", scored, m)

    if fit_t is not None:
        h = stats.t.ppf(0.975, n - 2) * fit_t.stderr
        lo, hi = fit_t.slope - h, fit_t.slope + h
        v1 = R.verdict_from_interval(fit_t.slope, lo, hi, -1)
        ours1 = (f"held-out humans: slope of theta_true on measured zeta {fit_t.slope:+.2f} [95 % CI {lo:+.2f}, "
                 f"{hi:+.2f}] (the map's line: {m.beta1:+.2f}); Spearman rho(a, zeta) = "
                 f"{rho.statistic:+.2f} (p = {rho.pvalue:.2g}); {n} humans")
    else:
        v1, ours1 = R.INCONCLUSIVE, f"{n} scored humans: too few or no spread"
    why1 = "" if v1 == R.HOLDS else "the slope's interval reaches 0: measured zeta rises too little with SUMO's aggressiveness"
    v2 = R.HOLDS if acc[1] > 1 / len(classes) else (R.DOES_NOT_HOLD if n else R.INCONCLUSIVE)
    ours2 = (f"4-class accuracy {acc[0]:.2f} [95 % CI {acc[1]:.2f}, {acc[2]:.2f}] ({k}/{n}; chance 0.25); "
             f"aggressive vs conservative side {side[0]:.2f} [{side[1]:.2f}, {side[2]:.2f}]")
    why2 = ("better than chance" if v2 == R.HOLDS else "no better than chance") + _why_classes(scored, fit_z)
    claims = [R.Claim("theta falls as zeta rises (claim 1)", ours1, "line theta = 3.65 - 0.76 zeta (Fig. 3a)", v1, why1),
              R.Claim("New drivers are classified by cluster (claim 1)", ours2, "no accuracy given", v2, why2)]
    fit_txt = ("" if fit_z is None else f"Measured zeta against aggressiveness: zeta = {fit_z.intercept:.2f} + "
               f"{fit_z.slope:.2f} a (r^2 = {fit_z.rvalue ** 2:.2f}); the nominal relation the true class assumes is "
               "zeta = 3 + 5 a.")
    sections = [
        ("Confusion (rows: true class from a, columns: class from measured zeta)",
         R.md_table(["true \\ estimated"] + classes, [[c["true \\ estimated"]] + [c[x] for x in classes] for c in confusion])),
        ("Measured zeta vs aggressiveness", fit_txt),
        ("Set-up", f"{len(cells_)} SUMO-only `highway` runs (seeds {HELD_OUT_SEED}..{HELD_OUT_SEED + len(cells_) - 1}, "
                   f"{GRIDS[context['grid']]['duration_s']:.0f} s, 4 lanes, 11 humans); files `humans.csv`, "
                   "`confusion.csv`, `theta_vs_cmetric.png`."),
    ]
    R.write_report(out / "report.md", "theta vs CMetric: held-out SUMO humans", claims, sections, context)
    return {"verdict_slope": v1, "verdict_classes": v2, "accuracy": acc[0], "side_accuracy": side[0], "n": n,
            "slope": None if fit_t is None else fit_t.slope}


def _why_classes(scored, fit_z) -> str:
    if fit_z is None:
        return ""
    return (f"; measured zeta spans {min(r['zeta'] for r in scored):.2f}..{max(r['zeta'] for r in scored):.2f} "
            f"and rises {fit_z.slope:.2f} per unit a (nominal 5), so the classes' zeta bands and SUMO's "
            "aggressiveness are aligned only as far as that line is")


def _figure(path: Path, scored: list[dict], m) -> None:
    plt = R.pyplot()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(12, 4.6))
    zs = np.linspace(3, 8, 50)
    a1.plot(zs, [m.theta(v)[0] for v in zs], color="k", lw=1.5, label=f"map: theta = {m.beta0:.2f} {m.beta1:+.2f} zeta")
    t = truth_map()
    if (t.beta0, t.beta1) != (m.beta0, m.beta1):
        a1.plot(zs, [t.theta(v)[0] for v in zs], color="k", ls="--", lw=1,
                label=f"truth (paper's line): theta = {t.beta0:.2f} {t.beta1:+.2f} zeta")
    for t in m.thresholds:
        a1.axvline(t, color="0.6", ls=":", lw=1)
        a2.axhline(t, color="0.6", ls=":", lw=1)
    colors = dict(zip(m.classes, ("tab:green", "tab:olive", "tab:orange", "tab:red")))
    for cl in m.classes:
        for ok, mk in ((True, "o"), (False, "x")):
            sel = [r for r in scored if r["class_est"] == cl and r["correct"] == ok]
            if sel:
                a1.scatter([r["zeta"] for r in sel], [r["theta_true"] for r in sel], c=colors[cl], marker=mk, s=22,
                           label=f"{cl} ({'right' if ok else 'wrong'})")
    a1.set_xlabel("measured CMetric zeta")
    a1.set_ylabel("true theta of the human, M(3 + 5 a)")
    a1.legend(fontsize=7)
    a1.grid(alpha=0.3)
    a1.set_title("held-out SUMO humans by estimated class (dotted: class thresholds)", fontsize=9)
    a2.scatter([r["aggressiveness"] for r in scored], [r["zeta"] for r in scored], s=14, c="tab:blue")
    a2.plot([0, 1], [3, 8], color="k", lw=1, label="nominal zeta = 3 + 5 a")
    a2.set_xlabel("true SUMO aggressiveness a")
    a2.set_ylabel("measured zeta")
    a2.legend(fontsize=8)
    a2.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
