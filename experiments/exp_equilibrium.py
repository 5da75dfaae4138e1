"""The paper's merge experiments in the paper's setting: both agents follow the feedback
equilibrium of the risk-sensitive game, noise sampled (``experiments.equilibrium``).

* ``equilibrium-merge``: the theta_1 x theta_2 grid; minimum distance (claim 3) and who yields
  (claim 4), with confidence intervals, as heat maps; how much of the minimum distance's variance
  the two thetas explain together.
* ``equilibrium-baseline``: claim 5 as Wang et al. measured it: agent 1 plans with the human's
  theta set to 0 (their neutral baseline) or to the true one, the human plays its true theta; the
  error is |expected - observed minimum distance| (expected: agent 1's own equilibrium prediction
  at the start), RMSE of each beside the paper's 0.0425 m.

Two designs, both in every run of the grid. The paper's: a few fixed configurations
(``CONFIG_OFFSETS``: the tie and symmetric offsets), each with ``draws`` noise draws per cell;
draw k of a configuration has the same noise in every cell, and the claims are paired by draw.
The earlier one, reported beside it: one random offset per run, run ``r`` of every cell with the
same offset and noise seed (common random numbers), the claims paired by run.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np

from riskgame.planner.risk_scale import RiskScale, seeking_reach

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
# The paper's setting (Wang et al. 2020, Sec. VI; Chandra et al. 2022): a fixed scene, the samples
# of a cell are draws of the game's noise. The design, fixed before it was measured: the tie
# (offset 0, the geometry favours neither agent), +-1 m (inside the noise's open-loop reach: the
# relative position's s.d. at the merge point, 3 s ahead, is about 1.3 m for 1 m/s2 each) and
# +-3 m (beyond it, still contested); a symmetric set, so pooled over it neither agent is favoured.
CONFIG_OFFSETS = (-3.0, -1.0, 0.0, 1.0, 3.0)  # [m] agent 2's start ahead of agent 1
CONFIG_SEED = 7000  # noise seed of configuration c: CONFIG_SEED + c (draw k the same in every cell)
# Equilibrium selection by payoff dominance (``equilibrium.select_equilibrium``), added after claim
# 4 had been measured with the solve's own start: it is therefore also measured on configurations
# fixed before it was first run and never used before (speeds 15 and 25 m/s instead of 20, offsets
# 0 and +-0.5 m), with both selections, so the rule is tested where it was not found.
CONFIRM_CONFIGS = tuple((v, o) for v in (15.0, 25.0) for o in (-0.5, 0.0, 0.5))  # (speed [m/s], offset [m])
CONFIRM_SEED = 7100  # noise seed of confirmation configuration c: CONFIRM_SEED + c
DEFAULT_SPEED = 20.0  # [m/s] ``ZipperMerge.speed``, the cells without a "speed" parameter
MODEL_VERSION = 3  # 3: the fixed cells carry both orders' equilibria; of the zipper merge (``experiments.equilibrium``): in the cell key, so a change is re-run
GRIDS = {
    "tiny": {"thetas": [-5.0, 5.0], "configs": [0.0, 1.0], "draws": 3, "runs": 1, "samples": 2, "duration_s": 8.0,
             "confirm": [(15.0, 0.0)]},
    "full": {"thetas": [-5.0, -3.0, -1.0, 1.0, 3.0, 5.0], "configs": list(CONFIG_OFFSETS), "draws": 40,
             "runs": 20, "samples": 10, "duration_s": 8.0, "confirm": list(CONFIRM_CONFIGS)},
}
# "configs"/"draws": the fixed configurations and noise draws per cell (the paper's design);
# "runs"/"samples": the randomised offsets (one per run) and noise draws per run (the earlier
# design, kept beside it); ``--runs`` sets the number of randomised runs.
BASELINE_THETA_1 = 0.0  # agent 1's own theta in claim 5 (the paper's ego plays neutral against the human)


def offset(run: int) -> float:
    """Agent 2's start offset [m] in randomised run ``run`` (the same in every cell)."""
    return round(float(np.random.default_rng([OFFSET_SEED, run]).uniform(*OFFSET_RANGE)), 2)


def _cell(theta_1: float, theta_2: float, run: int, g: dict, belief_2: float | None) -> Cell:
    """Randomised run ``run`` of a cell: one offset, its equilibria solved once, ``samples`` noise draws."""
    return Cell("equilibrium", {"theta_1": theta_1, "theta_2": theta_2, "belief_2": belief_2, "seed": run,
                                "human_offset_m": offset(run), "duration_s": g["duration_s"],
                                "samples": g["samples"], "setting": f"zipper-{MODEL_VERSION}"})


def _fixed_cell(theta_1: float, theta_2: float, c: int, g: dict, belief_2: float | None,
                selection: str = "start") -> Cell:
    """Configuration ``c`` of a cell (the fixed offset ``g["configs"][c]``): its equilibria solved
    once, ``draws`` noise draws seeded ``CONFIG_SEED + c`` (the same draws in every cell);
    ``selection`` as in ``equilibrium.simulate_merge`` (design "fixed-payoff" for "payoff")."""
    params = {"theta_1": theta_1, "theta_2": theta_2, "belief_2": belief_2,
              "seed": CONFIG_SEED + c, "human_offset_m": float(g["configs"][c]),
              "duration_s": g["duration_s"], "samples": g["draws"], "design": "fixed",
              "setting": f"zipper-{MODEL_VERSION}"}
    if selection != "start":
        params |= {"design": f"fixed-{selection}", "selection": selection}
    return Cell("equilibrium", params)


