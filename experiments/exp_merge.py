"""``merge-distance`` and ``merge-yield``: the theta_1 x theta_2 grid of the merge (claims 3 and 4).

Two interacting agents in ``merge``: agent 1 is the planned ego (theta_1) coming up the ramp,
agent 2 the SUMO human ``h0`` in the target lane. In this closed loop agent 2 is not a planner, so
"agent 2 has theta_2" means two things at once, both fixed here:

* the ego's game gives the human theta_2 (``FixedTheta(theta_2)``: what the planner assumes), and
* the human drives as the population's driver of that theta, aggressiveness
  ``a = experiments.truth.aggressiveness_of_theta(theta_2)`` (the paper's line inverted; SUMO's
  population spans theta in about [-2.4, 1.4], so the grid's ends get a = 1 or a = 0: the
  ``clamped`` column). No risk map of the planner enters: the grid is the same for any ``--map``.

Noise per run: SUMO's driver imperfection (the human's ``sigma``, 0.1 to 0.4 with ``a``; SUMO
seeded by the run's seed) and the human's start, ``human_offset_m`` drawn uniform on
[OFFSET_LOW, OFFSET_HIGH] m per run (0 puts it beside the ego at x = 500 m at constant speeds).
The range is where the merge is contested: in probe runs with offsets up to 15 m the ego merged
ahead every time, from 30 m on the human was ahead. Run ``r`` has the same seed and offset in every
cell (common random numbers).

Metrics (``experiments.metrics``): the minimum gap (bumper to bumper while the two cars overlap
across the road; runs where they never do, e.g. the human overtook in lane 1, are left out of the
mean and counted) and the minimum box distance; **agent 1 yields** when agent 2 is ahead (larger
x) at the moment agent 1 enters the main carriageway for good (``service.run_report``'s merge
time), i.e. agent 2 passes the merge point first. An ego that never merges in the run counts as
yielding (and is counted separately).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from riskgame.models.risk_map import RiskMap

from . import report as R
from .cells import Cell
from .metrics import eta_squared, mean_ci, proportion_ci, proportion_diff_ci, welch
from .truth import aggressiveness_of_theta

NAMES = ("merge-distance", "merge-yield")
OFFSET_LOW, OFFSET_HIGH = 5.0, 35.0  # [m] the human's start offset, uniform per run
OFFSET_SEED = 20220523  # the offsets' own random stream (run r: default_rng([OFFSET_SEED, r]))
GRIDS = {
    "tiny": {"thetas": [-5.0, 5.0], "runs": 1, "duration_s": 25.0},
    "full": {"thetas": [-5.0, -3.0, -1.0, 1.0, 3.0, 5.0], "runs": 20, "duration_s": 25.0},
}


def offset(run: int) -> float:
    """The human's start offset [m] of run ``run`` (the same in every cell)."""
    return round(float(np.random.default_rng([OFFSET_SEED, run]).uniform(OFFSET_LOW, OFFSET_HIGH)), 2)


def cells(grid: str, runs: int | None, risk_map: RiskMap | None = None) -> list[Cell]:
    """The grid's runs (``risk_map`` is not used: the human's theta is given, not estimated)."""
    g = GRIDS[grid]
    n = g["runs"] if runs is None else runs
    out = []
    for t1 in g["thetas"]:
        for t2 in g["thetas"]:
            a, _ = aggressiveness_of_theta(t2)
            for r in range(n):
                out.append(Cell("closed_loop", {
                    "scenario": "merge", "seed": r,
                    "scenario_params": {"humans": 1, "aggressiveness": round(a, 4), "human_offset_m": offset(r),
                                        "duration_s": g["duration_s"]},
                    "theta_ego": t1, "humans_theta": {"kind": "fixed", "theta": t2}, "target_lane": 0,
                    "v_ref": None, "pair": "h0"}))
    return out


