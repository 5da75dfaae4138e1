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
from .metrics import eta_squared, mean_ci, proportion_ci, rmse, welch

NAMES = ("equilibrium-merge", "equilibrium-baseline", "two-egos-merge")
TWO_EGO_SETUP = ("SUMO merge: agent 1 (`ego`) on the ramp, agent 2 (`ego2`) in lane 0 in the human's place, each "
                 "planned in lock-step by its own planning loop (`plan_step`, default `PlannerConfig`, target lane 0) "
                 "with its own theta and the other's true theta as its estimate. Figure: `two_egos_merge.png`.")
OFFSET_RANGE = (-9.0, 9.0)  # [m] agent 2's start relative to agent 1: where the merge is contested (at
#   constant speeds they reach the merge point inside each other's proximity ellipse, |dx| < prox_Lx = 9 m)
OFFSET_SEED = 20200601
MODEL_VERSION = 2  # of the zipper merge (``experiments.equilibrium``): in the cell key, so a change is re-run
GRIDS = {
    "tiny": {"thetas": [-5.0, 5.0], "runs": 1, "samples": 2, "duration_s": 8.0},
    "full": {"thetas": [-5.0, -3.0, -1.0, 1.0, 3.0, 5.0], "runs": 20, "samples": 10, "duration_s": 8.0},
}
BASELINE_THETA_1 = 0.0  # agent 1's own theta in claim 5 (the paper's ego plays neutral against the human)


def offset(run: int) -> float:
    """Agent 2's start offset [m] in run ``run`` (the same in every cell)."""
    return round(float(np.random.default_rng([OFFSET_SEED, run]).uniform(*OFFSET_RANGE)), 2)


def _cell(theta_1: float, theta_2: float, run: int, g: dict, belief_2: float | None) -> Cell:
    """Run ``run`` of a cell: one offset, its equilibria solved once, ``samples`` noise draws."""
    return Cell("equilibrium", {"theta_1": theta_1, "theta_2": theta_2, "belief_2": belief_2, "seed": run,
                                "human_offset_m": offset(run), "duration_s": g["duration_s"],
                                "samples": g["samples"], "setting": f"zipper-{MODEL_VERSION}"})


def cells(grid: str, runs: int | None, risk_map=None, name: str = "equilibrium-merge") -> list[Cell]:
    g = GRIDS[grid]
    n = g["runs"] if runs is None else runs
    return [_cell(a, b, r, g, None) for a in g["thetas"] for b in g["thetas"] for r in range(n)]