def _confirm_cell(theta_1: float, theta_2: float, c: int, g: dict, selection: str) -> Cell:
    """Confirmation configuration ``c`` (``g["confirm"][c]``: speed, offset) with ``selection``:
    design "confirm-start" or "confirm-payoff", ``draws`` noise draws seeded ``CONFIRM_SEED + c``."""
    speed, off = g["confirm"][c]
    return Cell("equilibrium", {"theta_1": theta_1, "theta_2": theta_2, "belief_2": None,
                                "seed": CONFIRM_SEED + c, "human_offset_m": float(off), "speed": float(speed),
                                "duration_s": g["duration_s"], "samples": g["draws"],
                                "design": f"confirm-{selection}", "selection": selection,
                                "setting": f"zipper-{MODEL_VERSION}"})


def cells(grid: str, runs: int | None, risk_map=None, name: str = "equilibrium-merge") -> list[Cell]:
    """The fixed configurations (the paper's design), then the randomised offsets (the earlier
    one), then the fixed configurations with payoff-dominant selection and the confirmation
    configurations with both selections."""
    g = GRIDS[grid]
    n = g["runs"] if runs is None else runs
    pairs = [(a, b) for a in g["thetas"] for b in g["thetas"]]
    return ([_fixed_cell(a, b, c, g, None) for a, b in pairs for c in range(len(g["configs"]))]
            + [_cell(a, b, r, g, None) for a, b in pairs for r in range(n)]
            + [_fixed_cell(a, b, c, g, None, "payoff") for a, b in pairs for c in range(len(g["configs"]))]
            + [_confirm_cell(a, b, c, g, sel) for sel in ("start", "payoff") for a, b in pairs
               for c in range(len(g["confirm"]))])


def baseline_cells(grid: str, runs: int | None, risk_map=None) -> list[Cell]:
    g = GRIDS[grid]
    n = g["runs"] if runs is None else runs
    return ([_fixed_cell(BASELINE_THETA_1, b, c, g, belief) for b in g["thetas"] for c in range(len(g["configs"]))
             for belief in (0.0, b)]
            + [_cell(BASELINE_THETA_1, b, r, g, belief) for b in g["thetas"] for r in range(n) for belief in (0.0, b)])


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

    from .equilibrium import ZipperMerge, merge_game, order_equilibria, simulate_merge

    t0 = time.perf_counter()
    setup = ZipperMerge(offset_m=float(params["human_offset_m"]), horizon_s=float(params["duration_s"]),
                        speed=float(params.get("speed", ZipperMerge.speed)))
    outs = simulate_merge(float(params["theta_1"]), float(params["theta_2"]), int(params["seed"]), setup,
                          belief_2=params.get("belief_2"), samples=int(params["samples"]),
                          selection=params.get("selection", "start"))
    clean = [{k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in asdict(o).items()}
             for o in outs]
    result = {"samples": clean}
    if params.get("design") == "fixed" and params.get("belief_2") is None:
        # equilibrium selection (an analysis beside the claims): the equilibria reached from a start
        # with either agent first, at the thetas played, and each player's criterion in each
        orders = order_equilibria(merge_game(setup), setup, np.array([outs[0].theta_game_1, outs[0].theta_game_2]))
        result["orders"] = [{"guess_first": o.guess_first, "passes_first": o.passes_first, "converged": o.converged,
                             "criteria": [None if not math.isfinite(c) else c for c in o.criteria]} for o in orders]
    return result | {"wall_s": round(time.perf_counter() - t0, 3)}


def _rows(cells_, results) -> list[dict]:
    """One row per sampled run (an ``equilibrium`` cell holds several, a ``two_egos`` one); ``design``
    "fixed" (a fixed configuration, the draws are noise) or "random" (a randomised offset)."""
    rows = []
    for c, r in zip(cells_, results):
        head = {"design": c.params.get("design", "random"), "theta_1": c.params["theta_1"],
                "theta_2": c.params["theta_2"], "belief_2": c.params["belief_2"],
                "seed": c.params["seed"], "human_offset_m": c.params["human_offset_m"],
                "speed": c.params.get("speed")}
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


def _unit_of(r: dict):
    """The statistical unit a row belongs to, the same in every cell (common random numbers): in
    the fixed designs (and the confirmation ones) one noise draw of one configuration (the draws are independent), in the
    randomised one a run (its offset; its noise draws share it and are averaged)."""
    return r["seed"] if r["design"] == "random" else (r["seed"], r["sample"])


def _units(rows: list[dict], key: str) -> dict:
    """Mean of ``key`` per (theta_1, theta_2, unit) (``_unit_of``); the intervals of the claims
    are over these."""
    acc: dict = {}
    for r in rows:
        acc.setdefault((r["theta_1"], r["theta_2"], _unit_of(r)), []).append(_num(r[key]))
    return {k: float(np.mean(v)) for k, v in acc.items()}