def _rows(cells_: list[Cell], results: list[dict]) -> list[dict]:
    rows = []
    for c, r in zip(cells_, results):
        p = c.params
        a, clamped = aggressiveness_of_theta(p["humans_theta"]["theta"])
        merged = bool(r["merged"])
        yielded = True if not merged else r["other_ahead_at_merge"]
        rows.append({"theta_1": p["theta_ego"], "theta_2": p["humans_theta"]["theta"], "human_aggressiveness": a,
                     "clamped": clamped, "seed": p["seed"], "human_offset_m": p["scenario_params"]["human_offset_m"],
                     "min_gap_m": r["min_gap_m"], "min_box_distance_m": r["min_box_distance_m"],
                     "min_centre_distance_m": r["min_centre_distance_m"], "merged": merged,
                     "merge_time_s": r["merge_time_s"], "agent1_yields": yielded,
                     "ego_collisions": r["ego_collisions"], "ego_shrink_plans": r["ego_shrink_plans"],
                     "bound_rebound_plans": r.get("bound_rebound_plans", 0),
                     "theta_1_used_mean": r["theta_ego_used_mean"], "plans": r["plans"]})
    return rows


def _grid_axes(rows):
    t1 = sorted({r["theta_1"] for r in rows})
    t2 = sorted({r["theta_2"] for r in rows})
    return t1, t2


def _cell_rows(rows, a, b):
    return [r for r in rows if r["theta_1"] == a and r["theta_2"] == b]


def _heat(ax, plt, t1, t2, M, title, cbar, fmt="{:.1f}"):
    im = ax.imshow(M, origin="lower", cmap="viridis", aspect="auto")
    ax.set_xticks(range(len(t2)), [f"{v:g}" for v in t2])
    ax.set_yticks(range(len(t1)), [f"{v:g}" for v in t1])
    ax.set_xlabel("theta_2 (human, as the planner assumes it)")
    ax.set_ylabel("theta_1 (ego)")
    ax.set_title(title, fontsize=10)
    for i in range(len(t1)):
        for j in range(len(t2)):
            if math.isfinite(M[i, j]):
                ax.text(j, i, fmt.format(M[i, j]), ha="center", va="center", color="w", fontsize=8)
    plt.colorbar(im, ax=ax, label=cbar)


