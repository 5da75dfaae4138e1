"""The paper's merge experiments in the paper's setting: both agents follow the feedback
equilibrium of the risk-sensitive game, noise sampled (``experiments.equilibrium``).

* ``equilibrium-merge``: the theta_1 x theta_2 grid; minimum distance (claim 3) and who yields
  (claim 4), with confidence intervals, as heat maps; how much of the minimum distance's variance
  the two thetas explain together.
* ``equilibrium-baseline``: claim 5 as Wang et al. measured it: agent 1 plans with the human's
  theta set to 0 (their neutral baseline) or to the true one, the human plays its true theta; the
  error is |expected - observed minimum distance| (expected: agent 1's own equilibrium prediction
  at the start), RMSE of each beside the paper's 0.0425 m.

Run ``r`` of every cell has the same start offset and noise seed (common random numbers).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from . import report as R
from .cells import Cell
from .metrics import eta_squared, mean_ci, proportion_ci, proportion_diff_ci, rmse, welch

NAMES = ("equilibrium-merge", "equilibrium-baseline", "two-egos-merge")
TWO_EGO_SETUP = ("SUMO merge: agent 1 (`ego`) on the ramp, agent 2 (`ego2`) in lane 0 in the human's place, each "
                 "planned in lock-step by its own planning loop (`plan_step`, default `PlannerConfig`, target lane 0) "
                 "with its own theta and the other's true theta as its estimate. Figure: `two_egos_merge.png`.")
OFFSET_RANGE = (-12.0, 12.0)  # [m] agent 2's start relative to agent 1: where the merge is contested
OFFSET_SEED = 20200601
GRIDS = {
    "tiny": {"thetas": [-5.0, 5.0], "runs": 1, "duration_s": 4.0},
    "full": {"thetas": [-5.0, -3.0, -1.0, 1.0, 3.0, 5.0], "runs": 20, "duration_s": 9.0},
}
BASELINE_THETA_1 = 0.0  # agent 1's own theta in claim 5 (the paper's ego plays neutral against the human)


def offset(run: int) -> float:
    """Agent 2's start offset [m] in run ``run`` (the same in every cell)."""
    return round(float(np.random.default_rng([OFFSET_SEED, run]).uniform(*OFFSET_RANGE)), 2)


def _cell(theta_1: float, theta_2: float, run: int, duration_s: float, belief_2: float | None) -> Cell:
    return Cell("equilibrium", {"theta_1": theta_1, "theta_2": theta_2, "belief_2": belief_2, "seed": run,
                                "human_offset_m": offset(run), "duration_s": duration_s})


def cells(grid: str, runs: int | None, risk_map=None, name: str = "equilibrium-merge") -> list[Cell]:
    g = GRIDS[grid]
    n = g["runs"] if runs is None else runs
    return [_cell(a, b, r, g["duration_s"], None) for a in g["thetas"] for b in g["thetas"] for r in range(n)]


def baseline_cells(grid: str, runs: int | None, risk_map=None) -> list[Cell]:
    g = GRIDS[grid]
    n = g["runs"] if runs is None else runs
    return [_cell(BASELINE_THETA_1, b, r, g["duration_s"], belief) for b in g["thetas"] for r in range(n)
            for belief in (0.0, b)]


def two_ego_cells(grid: str, runs: int | None, risk_map=None) -> list[Cell]:
    """The same grid in SUMO with both merge agents planned (``experiments.two_egos``): agent 2's
    start offset per run as in the SUMO merge experiments (``exp_merge.offset``)."""
    from .exp_merge import offset as sumo_offset

    g = GRIDS[grid]
    n = g["runs"] if runs is None else runs
    return [Cell("two_egos", {"theta_1": a, "theta_2": b, "belief_2": None, "seed": r, "human_offset_m": sumo_offset(r),
                              "duration_s": TWO_EGO_DURATION_S[grid]})
            for a in g["thetas"] for b in g["thetas"] for r in range(n)]


TWO_EGO_DURATION_S = {"tiny": 10.0, "full": 25.0}  # [s] full: the ramp and the merge; tiny: the pipeline only


def run_cell(params: dict) -> dict:
    """One sampled two-agent merge (the ``equilibrium`` cell kind)."""
    import time
    from dataclasses import asdict

    from riskgame.planner.core import PlannerConfig
    from riskgame.sumo_scenarios.roads import road_for_scenario

    from .equilibrium import MergeSetup, simulate_merge

    t0 = time.perf_counter()
    road = road_for_scenario("merge")
    setup = MergeSetup(human_offset_m=float(params["human_offset_m"]), duration_s=float(params["duration_s"]))
    out = simulate_merge(float(params["theta_1"]), float(params["theta_2"]), int(params["seed"]), road,
                         PlannerConfig(), setup, belief_2=params.get("belief_2"))
    res = {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in asdict(out).items()}
    res["wall_s"] = round(time.perf_counter() - t0, 3)
    return res