def _paired(units: dict, in_a, in_b) -> dict:
    """The mean over the cells ``in_a`` minus that over ``in_b`` (cell keys (theta_1, theta_2)),
    per unit (the same offsets and noise draws in every cell: common random numbers), with the
    Student-t interval of the mean difference over the units."""
    a: dict = {}
    b: dict = {}
    for (t1, t2, unit), v in units.items():
        if not math.isfinite(v):
            continue
        if in_a((t1, t2)):
            a.setdefault(unit, []).append(v)
        elif in_b((t1, t2)):
            b.setdefault(unit, []).append(v)
    diffs = [float(np.mean(a[k]) - np.mean(b[k])) for k in sorted(set(a) & set(b))]
    m, lo, hi, n = mean_ci(diffs)
    if n < 2:  # one unit gives no interval
        lo = hi = math.nan
    return {"diff": m, "low": lo, "high": hi, "n": n}


GROUPS = {"both averse": lambda k: k[0] > 0 and k[1] > 0, "both seeking": lambda k: k[0] < 0 and k[1] < 0,
          "averse vs seeking": lambda k: k[0] > 0 and k[1] < 0, "seeking vs averse": lambda k: k[0] < 0 and k[1] > 0}


def _claim_stats(rows: list[dict], eq: bool) -> dict:
    """Claims 3 and 4 (and the room share) on ``rows`` of one design, paired by unit, and how much
    of the minimum distance's variance the thetas explain: pooled, and within an offset (the values
    less their offset's mean; the design is balanced: every cell has the same offsets)."""
    d = [_num(r["min_box_distance_m"]) for r in rows]
    thetas = [(r["theta_1"], r["theta_2"]) for r in rows]
    by_seed: dict = {}
    for r, v in zip(rows, d):
        by_seed.setdefault(r["seed"], []).append(v)
    seed_mean = {k: float(np.nanmean(v)) for k, v in by_seed.items()}
    dist_u = _units(rows, "min_box_distance_m")
    out = {"share": eta_squared(d, thetas),
           "within": eta_squared([v - seed_mean[r["seed"]] for r, v in zip(rows, d)], thetas),
           "singly": {name: eta_squared(d, [g(r) for r in rows]) for name, g in (
               ("theta_1", lambda r: r["theta_1"]), ("theta_2", lambda r: r["theta_2"]),
               ("the offset", lambda r: r["seed"]),
               ("thetas and offset together", lambda r: (r["theta_1"], r["theta_2"], r["seed"])))},
           "claim3": _paired(dist_u, GROUPS["both averse"], GROUPS["both seeking"]),
           "welch": welch([v for k, v in dist_u.items() if GROUPS["both averse"](k)],
                          [v for k, v in dist_u.items() if GROUPS["both seeking"](k)]),
           # claim 4: agent 1 averse vs a seeking agent 2, against agent 1 seeking vs an averse
           # agent 2 (the same pairing with the roles swapped)
           "claim4": _paired(_units(rows, "agent1_yields"), GROUPS["averse vs seeking"], GROUPS["seeking vs averse"]),
           "room": _paired(_units(rows, "agent1_share"), GROUPS["averse vs seeking"], GROUPS["seeking vs averse"])
           if eq else None,
           "units": len({_unit_of(r) for r in rows})}
    for k in ("claim3", "claim4"):
        out[k]["verdict"] = R.verdict_from_interval(out[k]["diff"], out[k]["low"], out[k]["high"], +1)
    if out["room"] is not None:
        out["room"]["verdict"] = R.verdict_from_interval(out["room"]["diff"], out["room"]["low"], out["room"]["high"], +1)
    return out


def _ci(x: dict, digits: int = 3) -> str:
    return f"{x['diff']:+.{digits}f} [95 % CI {R.fmt(x['low'], digits)}, {R.fmt(x['high'], digits)}]"


def _claims(st: dict, unit: str, eq: bool, label: str = "") -> list:
    shares = ", ".join(f"{k} {R.fmt(100 * v, 0)} %" for k, v in st["singly"].items())
    w, wu = st["claim3"], st["welch"]
    claims = [
        R.Claim(f"Two risk-averse agents keep a larger minimum distance than two risk-seeking ones (claim 3){label}",
                f"min box distance, both theta > 0 minus both theta < 0: {_ci(w)} m ({w['n']} {unit}); unpaired "
                f"(Welch over the unit means): [{R.fmt(wu['low'], 3)}, {R.fmt(wu['high'], 3)}], p = {R.fmt(wu['p'], 3)}",
                "qualitative", w["verdict"],
                f"variance explained by theta_1 and theta_2 together {R.fmt(100 * st['share'], 0)} % "
                f"(target >= 30 %); singly: {shares}; within an offset the thetas explain "
                f"{R.fmt(100 * st['within'], 0)} % of what is left"),
        R.Claim(f"The risk-averse agent yields more to the risk-seeking one (claim 4){label}",
                f"P(agent 1 yields; averse vs seeking) - P(agent 1 yields; seeking vs averse) = "
                f"{_ci(st['claim4'])} ({st['claim4']['n']} {unit})", "qualitative", st["claim4"]["verdict"], "")]
    if eq:
        room = st["room"]
        claims.append(R.Claim(
            f"The risk-averse agent makes more of the room (not the paper's metric: who adapts, whoever goes first){label}",
            f"agent 1's share of the separation gained, averse vs seeking minus seeking vs averse: {_ci(room)} "
            f"({room['n']} {unit})", "-", room["verdict"], ""))
    return claims