def analyse_distance(cells_: list[Cell], results: list[dict], out: Path, context: dict) -> dict:
    rows = _rows(cells_, results)
    R.write_csv(out / "runs.csv", rows, list(rows[0]))
    t1, t2 = _grid_axes(rows)
    summary, gap, box = [], np.full((len(t1), len(t2)), np.nan), np.full((len(t1), len(t2)), np.nan)
    for i, a in enumerate(t1):
        for j, b in enumerate(t2):
            sel = _cell_rows(rows, a, b)
            m, lo, hi, n = mean_ci([r["min_gap_m"] for r in sel])
            mb, lob, hib, nb = mean_ci([r["min_box_distance_m"] for r in sel])
            gap[i, j], box[i, j] = m, mb
            summary.append({"theta_1": a, "theta_2": b, "runs": len(sel), "runs_with_overlap": n, "min_gap_mean_m": m,
                            "min_gap_ci95_low": lo, "min_gap_ci95_high": hi, "min_box_distance_mean_m": mb,
                            "min_box_ci95_low": lob, "min_box_ci95_high": hib,
                            "ego_collisions": sum(r["ego_collisions"] for r in sel)})
    R.write_csv(out / "summary.csv", summary, list(summary[0]))
    plt = R.pyplot()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(12, 4.6))
    _heat(a1, plt, t1, t2, gap, "mean minimum gap (cars overlapping across the road) [m]", "m")
    _heat(a2, plt, t1, t2, box, "mean minimum box distance [m]", "m", "{:.2f}")
    fig.suptitle("merge: minimum distance between agent 1 (ego) and agent 2 (human)")
    fig.tight_layout()
    fig.savefig(out / "merge_distance.png", dpi=110)
    plt.close(fig)

    averse = [r["min_gap_m"] for r in rows if r["theta_1"] > 0 and r["theta_2"] > 0]
    seeking = [r["min_gap_m"] for r in rows if r["theta_1"] < 0 and r["theta_2"] < 0]
    w = welch(averse, seeking)
    wb = welch([r["min_box_distance_m"] for r in rows if r["theta_1"] > 0 and r["theta_2"] > 0],
               [r["min_box_distance_m"] for r in rows if r["theta_1"] < 0 and r["theta_2"] < 0])
    corner = welch([r["min_gap_m"] for r in _cell_rows(rows, t1[-1], t2[-1])],
                   [r["min_gap_m"] for r in _cell_rows(rows, t1[0], t2[0])])
    ego = _ego_effect(rows, "min_gap_m")
    verdict = R.verdict_from_interval(w["diff"], w["low"], w["high"], +1)
    ours = (f"min gap, both theta > 0 minus both theta < 0: {w['diff']:+.2f} m [95 % CI {R.fmt(w['low'], 2)}, "
            f"{R.fmt(w['high'], 2)}] (p = {R.fmt(w['p'], 3)}; {w['n_a']} vs {w['n_b']} runs with overlap); "
            f"corners ({t1[-1]:g}, {t2[-1]:g}) vs ({t1[0]:g}, {t2[0]:g}): {corner['diff']:+.2f} m")
    why = _why_distance(rows, verdict)
    claims = [R.Claim("Two risk-averse agents keep a larger minimum distance than two risk-seeking ones (claim 3)",
                      ours, "qualitative (no number we could check)", verdict, why),
              R.Claim("Its ego half: a risk-averse ego (theta_1 > 0) keeps a larger minimum distance than a risk-seeking "
                      "one from the same human in the same run",
                      f"paired difference {ego['mean']:+.2f} m [95 % CI {R.fmt(ego['low'], 2)}, {R.fmt(ego['high'], 2)}] "
                      f"over {ego['n']} (theta_2, run) pairs", "(part of claim 3)",
                      R.verdict_from_interval(ego["mean"], ego["low"], ego["high"], +1), "")]
    sections = [
        ("Per cell", R.md_table(("theta_1", "theta_2", "runs", "with overlap", "min gap mean [m]", "95 % CI",
                                 "min box distance [m]", "ego collisions"),
                                [(s["theta_1"], s["theta_2"], s["runs"], s["runs_with_overlap"], s["min_gap_mean_m"],
                                  f"[{R.fmt(s['min_gap_ci95_low'], 2)}, {R.fmt(s['min_gap_ci95_high'], 2)}]",
                                  s["min_box_distance_mean_m"], s["ego_collisions"]) for s in summary])),
        ("Marginal means", _marginals(rows, "min_gap_m", "mean min gap [m]")),
        ("Box distance", f"Same comparison on the minimum box distance (always defined): {wb['diff']:+.3f} m "
                         f"[{R.fmt(wb['low'], 3)}, {R.fmt(wb['high'], 3)}], p = {R.fmt(wb['p'], 3)}."),
        ("Risk breakdowns", _breakdowns(rows)),
        ("Set-up", _setup_text(context)),
    ]
    R.write_report(out / "report.md", "Merge: minimum distance over theta_1 x theta_2", claims, sections, context)
    return {"verdict": verdict, "diff": w["diff"], "low": w["low"], "high": w["high"], "p": w["p"],
            "verdict_ego_half": claims[1].verdict, "ego_half_diff": ego["mean"], "ego_half_low": ego["low"],
            "ego_half_high": ego["high"], "ego_collisions": sum(r["ego_collisions"] for r in rows), "total_runs": len(rows)}


def _variance_shares(rows, key) -> str:
    """Which factor moves ``key``: eta^2 by theta_1, by theta_2 and by run (its start offset and SUMO seed,
    the same in every cell)."""
    v = [None if r[key] is None else float(r[key]) for r in rows]
    parts = [(name, eta_squared(v, [r[g] for r in rows])) for name, g in
             (("theta_1", "theta_1"), ("theta_2", "theta_2"), ("the run (start offset, SUMO seed)", "seed"))]
    if all(math.isnan(e) for _, e in parts):
        return "nothing (no variance)"
    return ", ".join(f"{n} {R.fmt(100 * e, 0)} %" for n, e in parts)


def _why_distance(rows, verdict) -> str:
    clamped = sorted({r["theta_2"] for r in rows if r["clamped"]})
    txt = f"share of the min gap's variance explained by {_variance_shares(rows, 'min_gap_m')}"
    if clamped:
        txt += (f"; theta_2 = {', '.join(f'{v:g}' for v in clamped)} are outside SUMO's population and get its "
                "extreme drivers (a = 0 or 1)")
    return txt