def baseline_cells(grid: str, runs: int | None, risk_map=None) -> list[Cell]:
    g = GRIDS[grid]
    n = g["runs"] if runs is None else runs
    return [_cell(BASELINE_THETA_1, b, r, g, belief) for b in g["thetas"] for r in range(n)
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
    """One offset of the two-agent merge (the ``equilibrium`` cell kind): its equilibria and
    ``samples`` sampled runs (``experiments.equilibrium.simulate_merge``)."""
    import time
    from dataclasses import asdict

    from .equilibrium import ZipperMerge, simulate_merge

    t0 = time.perf_counter()
    setup = ZipperMerge(offset_m=float(params["human_offset_m"]), horizon_s=float(params["duration_s"]))
    outs = simulate_merge(float(params["theta_1"]), float(params["theta_2"]), int(params["seed"]), setup,
                          belief_2=params.get("belief_2"), samples=int(params["samples"]))
    clean = [{k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in asdict(o).items()}
             for o in outs]
    return {"samples": clean, "wall_s": round(time.perf_counter() - t0, 3)}


def _rows(cells_, results) -> list[dict]:
    """One row per sampled run (an ``equilibrium`` cell holds several, a ``two_egos`` one)."""
    rows = []
    for c, r in zip(cells_, results):
        head = {"theta_1": c.params["theta_1"], "theta_2": c.params["theta_2"], "belief_2": c.params["belief_2"],
                "seed": c.params["seed"], "human_offset_m": c.params["human_offset_m"]}
        for k, s in enumerate(r.get("samples", [r])):
            rows.append({**head, "sample": k, **{key: v for key, v in s.items() if key != "wall_s"}})
    return rows


def _num(v) -> float:
    return math.nan if v is None else float(v)


def _heat(ax, plt, axis, M, title, label, fmt, roles=("agent 1, merging", "agent 2, lane 0")):
    im = ax.imshow(M, origin="lower", cmap="viridis", aspect="auto")
    ax.set_xticks(range(len(axis)), [f"{v:g}" for v in axis])
    ax.set_yticks(range(len(axis)), [f"{v:g}" for v in axis])
    ax.set_xlabel(f"theta_2 ({roles[1]})")
    ax.set_ylabel(f"theta_1 ({roles[0]})")
    ax.set_title(title, fontsize=10)
    for i in range(M.shape[0]):
        for j in range(M.shape[1]):
            if math.isfinite(M[i, j]):
                ax.text(j, i, fmt.format(M[i, j]), ha="center", va="center", color="w", fontsize=8)
    plt.colorbar(im, ax=ax, label=label)


def analyse_two_egos(cells_, results, out: Path, context: dict) -> dict:
    """``analyse_merge`` on the SUMO runs with both agents planned."""
    return analyse_merge(cells_, results, out, context, setting="two_egos")


def _units(rows: list[dict], key: str) -> dict:
    """Mean of ``key`` per run (theta_1, theta_2, seed): the runs of one offset share it, so the
    sampled runs are not independent; the intervals of the claims are over these run means."""
    acc: dict = {}
    for r in rows:
        acc.setdefault((r["theta_1"], r["theta_2"], r["seed"]), []).append(_num(r[key]))
    return {k: float(np.mean(v)) for k, v in acc.items()}


def _paired(units: dict, in_a, in_b) -> dict:
    """The mean over the cells ``in_a`` minus that over ``in_b`` (cell keys (theta_1, theta_2)),
    per run (the offsets and noise draws are the same in every cell: common random numbers), with
    the Student-t interval of the mean difference over the runs."""
    a: dict = {}
    b: dict = {}
    for (t1, t2, seed), v in units.items():
        if not math.isfinite(v):
            continue
        if in_a((t1, t2)):
            a.setdefault(seed, []).append(v)
        elif in_b((t1, t2)):
            b.setdefault(seed, []).append(v)
    diffs = [float(np.mean(a[k]) - np.mean(b[k])) for k in sorted(set(a) & set(b))]
    m, lo, hi, n = mean_ci(diffs)
    if n < 2:  # one run gives no interval
        lo = hi = math.nan
    return {"diff": m, "low": lo, "high": hi, "n": n}


def analyse_merge(cells_, results, out: Path, context: dict, setting: str = "equilibrium") -> dict:
    rows = _rows(cells_, results)
    R.write_csv(out / "runs.csv", rows, list(rows[0]))
    eq = setting == "equilibrium"
    for r in rows:
        r["agent1_yields"] = float(bool(r["agent1_yields"]))
    axis = sorted({r["theta_1"] for r in rows})
    dist = np.full((len(axis), len(axis)), np.nan)
    yld = np.full_like(dist, np.nan)
    table = []
    for i, a in enumerate(axis):
        for j, b in enumerate(axis):
            sel = [r for r in rows if r["theta_1"] == a and r["theta_2"] == b]
            m, lo, hi, n = mean_ci(list(_units(sel, "min_box_distance_m").values()))
            k = sum(bool(r["agent1_yields"]) for r in sel)
            p, plo, phi = proportion_ci(k, len(sel))
            dist[i, j], yld[i, j] = m, p
            first = [r for r in sel if r.get("sample", 0) == 0]
            extra = ((R.fmt(float(np.mean([_num(r["expected_min_box_distance_m"]) for r in first])), 2),
                      R.fmt(float(np.mean([bool(r["expected_agent1_yields"]) for r in first])), 2),
                      R.fmt(float(np.mean([_num(r["theta_game_1"]) for r in first])), 3),
                      sum(int(r["shrunk"]) for r in first)) if eq else
                     (sum(int(r["shrunk_steps"]) for r in sel),))
            table.append((a, b, len(sel), m, f"[{R.fmt(lo, 2)}, {R.fmt(hi, 2)}]", p, f"[{R.fmt(plo, 2)}, {R.fmt(phi, 2)}]",
                          sum(bool(r["contact"]) for r in sel)) + extra)
    plt = R.pyplot()
    fig, axes = plt.subplots(1, 3 if eq else 2, figsize=(18 if eq else 12, 4.6))
    roles = ("agent 1, left approach lane", "agent 2, right approach lane") if eq else ("agent 1, merging", "agent 2, lane 0")
    _heat(axes[0], plt, axis, dist, "mean minimum box distance [m]", "m", "{:.2f}", roles)
    _heat(axes[1], plt, axis, yld, "P(agent 1 yields: agent 2 passes the merge point first)", "probability", "{:.2f}",
          roles)
    if eq:
        share_m = np.array([[np.nanmean([_num(r["agent1_share"]) for r in rows if r["theta_1"] == a and r["theta_2"] == b])
                             for b in axis] for a in axis])
        _heat(axes[2], plt, axis, share_m, "agent 1's share of the room made", "share", "{:.2f}", roles)
    fig.suptitle("zipper merge, both agents at the feedback equilibrium (noise sampled)" if eq
                 else "SUMO merge, both agents planned by their own planner (two egos)")
    fig.tight_layout()
    fig.savefig(out / f"{setting}_merge.png", dpi=110)
    plt.close(fig)

    d = [_num(r["min_box_distance_m"]) for r in rows]
    share = eta_squared(d, [(r["theta_1"], r["theta_2"]) for r in rows])
    # within an offset: the values less their offset's mean (the design is balanced: every cell has
    # the same offsets), the share of what is left that the two thetas explain
    by_seed: dict = {}
    for r, v in zip(rows, d):
        by_seed.setdefault(r["seed"], []).append(v)
    seed_mean = {k: float(np.nanmean(v)) for k, v in by_seed.items()}
    within = eta_squared([v - seed_mean[r["seed"]] for r, v in zip(rows, d)],
                         [(r["theta_1"], r["theta_2"]) for r in rows])
    same = {"both averse": lambda k: k[0] > 0 and k[1] > 0, "both seeking": lambda k: k[0] < 0 and k[1] < 0,
            "averse vs seeking": lambda k: k[0] > 0 and k[1] < 0, "seeking vs averse": lambda k: k[0] < 0 and k[1] > 0}
    w = _paired(_units(rows, "min_box_distance_m"), same["both averse"], same["both seeking"])
    wu = welch([v for k, v in _units(rows, "min_box_distance_m").items() if same["both averse"](k)],
               [v for k, v in _units(rows, "min_box_distance_m").items() if same["both seeking"](k)])
    v3 = R.verdict_from_interval(w["diff"], w["low"], w["high"], +1)
    # claim 4: the risk-averse agent yields more to the risk-seeking one. Agent 1 averse vs seeking
    # agent 2, against agent 1 seeking vs averse agent 2 (the same pairing with the roles swapped).
    pd = _paired(_units(rows, "agent1_yields"), same["averse vs seeking"], same["seeking vs averse"])
    v4 = R.verdict_from_interval(pd["diff"], pd["low"], pd["high"], +1)
    room = None
    if eq:
        room = _paired(_units(rows, "agent1_share"), same["averse vs seeking"], same["seeking vs averse"])
    groups = (("theta_1", lambda r: r["theta_1"]), ("theta_2", lambda r: r["theta_2"]),
              ("the offset (run)", lambda r: r["seed"]),
              ("thetas and offset together", lambda r: (r["theta_1"], r["theta_2"], r["seed"])))
    shares = ", ".join(f"{name} {R.fmt(100 * eta_squared(d, [g(r) for r in rows]), 0)} %" for name, g in groups)
    unit = "runs (offsets), each cell group averaged over its cells and noise draws, paired by run"
    claims = [
        R.Claim("Two risk-averse agents keep a larger minimum distance than two risk-seeking ones (claim 3)",
                f"min box distance, both theta > 0 minus both theta < 0: {w['diff']:+.3f} m "
                f"[95 % CI {R.fmt(w['low'], 3)}, {R.fmt(w['high'], 3)}] ({w['n']} {unit}); unpaired "
                f"(Welch over run means): [{R.fmt(wu['low'], 3)}, {R.fmt(wu['high'], 3)}], p = {R.fmt(wu['p'], 3)}",
                "qualitative", v3, f"variance explained by theta_1 and theta_2 together {R.fmt(100 * share, 0)} % "
                                    f"(target >= 30 %); singly: {shares}; within an offset the thetas explain "
                                    f"{R.fmt(100 * within, 0)} % of what is left"),
        R.Claim("The risk-averse agent yields more to the risk-seeking one (claim 4)",
                f"P(agent 1 yields; averse vs seeking) - P(agent 1 yields; seeking vs averse) = {pd['diff']:+.3f} "
                f"[95 % CI {R.fmt(pd['low'], 3)}, {R.fmt(pd['high'], 3)}] ({pd['n']} {unit})",
                "qualitative", v4, ""),
    ]
    if room is not None:
        claims.append(R.Claim(
            "The risk-averse agent makes more of the room (not the paper's metric: who adapts, whoever goes first)",
            f"agent 1's share of the separation gained, averse vs seeking minus seeking vs averse: {room['diff']:+.3f} "
            f"[95 % CI {R.fmt(room['low'], 3)}, {R.fmt(room['high'], 3)}] ({room['n']} {unit})",
            "-", R.verdict_from_interval(room["diff"], room["low"], room["high"], +1), ""))
    header = ("theta_1", "theta_2", "runs", "min box distance [m]", "95 % CI", "P(agent 1 yields)", "95 % CI",
              "runs with contact") + (("nominal min distance [m]", "nominal P(agent 1 yields)",
                                       "theta_game_1", "theta shrinks") if eq else ("theta-shrink steps",))
    setup_text = TWO_EGO_SETUP if not eq else EQ_SETUP
    sections = [("Per cell", R.md_table(header, table)), ("Set-up", setup_text)]
    if eq:
        b = [_num(r["bound_1"]) for r in rows if r.get("sample", 0) == 0]
        sections.append(("theta* (the scene's bound, agent 1, per offset)",
                         f"median {R.fmt(float(np.median(b)), 3)}, range [{R.fmt(min(b), 3)}, {R.fmt(max(b), 3)}]; "
                         f"+5 plays at 0.7 theta*. Largest applied |control| over all runs "
                         f"{R.fmt(max(_num(r['max_abs_accel']) for r in rows), 2)} m/s2."))
    title = ("Zipper merge at the feedback equilibrium" if eq else "SUMO merge with two egos")
    R.write_report(out / "report.md", f"{title}: distance and yielding over theta_1 x theta_2", claims, sections, context)
    return {"verdict_claim3": v3, "claim3_diff": w["diff"], "claim3_low": w["low"], "claim3_high": w["high"],
            "verdict_claim4": v4, "claim4_diff": pd["diff"], "claim4_low": pd["low"], "claim4_high": pd["high"],
            "room_share_diff": None if room is None else room["diff"],
            "room_share_low": None if room is None else room["low"],
            "room_share_high": None if room is None else room["high"],
            "variance_explained_by_thetas": share, "variance_explained_within_offset": within, "runs_with_contact": sum(bool(r["contact"]) for r in rows),
            "total_runs": len(rows)}


EQ_SETUP = ("A symmetric zipper merge (`experiments/equilibrium.py`, `ZipperMerge`): two approach lanes side by side "
            "(centres y = -1.6 m for agent 1, +1.6 m for agent 2) converge over 40 m into one lane at the merge point, "
            "60 m ahead of the pair's centre; both start at 20 m/s and want 20 m/s; agent 2 starts ahead of agent 1 by an offset uniform on "
            f"{OFFSET_RANGE} m (one offset per run, the same in every cell). Both agents have the same cost structure "
            "(the planner's `GameWeights`) and the same noise (unmodelled acceleration, 1.0 m/s2 along, 0.2 m/s2 across: "
            "the planner's figure for a human). theta on the scene's scale: theta_game = (theta / 5) 0.7 theta*, theta* "
            "the bound of the risk-neutral equilibrium's LQ game in which the player does not break down whatever the "
            "other plays at +-5. The feedback Nash equilibrium (iterative LEQ, 8 s horizon) is solved once per run; "
            "both agents then follow its feedback strategy u = U_t - P_t (x - X_t) while the sampled noise acts "
            "(several noise draws per run). 'Nominal': the equilibrium's own noiseless path. "
            "Figure: `equilibrium_merge.png`.")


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
    # paired: the neutral and the true run of one (theta_2, offset, noise draw) share the offset and
    # the noise; per (theta_2, offset) the mean squared-error difference over the draws, then the
    # Student-t interval over those
    sq: dict = {}
    for r in rows:
        if r["abs_error_m"] is not None and (r["belief"] == "neutral" or r["theta_2"] != 0.0):
            sq.setdefault((r["theta_2"], r["seed"]), {}).setdefault(r["belief"], []).append(r["abs_error_m"] ** 2)
    m, lo, hi, npair = mean_ci([float(np.mean(v["neutral"]) - np.mean(v["true"])) for v in sq.values()
                                if "neutral" in v and "true" in v])
    if npair < 2:
        lo = hi = math.nan
    w = {"diff": m, "low": lo, "high": hi}
    verdict = R.verdict_from_interval(w["diff"], w["low"], w["high"], +1)
    observed = float(np.nanmean([_num(r["min_box_distance_m"]) for r in rows]))
    # the same on run means: |expected - the mean observed over the noise draws of one offset|
    means: dict = {}
    for r in rows:
        if r["belief"] == "neutral" or r["theta_2"] != 0.0:
            means.setdefault((r["belief"], r["theta_2"], r["seed"]), []).append(_num(r["min_box_distance_m"]))
    exp_of = {(r["belief"], r["theta_2"], r["seed"]): _num(r["expected_min_box_distance_m"]) for r in rows}
    run_err = {k: abs(exp_of[k] - float(np.mean(v))) for k, v in means.items()}
    rn_m, _ = rmse([e for k, e in run_err.items() if k[0] == "neutral"])
    rt_m, _ = rmse([e for k, e in run_err.items() if k[0] == "true"])
    claims = [R.Claim("Assuming a neutral theta for the human errs more in the minimum distance than its true theta (claim 5)",
                      f"RMSE neutral {R.fmt(rn, 3)} m ({nn} runs) vs true {R.fmt(rt, 3)} m ({nt} runs), "
                      f"{R.fmt(100 * rn / observed, 0)} % and {R.fmt(100 * rt / observed, 0)} % of the mean observed "
                      f"minimum distance {R.fmt(observed, 3)} m; mean squared error difference {w['diff']:+.4f} m^2 "
                      f"[95 % CI {R.fmt(w['low'], 4)}, {R.fmt(w['high'], 4)}] (paired by theta_2 and offset, "
                      f"{npair} pairs); against the mean over the noise draws "
                      f"of each offset: RMSE neutral {R.fmt(rn_m, 3)} m vs true {R.fmt(rt_m, 3)} m",
                      "0.0425 m RMSE (about 10 %)", verdict, "")]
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
                   [("RMSE by the human's true theta", R.md_table(("theta_2", "RMSE neutral [m]", "RMSE true [m]"), by)),
                    ("Set-up", "The zipper merge of `equilibrium-merge` (below). Agent 1 (the ego) plays theta 0 and "
                               "the equilibrium of the game in which agent 2's theta is 0 (Wang et al.'s neutral "
                               "baseline) or agent 2's true theta; agent 2 plays the equilibrium of the true game. "
                               "Expected: the minimum box distance along agent 1's own equilibrium; observed: that "
                               "of each sampled run (the neutral and the true run of one offset share the noise "
                               "draws). Figure: `equilibrium_baseline.png`.\n\n" + EQ_SETUP)],
                   context)
    return {"verdict": verdict, "rmse_neutral_m": rn, "rmse_true_m": rt, "rmse_neutral_run_mean_m": rn_m,
            "rmse_true_run_mean_m": rt_m, "mean_observed_min_distance_m": observed, "total_runs": len(rows)}