def _grid(rows: list[dict], eq: bool):
    """Per cell (theta_1, theta_2): the heat-map matrices [k, k] and the table rows."""
    axis = sorted({r["theta_1"] for r in rows})
    dist = np.full((len(axis), len(axis)), np.nan)
    yld = np.full_like(dist, np.nan)
    share = np.full_like(dist, np.nan)
    table = []
    for i, a in enumerate(axis):
        for j, b in enumerate(axis):
            sel = [r for r in rows if r["theta_1"] == a and r["theta_2"] == b]
            m, lo, hi, n = mean_ci(list(_units(sel, "min_box_distance_m").values()))
            k = sum(bool(r["agent1_yields"]) for r in sel)
            p, plo, phi = proportion_ci(k, len(sel))
            dist[i, j], yld[i, j] = m, p
            first = [r for r in sel if r.get("sample", 0) == 0]
            if eq:
                share[i, j] = np.nanmean([_num(r["agent1_share"]) for r in sel])
                extra = (R.fmt(float(np.mean([_num(r["expected_min_box_distance_m"]) for r in first])), 2),
                         R.fmt(float(np.mean([bool(r["expected_agent1_yields"]) for r in first])), 2),
                         R.fmt(float(np.mean([_num(r["theta_game_1"]) for r in first])), 3),
                         sum(int(r["shrunk"]) for r in first))
            else:
                extra = (sum(int(r["shrunk_steps"]) for r in sel),)
            table.append((a, b, len(sel), m, f"[{R.fmt(lo, 2)}, {R.fmt(hi, 2)}]", p, f"[{R.fmt(plo, 2)}, {R.fmt(phi, 2)}]",
                          sum(bool(r["contact"]) for r in sel)) + extra)
    return axis, dist, yld, share, table


def _figure(rows: list[dict], eq: bool, path: Path, title: str) -> None:
    axis, dist, yld, share, _ = _grid(rows, eq)
    plt = R.pyplot()
    fig, axes = plt.subplots(1, 3 if eq else 2, figsize=(18 if eq else 12, 4.6))
    roles = ("agent 1, left approach lane", "agent 2, right approach lane") if eq else ("agent 1, merging", "agent 2, lane 0")
    _heat(axes[0], plt, axis, dist, "mean minimum box distance [m]", "m", "{:.2f}", roles)
    _heat(axes[1], plt, axis, yld, "P(agent 1 yields: agent 2 passes the merge point first)", "probability", "{:.2f}",
          roles)
    if eq:
        _heat(axes[2], plt, axis, share, "agent 1's share of the room made", "share", "{:.2f}", roles)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _per_config(rows: list[dict]) -> list[tuple]:
    """Per fixed configuration: the thetas' share of the variance, claim 3's and claim 4's paired
    differences, the averse agent's P(yield) in the mixed cells, and who passes first in the
    nominal (noise-free) equilibrium of (+5, -5) and (-5, +5)."""
    out = []
    for seed in sorted({r["seed"] for r in rows}):
        sel = [r for r in rows if r["seed"] == seed]
        st = _claim_stats(sel, True)
        mixed = [r for r in sel if r["theta_1"] * r["theta_2"] < 0]
        k = sum(bool(r["agent1_yields"]) == (r["theta_1"] > 0) for r in mixed)
        p, lo, hi = proportion_ci(k, len(mixed))
        hi_t, lo_t = max(r["theta_1"] for r in sel), min(r["theta_1"] for r in sel)

        def nominal_first(t1, t2):
            e = [r for r in sel if r["theta_1"] == t1 and r["theta_2"] == t2]
            return ("agent 2" if e[0]["expected_agent1_yields"] else "agent 1") if e else "-"

        off = sel[0]["human_offset_m"]
        ahead = (f"{R.fmt(np.mean([bool(r['agent1_yields']) == (off > 0) for r in sel]), 3)}" if off != 0 else "-")
        out.append((off, len(sel), R.fmt(100 * st["share"], 0), _ci(st["claim3"]),
                    _ci(st["claim4"]), f"{R.fmt(p, 2)} [{R.fmt(lo, 2)}, {R.fmt(hi, 2)}]", ahead,
                    nominal_first(hi_t, lo_t), nominal_first(lo_t, hi_t)))
    return out


def _yield_why(rows: list[dict]) -> str:
    """What decides who passes first, from the fixed configurations: at the tie the share of the
    mixed-sign runs in which the averse agent yields, elsewhere the share of all runs in which the
    agent ahead at the start passes first."""
    tie = [r for r in rows if r["human_offset_m"] == 0.0 and r["theta_1"] * r["theta_2"] < 0]
    off = [r for r in rows if r["human_offset_m"] != 0.0]
    parts = []
    if tie:
        k = sum(bool(r["agent1_yields"]) == (r["theta_1"] > 0) for r in tie)
        p, lo, hi = proportion_ci(k, len(tie))
        parts.append(f"at the tie (offset 0) the averse agent yields in {R.fmt(p, 2)} [{R.fmt(lo, 2)}, {R.fmt(hi, 2)}] "
                     f"of the mixed-sign runs: the more risk-averse agent passes first")
    if off:
        f = np.mean([bool(r["agent1_yields"]) == (r["human_offset_m"] > 0) for r in off])
        parts.append(f"at the other offsets the agent ahead at the start passes first in {R.fmt(100 * f, 1)} % of "
                     f"the runs, whatever the thetas")
    return "; ".join(parts)