def _marginals(rows, key: str, label: str) -> str:
    """Markdown: the mean of ``key`` (and ego collisions per run) by theta_1 over all theta_2, and by
    theta_2 over all theta_1."""
    t1, t2 = _grid_axes(rows)
    out = []
    for name, axis, other in (("theta_1 (ego)", "theta_1", t1), ("theta_2 (human)", "theta_2", t2)):
        cells = []
        for v in other:
            sel = [r for r in rows if r[axis] == v]
            vals = [None if r[key] is None else float(r[key]) for r in sel]
            cells.append((v, mean_ci(vals)[0], sum(r["ego_collisions"] for r in sel) / len(sel)))
        out.append(R.md_table((name, label, "ego collisions per run"), cells))
    return "\n\n".join(out)


def _ego_effect(rows, key) -> dict:
    """Mean over (theta_2, run) of [mean ``key`` over theta_1 > 0] - [mean over theta_1 < 0], with its
    t-interval: the ego's own theta against the same human driver, start and SUMO seed."""
    diffs = []
    for t2, seed in sorted({(r["theta_2"], r["seed"]) for r in rows}):
        sel = [r for r in rows if r["theta_2"] == t2 and r["seed"] == seed and r[key] is not None]
        hi = [float(r[key]) for r in sel if r["theta_1"] > 0]
        lo = [float(r[key]) for r in sel if r["theta_1"] < 0]
        if hi and lo:
            diffs.append(float(np.mean(hi) - np.mean(lo)))
    m, low, high, n = mean_ci(diffs)
    return {"mean": m, "low": low, "high": high, "n": n}


def _breakdowns(rows) -> str:
    """Markdown: per ego theta, the plans in which the ego's theta was shrunk for a breakdown and
    those in which a breakdown was mapped onto the bound of the game instead (``planner/risk_scale.py``)."""
    t1, _ = _grid_axes(rows)
    table = R.md_table(("theta_1 (ego)", "plans", "plans with the ego's theta shrunk", "plans with a breakdown mapped "
                        "onto the game's bound"),
                       [(v, sum(r["plans"] for r in rows if r["theta_1"] == v),
                         sum(r["ego_shrink_plans"] for r in rows if r["theta_1"] == v),
                         sum(r["bound_rebound_plans"] for r in rows if r["theta_1"] == v)) for v in t1])
    return ("A shrunk theta is a breakdown of the risk-sensitive recursion that the planner answered by halving "
            "theta (the user's theta then no longer holds); a breakdown mapped onto the game's bound keeps the "
            "user's theta on the scale of the game actually solved.\n\n" + table)


def _setup_text(context) -> str:
    g = GRIDS[context["grid"]]
    return (f"`merge` with one human, {g['duration_s']:.0f} s per run; theta grid {g['thetas']}; human start offset "
            f"uniform on [{OFFSET_LOW:g}, {OFFSET_HIGH:g}] m per run; SUMO seeded by the run index. Files: `runs.csv`, "
            "`summary.csv` and the heat map PNG. The grid runs are shared by `merge-distance` and `merge-yield` "
            "(one sweep, cached by cell).")