def _rows(cells_, results) -> list[dict]:
    return [{"theta_1": c.params["theta_1"], "theta_2": c.params["theta_2"], "belief_2": c.params["belief_2"],
             "seed": c.params["seed"], "human_offset_m": c.params["human_offset_m"], **r}
            for c, r in zip(cells_, results)]


def _num(v) -> float:
    return math.nan if v is None else float(v)


def _heat(ax, plt, axis, M, title, label, fmt):
    im = ax.imshow(M, origin="lower", cmap="viridis", aspect="auto")
    ax.set_xticks(range(len(axis)), [f"{v:g}" for v in axis])
    ax.set_yticks(range(len(axis)), [f"{v:g}" for v in axis])
    ax.set_xlabel("theta_2 (agent 2, lane 0)")
    ax.set_ylabel("theta_1 (agent 1, merging)")
    ax.set_title(title, fontsize=10)
    for i in range(M.shape[0]):
        for j in range(M.shape[1]):
            if math.isfinite(M[i, j]):
                ax.text(j, i, fmt.format(M[i, j]), ha="center", va="center", color="w", fontsize=8)
    plt.colorbar(im, ax=ax, label=label)


def analyse_two_egos(cells_, results, out: Path, context: dict) -> dict:
    """``analyse_merge`` on the SUMO runs with both agents planned."""
    return analyse_merge(cells_, results, out, context, setting="two_egos")


def analyse_merge(cells_, results, out: Path, context: dict, setting: str = "equilibrium") -> dict:
    rows = _rows(cells_, results)
    R.write_csv(out / "runs.csv", rows, list(rows[0]))
    axis = sorted({r["theta_1"] for r in rows})
    dist = np.full((len(axis), len(axis)), np.nan)
    yld = np.full_like(dist, np.nan)
    table = []
    for i, a in enumerate(axis):
        for j, b in enumerate(axis):
            sel = [r for r in rows if r["theta_1"] == a and r["theta_2"] == b]
            m, lo, hi, n = mean_ci([_num(r["min_box_distance_m"]) for r in sel])
            k = sum(bool(r["agent1_yields"]) for r in sel)
            p, plo, phi = proportion_ci(k, len(sel))
            dist[i, j], yld[i, j] = m, p
            table.append((a, b, len(sel), m, f"[{R.fmt(lo, 2)}, {R.fmt(hi, 2)}]", p, f"[{R.fmt(plo, 2)}, {R.fmt(phi, 2)}]",
                          sum(bool(r["contact"]) for r in sel), sum(int(r["shrunk_steps"]) for r in sel)))
    plt = R.pyplot()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(12, 4.6))
    _heat(a1, plt, axis, dist, "mean minimum box distance [m]", "m", "{:.2f}")
    _heat(a2, plt, axis, yld, "P(agent 1 yields: agent 2 passes the merge point first)", "probability", "{:.2f}")
    fig.suptitle("merge, both agents at the feedback equilibrium (noise sampled)" if setting == "equilibrium"
                 else "SUMO merge, both agents planned by their own planner (two egos)")
    fig.tight_layout()
    fig.savefig(out / f"{setting}_merge.png", dpi=110)
    plt.close(fig)

    d = [_num(r["min_box_distance_m"]) for r in rows]
    share = eta_squared(d, [(r["theta_1"], r["theta_2"]) for r in rows])
    w = welch([_num(r["min_box_distance_m"]) for r in rows if r["theta_1"] > 0 and r["theta_2"] > 0],
              [_num(r["min_box_distance_m"]) for r in rows if r["theta_1"] < 0 and r["theta_2"] < 0])
    v3 = R.verdict_from_interval(w["diff"], w["low"], w["high"], +1)
    # claim 4: the risk-averse agent yields more to the risk-seeking one. Agent 1 averse vs seeking
    # agent 2, against agent 1 seeking vs averse agent 2 (the same pairing with the roles swapped).
    ave = [r for r in rows if r["theta_1"] > 0 and r["theta_2"] < 0]
    see = [r for r in rows if r["theta_1"] < 0 and r["theta_2"] > 0]
    pd = proportion_diff_ci(sum(bool(r["agent1_yields"]) for r in ave), len(ave),
                            sum(bool(r["agent1_yields"]) for r in see), len(see))
    v4 = R.verdict_from_interval(pd["diff"], pd["low"], pd["high"], +1)
    shares = ", ".join(f"{name} {R.fmt(100 * eta_squared(d, [r[g] for r in rows]), 0)} %"
                       for name, g in (("theta_1", "theta_1"), ("theta_2", "theta_2"), ("the run", "seed")))
    claims = [
        R.Claim("Two risk-averse agents keep a larger minimum distance than two risk-seeking ones (claim 3)",
                f"min box distance, both theta > 0 minus both theta < 0: {w['diff']:+.2f} m "
                f"[95 % CI {R.fmt(w['low'], 2)}, {R.fmt(w['high'], 2)}], p = {R.fmt(w['p'], 3)}",
                "qualitative", v3, f"variance explained by theta_1 and theta_2 together {R.fmt(100 * share, 0)} % "
                                    f"(target >= 30 %); singly: {shares}"),
        R.Claim("The risk-averse agent yields more to the risk-seeking one (claim 4)",
                f"P(agent 1 yields; averse vs seeking) - P(agent 1 yields; seeking vs averse) = {pd['diff']:+.2f} "
                f"[95 % CI {R.fmt(pd['low'], 2)}, {R.fmt(pd['high'], 2)}] ({len(ave)} and {len(see)} runs)",
                "qualitative", v4, ""),
    ]
    sections = [("Per cell", R.md_table(("theta_1", "theta_2", "runs", "min box distance [m]", "95 % CI", "P(agent 1 yields)",
                                         "95 % CI", "runs with contact", "theta-shrink steps"), table)),
                ("Set-up", TWO_EGO_SETUP if setting == "two_egos" else "Each agent solves the scene's game from its own side every 0.1 s (the planner's "
                           "`plan_step`, default `PlannerConfig`), applies its first equilibrium control plus a sampled "
                           "unmodelled acceleration (the game's noise), and the double integrator steps. Agent 1 starts "
                           f"at x = 420 m on the acceleration lane at 20 m/s, agent 2 in lane 0 at 22 m/s, offset uniform "
                           f"on {OFFSET_RANGE} m per run. Figure: `equilibrium_merge.png`.")]
    title = ("Merge at the feedback equilibrium" if setting == "equilibrium" else "SUMO merge with two egos")
    R.write_report(out / "report.md", f"{title}: distance and yielding over theta_1 x theta_2", claims, sections, context)
    return {"verdict_claim3": v3, "claim3_diff": w["diff"], "claim3_low": w["low"], "claim3_high": w["high"],
            "verdict_claim4": v4, "claim4_diff": pd["diff"], "claim4_low": pd["low"], "claim4_high": pd["high"],
            "variance_explained_by_thetas": share, "runs_with_contact": sum(bool(r["contact"]) for r in rows),
            "total_runs": len(rows)}