SELECTION_TEXT = (
    "The solver picks the equilibrium its start leads to (the risk-neutral path from constant speeds). "
    "Each fixed cell is therefore also solved from a start guess in which agent 1 goes first and one in which "
    "agent 2 does (`experiments.equilibrium.order_equilibria`: the first speeds up by 1 m/s2 for 2 s, the other "
    "brakes), at the thetas played, and each player's risk-sensitive criterion is evaluated in both (nominal path "
    "cost plus the LQ approximation's risk premium, `criteria`). An order is payoff-dominant when both players' "
    "criteria are lower in it (Harsanyi and Selten's payoff dominance). Nominal equilibria, no noise draws; the "
    "unit is a cell. This is not the claims' measurement: it was added after claim 4 had been measured, to see "
    "whether the selection explains it.")


def _selection(cells_, results) -> tuple[list, dict]:
    """Per fixed configuration: in how many cells both orders are (converged, distinct) equilibria,
    in how many one order is payoff-dominant, and in those (mixed-sign cells) whether the averse
    agent yields in it; elsewhere whether the agent ahead at the start goes first in it."""
    acc: dict = {}
    for c, r in zip(cells_, results):
        if c.params.get("design") != "fixed" or "orders" not in r:
            continue
        acc.setdefault(c.params["human_offset_m"], []).append((c.params["theta_1"], c.params["theta_2"], r["orders"]))
    rows, summary = [], {}
    for off in sorted(acc):
        n = both = dom = 0
        mixed_dom = averse_yields = ahead_first = 0
        for t1, t2, orders in acc[off]:
            n += 1
            ok = all(o["converged"] and o["criteria"][0] is not None and o["criteria"][1] is not None for o in orders)
            if not ok or orders[0]["passes_first"] == orders[1]["passes_first"]:
                continue
            both += 1
            a, b = (np.array(o["criteria"]) for o in orders)
            winner = orders[0] if np.all(a < b) else orders[1] if np.all(b < a) else None
            if winner is None:
                continue
            dom += 1
            first = winner["passes_first"]
            if off != 0:
                ahead_first += int(first == (1 if off > 0 else 0))
            if t1 * t2 < 0:
                mixed_dom += 1
                averse = 0 if t1 > 0 else 1
                averse_yields += int(first != averse)
        rows.append((off, n, both, dom, mixed_dom, f"{averse_yields} / {mixed_dom}",
                     f"{ahead_first} / {dom}" if off != 0 else "-"))
        summary[str(off)] = {"cells": n, "both_orders": both, "dominant": dom, "mixed_dominant": mixed_dom,
                             "averse_yields": averse_yields, "ahead_first": ahead_first if off != 0 else None}
    return rows, summary


PAYOFF_TEXT = (
    "`experiments.equilibrium.select_equilibrium`: the game at the thetas played is also solved from a start in "
    "which agent 1, and one in which agent 2, goes first; when both orders are equilibria and in one of them both "
    "players' risk-sensitive criteria are lower, the agents play that one (payoff dominance, Harsanyi and Selten "
    "1988); otherwise the solve's own start decides, as in the claims above. The rule was added after claim 4 had "
    "been measured, so on the fixed configurations it is exploratory. The confirmation configurations (speeds 15 "
    "and 25 m/s instead of 20, offsets -0.5, 0 and +0.5 m) were fixed before it was first run and never used "
    "before; they are run with both selections, the same noise draws in each.")
PAYOFF_DESIGNS = (("fixed-payoff", "payoff_", ", payoff-dominant selection, fixed configurations (exploratory)"),
                  ("confirm-start", "confirm_start_", ", the solve's own start, confirmation configurations"),
                  ("confirm-payoff", "confirm_payoff_", ", payoff-dominant selection, confirmation configurations"))


def _payoff_sections(rows: list[dict], eq: bool, summary: dict) -> list[tuple]:
    """The claims under payoff-dominant selection (``PAYOFF_TEXT``), per design, and per
    configuration how often the selection was decided by payoff dominance; adds to ``summary``."""
    present = [(d, p, lab) for d, p, lab in PAYOFF_DESIGNS if any(r["design"] == d for r in rows)]
    if not present:
        return []
    claims, per = [], []
    unit = "noise draws x configurations, each cell group averaged over its cells, paired by draw"
    for design, prefix, label in present:
        sel = [r for r in rows if r["design"] == design]
        st = _claim_stats(sel, eq)
        claims += _claims(st, unit, eq, label)
        summary.update(_summary(st, prefix))
        for key in sorted({(r["speed"], r["human_offset_m"]) for r in sel},
                          key=lambda k: (DEFAULT_SPEED if k[0] is None else k[0], k[1])):
            cfg = [r for r in sel if (r["speed"], r["human_offset_m"]) == key and r["sample"] == 0]
            mixed = [r for r in cfg if r["theta_1"] * r["theta_2"] < 0]
            yields = [bool(r["expected_agent1_yields"]) == (r["theta_1"] > 0) for r in mixed]
            per.append((design, R.fmt(DEFAULT_SPEED if key[0] is None else key[0], 0), key[1], len(cfg),
                        sum(r.get("selected") == "payoff" for r in cfg),
                        f"{sum(yields)} / {len(mixed)}"))
    text = PAYOFF_TEXT + "\n\n" + R.md_table(("claim", "ours", "paper", "here", "why"),
                                              ((c.claim, c.ours, c.paper, f"**{c.verdict}**", c.why) for c in claims))
    text += "\n\n" + R.md_table(("design", "speed [m/s]", "offset [m]", "cells", "decided by payoff dominance",
                                  "mixed-sign cells: the averse agent yields (nominal)"), per)
    return [("Equilibrium selection by payoff dominance, with a confirmation", text)]