def analyse_yield(cells_: list[Cell], results: list[dict], out: Path, context: dict) -> dict:
    rows = _rows(cells_, results)
    R.write_csv(out / "runs.csv", rows, list(rows[0]))
    t1, t2 = _grid_axes(rows)
    summary, P = [], np.full((len(t1), len(t2)), np.nan)
    for i, a in enumerate(t1):
        for j, b in enumerate(t2):
            sel = _cell_rows(rows, a, b)
            k = sum(1 for r in sel if r["agent1_yields"])
            valid = sum(1 for r in sel if r["agent1_yields"] is not None)
            p, lo, hi = proportion_ci(k, valid)
            P[i, j] = p
            mt = mean_ci([r["merge_time_s"] for r in sel])[0]
            summary.append({"theta_1": a, "theta_2": b, "runs": len(sel), "yields": k, "p_yield": p, "ci95_low": lo,
                            "ci95_high": hi, "not_merged": sum(1 for r in sel if not r["merged"]),
                            "merge_time_mean_s": mt})
    R.write_csv(out / "summary.csv", summary, list(summary[0]))
    plt = R.pyplot()
    fig, ax = plt.subplots(figsize=(6.5, 5))
    _heat(ax, plt, t1, t2, P, "P(agent 1 yields): the human passes the merge point first", "probability", "{:.2f}")
    fig.tight_layout()
    fig.savefig(out / "merge_yield.png", dpi=110)
    plt.close(fig)

    def count(pred):
        sel = [r for r in rows if pred(r) and r["agent1_yields"] is not None]
        return sum(1 for r in sel if r["agent1_yields"]), len(sel)

    k1, n1 = count(lambda r: r["theta_1"] > 0 and r["theta_2"] < 0)  # averse ego, seeking human
    k2, n2 = count(lambda r: r["theta_1"] < 0 and r["theta_2"] > 0)  # seeking ego, averse human
    d = proportion_diff_ci(k1, n1, k2, n2)
    verdict = R.verdict_from_interval(d["diff"], d["low"], d["high"], +1)
    ours = (f"P(yield) risk-averse ego vs risk-seeking human {R.fmt(k1 / n1 if n1 else math.nan, 2)} ({k1}/{n1}); "
            f"risk-seeking ego vs risk-averse human {R.fmt(k2 / n2 if n2 else math.nan, 2)} ({k2}/{n2}); "
            f"difference {d['diff']:+.2f} [95 % CI {R.fmt(d['low'], 2)}, {R.fmt(d['high'], 2)}]")
    # the ego's own theta alone, the human fixed: does a more risk-averse ego yield more?
    k3, n3 = count(lambda r: r["theta_1"] > 0)
    k4, n4 = count(lambda r: r["theta_1"] < 0)
    d_ego = proportion_diff_ci(k3, n3, k4, n4)
    yields = [dict(r, agent1_yields=None if r["agent1_yields"] is None else float(r["agent1_yields"])) for r in rows]
    why = f"share of the yield indicator's variance explained by {_variance_shares(yields, 'agent1_yields')}"
    claims = [R.Claim("The risk-averse agent yields more to the risk-seeking one (claim 4)", ours,
                      "qualitative (no number we could check)", verdict, why)]
    sections = [
        ("Per cell", R.md_table(("theta_1", "theta_2", "runs", "agent 1 yields", "P(yield)", "95 % CI (Wilson)",
                                 "not merged", "merge time [s]"),
                                [(s["theta_1"], s["theta_2"], s["runs"], s["yields"], s["p_yield"],
                                  f"[{R.fmt(s['ci95_low'], 2)}, {R.fmt(s['ci95_high'], 2)}]", s["not_merged"],
                                  s["merge_time_mean_s"]) for s in summary])),
        ("Marginal means", _marginals([dict(r, agent1_yields=None if r["agent1_yields"] is None
                                            else float(r["agent1_yields"])) for r in rows], "agent1_yields", "P(yield)")),
        ("The ego's theta alone", f"P(yield | theta_1 > 0) - P(yield | theta_1 < 0), all theta_2: "
                                  f"{d_ego['diff']:+.3f} [{R.fmt(d_ego['low'], 3)}, {R.fmt(d_ego['high'], 3)}] "
                                  f"({k3}/{n3} vs {k4}/{n4})."),
        ("Definition", "Agent 1 (the ego) yields when agent 2 (the human) is ahead, larger x, at the first step from "
                       "which the ego stays on the main carriageway (the merge time of `service.run_report`): agent 2 "
                       "passed the merge point first. An ego that does not merge within the run counts as yielding."),
        ("Set-up", _setup_text(context)),
    ]
    R.write_report(out / "report.md", "Merge: who yields, over theta_1 x theta_2", claims, sections, context)
    return {"verdict": verdict, "diff": d["diff"], "low": d["low"], "high": d["high"],
            "ego_theta_diff": d_ego["diff"], "ego_theta_low": d_ego["low"], "ego_theta_high": d_ego["high"]}