def analyse_baseline(cells_, results, out: Path, context: dict) -> dict:
    rows = _rows(cells_, results)
    for r in rows:
        e, o = _num(r["expected_min_box_distance_m"]), _num(r["min_box_distance_m"])
        r["abs_error_m"] = abs(e - o) if math.isfinite(e) and math.isfinite(o) else None
        r["belief"] = "neutral" if r["belief_2"] == 0.0 and r["theta_2"] != 0.0 else "true"
    R.write_csv(out / "runs.csv", rows, list(rows[0]))
    neutral = [r["abs_error_m"] for r in rows if r["belief"] == "neutral"]
    true = [r["abs_error_m"] for r in rows if r["belief"] == "true" and r["theta_2"] != 0.0]
    rn, nn = rmse(neutral)
    rt, nt = rmse(true)
    w = welch([e * e for e in neutral if e is not None], [e * e for e in true if e is not None])
    verdict = R.verdict_from_interval(w["diff"], w["low"], w["high"], +1)
    claims = [R.Claim("Assuming a neutral theta for the human errs more in the minimum distance than its true theta (claim 5)",
                      f"RMSE neutral {R.fmt(rn, 3)} m ({nn} runs) vs true {R.fmt(rt, 3)} m ({nt} runs); "
                      f"mean squared error difference {w['diff']:+.3f} m^2 [95 % CI {R.fmt(w['low'], 3)}, {R.fmt(w['high'], 3)}]",
                      "at most 0.0425 m RMSE (about 10 %)", verdict, "")]
    by = []
    for b in sorted({r["theta_2"] for r in rows}):
        sel_n = [r["abs_error_m"] for r in rows if r["theta_2"] == b and r["belief"] == "neutral"]
        sel_t = [r["abs_error_m"] for r in rows if r["theta_2"] == b and r["belief"] == "true"]
        by.append((b, rmse(sel_n)[0] if sel_n else math.nan, rmse(sel_t)[0]))
    plt = R.pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    xs = np.arange(len(by))
    ax.bar(xs - 0.2, [b[1] for b in by], 0.4, label="agent 1 assumes theta_2 = 0")
    ax.bar(xs + 0.2, [b[2] for b in by], 0.4, label="agent 1 knows theta_2")
    ax.set_xticks(xs, [f"{b[0]:g}" for b in by])
    ax.set_xlabel("theta_2 (the human's true theta)")
    ax.set_ylabel("RMSE of the minimum distance [m]")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "equilibrium_baseline.png", dpi=110)
    plt.close(fig)
    R.write_report(out / "report.md", "Neutral vs true theta for the human, at the feedback equilibrium", claims,
                   [("RMSE by the human's true theta", R.md_table(("theta_2", "RMSE neutral [m]", "RMSE true [m]"), by))],
                   context)
    return {"verdict": verdict, "rmse_neutral_m": rn, "rmse_true_m": rt, "total_runs": len(rows)}