def analyse_merge(cells_, results, out: Path, context: dict, setting: str = "equilibrium") -> dict:
    rows = _rows(cells_, results)
    R.write_csv(out / "runs.csv", rows, list(rows[0]))
    eq = setting == "equilibrium"
    for r in rows:
        r["agent1_yields"] = float(bool(r["agent1_yields"]))
    fixed = [r for r in rows if r["design"] == "fixed"]
    rand = [r for r in rows if r["design"] == "random"]
    header = ("theta_1", "theta_2", "runs", "min box distance [m]", "95 % CI", "P(agent 1 yields)", "95 % CI",
              "runs with contact") + (("nominal min distance [m]", "nominal P(agent 1 yields)",
                                       "theta_game_1", "theta shrinks") if eq else ("theta-shrink steps",))
    claims, sections, summary = [], [], {}
    if fixed:
        st = _claim_stats(fixed, eq)
        unit = "noise draws x configurations, each cell group averaged over its cells, paired by draw"
        fc = _claims(st, unit, eq, ", fixed configurations")
        fc[1] = replace(fc[1], why=_yield_why(fixed))
        claims += fc
        summary.update(_summary(st, ""))
        _figure(fixed, eq, out / "equilibrium_merge.png",
                "zipper merge, both agents at the feedback equilibrium: fixed configurations, noise sampled "
                "(pooled over the offsets)")
        tie = [r for r in fixed if r["human_offset_m"] == 0.0]
        if tie:
            _figure(tie, eq, out / "equilibrium_merge_tie.png",
                    "zipper merge at the tie (offset 0), both agents at the feedback equilibrium, noise sampled")
        per_config = _per_config(fixed)
        sections.append(("Per configuration (fixed offsets, noise draws)", R.md_table(
            ("offset [m]", "runs", "variance explained by the thetas [%]",
             "claim 3: both averse - both seeking [m]", "claim 4: P(agent 1 yields) averse vs seeking - seeking vs averse",
             "P(the averse agent yields), mixed cells", "P(the agent ahead at the start passes first)",
             "nominal first, (+5, -5)", "nominal first, (-5, +5)"),
            per_config)))
        if tie:
            sections.append(("Per cell at the tie (offset 0; figure `equilibrium_merge_tie.png`)",
                             R.md_table(header, _grid(tie, eq)[4])))
        summary["variance_explained_by_config"] = {str(c[0]): c[2] for c in per_config}
        sel_rows, sel_summary = _selection(cells_, results)
        if sel_rows:
            sections.append(("Equilibrium selection: both orders (an analysis beside the claims, found after measuring them)",
                             SELECTION_TEXT + "\n\n" + R.md_table(
                                 ("offset [m]", "cells", "both orders are equilibria", "one order payoff-dominant",
                                  "mixed-sign cells with a dominant order", "of these: the averse agent yields in it",
                                  "cells with a dominant order: the agent ahead at the start first in it"), sel_rows)))
            summary["selection"] = sel_summary
    sections += _payoff_sections(rows, eq, summary)
    if rand:
        st = _claim_stats(rand, eq)
        unit = "runs (offsets), each cell group averaged over its cells and noise draws, paired by run"
        label = ", randomised offsets" if fixed else ""
        rc = _claims(st, unit, eq, label)
        if fixed:  # the earlier design, beside the paper's
            sections.append(("The earlier design: randomised offsets (figure `equilibrium_merge_random.png`)",
                             R.md_table(("claim", "ours", "paper", "here", "why"),
                                        ((c.claim, c.ours, c.paper, f"**{c.verdict}**", c.why) for c in rc))
                             + "\n\n" + R.md_table(header, _grid(rand, eq)[4])))
            summary.update(_summary(st, "random_"))
            _figure(rand, eq, out / "equilibrium_merge_random.png",
                    "zipper merge at the feedback equilibrium, randomised offsets, noise sampled")
        else:
            claims += rc
            summary.update(_summary(st, ""))
            sections.append(("Per cell", R.md_table(header, _grid(rand, eq)[4])))
            _figure(rand, eq, out / f"{setting}_merge.png",
                    "zipper merge, both agents at the feedback equilibrium (noise sampled)" if eq
                    else "SUMO merge, both agents planned by their own planner (two egos)")
    sections.append(("Set-up", EQ_SETUP if eq else TWO_EGO_SETUP))
    if eq:
        b = [_num(r["bound_1"]) for r in rows if r.get("sample", 0) == 0]
        sections.append(("theta* (the scene's bound, agent 1, per offset)",
                         f"median {R.fmt(float(np.median(b)), 3)}, range [{R.fmt(min(b), 3)}, {R.fmt(max(b), 3)}]; "
                         f"+5 plays at {R.fmt(RiskScale().rho, 2)} theta*, -5 at -{R.fmt(seeking_reach(RiskScale()), 2)} theta*. Largest applied |control| over all runs "
                         f"{R.fmt(max(_num(r['max_abs_accel']) for r in rows), 2)} m/s2."))
    title = ("Zipper merge at the feedback equilibrium" if eq else "SUMO merge with two egos")
    R.write_report(out / "report.md", f"{title}: distance and yielding over theta_1 x theta_2", claims, sections, context)
    summary.update({"runs_with_contact": sum(bool(r["contact"]) for r in rows), "total_runs": len(rows)})
    return summary


def _summary(st: dict, prefix: str) -> dict:
    room = st["room"]
    return {f"{prefix}verdict_claim3": st["claim3"]["verdict"], f"{prefix}claim3_diff": st["claim3"]["diff"],
            f"{prefix}claim3_low": st["claim3"]["low"], f"{prefix}claim3_high": st["claim3"]["high"],
            f"{prefix}verdict_claim4": st["claim4"]["verdict"], f"{prefix}claim4_diff": st["claim4"]["diff"],
            f"{prefix}claim4_low": st["claim4"]["low"], f"{prefix}claim4_high": st["claim4"]["high"],
            f"{prefix}room_share_diff": None if room is None else room["diff"],
            f"{prefix}room_share_low": None if room is None else room["low"],
            f"{prefix}room_share_high": None if room is None else room["high"],
            f"{prefix}variance_explained_by_thetas": st["share"],
            f"{prefix}variance_explained_within_offset": st["within"]}


EQ_SETUP = ("A symmetric zipper merge (`experiments/equilibrium.py`, `ZipperMerge`): two approach lanes side by side "
            "(centres y = -1.6 m for agent 1, +1.6 m for agent 2) converge over 40 m into one lane at the merge point, "
            "60 m ahead of the pair's centre; both start at 20 m/s and want 20 m/s. Both agents have the same cost "
            "structure (the planner's `GameWeights`) and the same noise (unmodelled acceleration, 1.0 m/s2 along, "
            "0.2 m/s2 across: the planner's figure for a human). theta on the scene's scale (`planner/risk_scale.py`): "
            "theta_game = kappa(theta) theta*, +5 at 0.7 theta* and -5 at -1.72 theta* (it divides the risk premium "
            "of a noise mode by the factor by which +5 multiplies it), theta* the bound of the risk-neutral "
            "equilibrium's LQ game in which the player does not break down whatever the other plays at +-5. The feedback Nash equilibrium (iterative LEQ from constant speeds, "
            "8 s horizon) is solved once per cell and offset; both agents then follow its feedback strategy "
            "u = U_t - P_t (x - X_t) while the sampled noise acts. 'Nominal': the equilibrium's own noiseless path.\n\n"
            "**The design (the paper's setting, fixed before it was measured):** a fixed scene, the samples of a cell "
            "are draws of the game's noise (Wang et al. 2020, Sec. VI). Five configurations, agent 2 starting "
            f"{list(CONFIG_OFFSETS)} m ahead of agent 1: the tie (0, the geometry favours neither), +-1 m (inside "
            "the noise's open-loop reach: the relative position's s.d. at the merge point, 3 s ahead, is about "
            "1.3 m) and +-3 m (beyond it, still contested); a symmetric set, so pooled over it neither agent is "
            "favoured. Draw k of a configuration has the same noise in every cell (common random numbers), so the "
            "claims are paired by draw. Variance explained: pooled over the configurations, and within each. "
            "Figures: `equilibrium_merge.png` (pooled), `equilibrium_merge_tie.png` (the tie).\n\n"
            "**The earlier design, kept beside it:** agent 2's offset drawn uniform on "
            f"{OFFSET_RANGE} m, one per run (the same in every cell), several noise draws per run; the claims "
            "paired by run. Figure: `equilibrium_merge_random.png`.")


def _baseline_stats(rows: list[dict]) -> dict:
    """Claim 5 on the rows of one design: RMSE of |expected - observed| with theta_2 assumed 0 and
    with the truth, and the paired difference of squared errors. The neutral and the true run of
    one (theta_2, unit) share the offset and the noise: per (theta_2, unit) the mean squared-error
    difference (over the draws of a randomised run; one draw in the fixed design), then the
    Student-t interval over those."""
    neutral = [r["abs_error_m"] for r in rows if r["belief"] == "neutral"]
    true = [r["abs_error_m"] for r in rows if r["belief"] == "true" and r["theta_2"] != 0.0]
    rn, nn = rmse(neutral)
    rt, nt = rmse(true)
    sq: dict = {}
    for r in rows:
        if r["abs_error_m"] is not None and (r["belief"] == "neutral" or r["theta_2"] != 0.0):
            sq.setdefault((r["theta_2"], _unit_of(r)), {}).setdefault(r["belief"], []).append(r["abs_error_m"] ** 2)
    m, lo, hi, npair = mean_ci([float(np.mean(v["neutral"]) - np.mean(v["true"])) for v in sq.values()
                                if "neutral" in v and "true" in v])
    if npair < 2:
        lo = hi = math.nan
    verdict = R.verdict_from_interval(m, lo, hi, +1)
    observed = float(np.nanmean([_num(r["min_box_distance_m"]) for r in rows]))
    # |expected - the mean observed over the noise draws of one offset|
    means: dict = {}
    for r in rows:
        if r["belief"] == "neutral" or r["theta_2"] != 0.0:
            means.setdefault((r["belief"], r["theta_2"], r["seed"]), []).append(_num(r["min_box_distance_m"]))
    exp_of = {(r["belief"], r["theta_2"], r["seed"]): _num(r["expected_min_box_distance_m"]) for r in rows}
    run_err = {k: abs(exp_of[k] - float(np.mean(v))) for k, v in means.items()}
    rn_m, _ = rmse([e for k, e in run_err.items() if k[0] == "neutral"])
    rt_m, _ = rmse([e for k, e in run_err.items() if k[0] == "true"])
    by = []
    for b in sorted({r["theta_2"] for r in rows}):
        sel_n = [r["abs_error_m"] for r in rows if r["theta_2"] == b and r["belief"] == "neutral"]
        sel_t = [r["abs_error_m"] for r in rows if r["theta_2"] == b and r["belief"] == "true"]
        by.append((b, rmse(sel_n)[0] if sel_n else math.nan, rmse(sel_t)[0]))
    return {"rn": rn, "nn": nn, "rt": rt, "nt": nt, "diff": m, "low": lo, "high": hi, "npair": npair,
            "verdict": verdict, "observed": observed, "rn_m": rn_m, "rt_m": rt_m, "by": by}


def _baseline_claim(st: dict, pairs: str, label: str) -> R.Claim:
    return R.Claim(f"Assuming a neutral theta for the human errs more in the minimum distance than its true theta "
                   f"(claim 5){label}",
                   f"RMSE neutral {R.fmt(st['rn'], 3)} m ({st['nn']} runs) vs true {R.fmt(st['rt'], 3)} m "
                   f"({st['nt']} runs), {R.fmt(100 * st['rn'] / st['observed'], 0)} % and "
                   f"{R.fmt(100 * st['rt'] / st['observed'], 0)} % of the mean observed minimum distance "
                   f"{R.fmt(st['observed'], 3)} m; mean squared error difference {st['diff']:+.4f} m^2 "
                   f"[95 % CI {R.fmt(st['low'], 4)}, {R.fmt(st['high'], 4)}] ({pairs}, {st['npair']} pairs); "
                   f"against the mean over the noise draws of each offset: RMSE neutral {R.fmt(st['rn_m'], 3)} m "
                   f"vs true {R.fmt(st['rt_m'], 3)} m", "0.0425 m RMSE (about 10 %)", st["verdict"], "")


def analyse_baseline(cells_, results, out: Path, context: dict) -> dict:
    rows = _rows(cells_, results)
    for r in rows:
        e, o = _num(r["expected_min_box_distance_m"]), _num(r["min_box_distance_m"])
        r["abs_error_m"] = abs(e - o) if math.isfinite(e) and math.isfinite(o) else None
        r["belief"] = "neutral" if r["belief_2"] == 0.0 and r["theta_2"] != 0.0 else "true"
    R.write_csv(out / "runs.csv", rows, list(rows[0]))
    fixed = [r for r in rows if r["design"] == "fixed"]
    rand = [r for r in rows if r["design"] == "random"]
    main = _baseline_stats(fixed or rand)
    claims = [_baseline_claim(main, "paired by theta_2, configuration and noise draw" if fixed else
                              "paired by theta_2 and offset", ", fixed configurations" if fixed else "")]
    extra = None
    if fixed and rand:
        extra = _baseline_stats(rand)
        claims.append(_baseline_claim(extra, "paired by theta_2 and offset", ", randomised offsets (the earlier design)"))
    by = main["by"]
    plt = R.pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    xs = np.arange(len(by))
    ax.bar(xs - 0.2, [b[1] for b in by], 0.4, label="agent 1 assumes theta_2 = 0")
    ax.bar(xs + 0.2, [b[2] for b in by], 0.4, label="agent 1 knows theta_2")
    ax.set_xticks(xs, [f"{b[0]:g}" for b in by])
    ax.set_xlabel("theta_2 (the human's true theta)")
    ax.set_ylabel("RMSE of the minimum distance [m]")
    ax.set_title("fixed configurations, noise sampled" if fixed else "randomised offsets", fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "equilibrium_baseline.png", dpi=110)
    plt.close(fig)
    head = ("theta_2", "RMSE neutral [m]", "RMSE true [m]")
    sections = [("RMSE by the human's true theta" + (", fixed configurations" if fixed else ""), R.md_table(head, by))]
    if extra is not None:
        sections.append(("RMSE by the human's true theta, randomised offsets", R.md_table(head, extra["by"])))
    sections.append(("Set-up", "The zipper merge of `equilibrium-merge` (below), both designs. Agent 1 (the ego) "
                               "plays theta 0 and the equilibrium of the game in which agent 2's theta is 0 (Wang et "
                               "al.'s neutral baseline) or agent 2's true theta; agent 2 plays the equilibrium of the "
                               "true game. Expected: the minimum box distance along agent 1's own equilibrium; "
                               "observed: that of each sampled run (the neutral and the true run share the noise "
                               "draws). Figure: `equilibrium_baseline.png` (the fixed configurations).\n\n" + EQ_SETUP))
    R.write_report(out / "report.md", "Neutral vs true theta for the human, at the feedback equilibrium", claims,
                   sections, context)
    summary = {"verdict": main["verdict"], "rmse_neutral_m": main["rn"], "rmse_true_m": main["rt"],
               "rmse_neutral_run_mean_m": main["rn_m"], "rmse_true_run_mean_m": main["rt_m"],
               "mean_observed_min_distance_m": main["observed"], "total_runs": len(rows)}
    if extra is not None:
        summary.update({"random_verdict": extra["verdict"], "random_rmse_neutral_m": extra["rn"],
                        "random_rmse_true_m": extra["rt"]})
    return summary
