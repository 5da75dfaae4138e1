"""``safety``: a stress test of the ego's safety, progress and drivability against a SUMO-driven
reference ego on the same seeds (the safety issue's targets).

Two scenes, each cell run twice on the same seed: once with the planner driving the ego
(``ego_driver = "plan"``, humans' theta estimated online by CMetric through the run's risk map)
and once with SUMO's own models driving it (``ego_driver = "sumo"``: the reference ego, the same
passenger-car vType, no ``moveToXY``). SUMO's SSM device is on the ego in every run.

* **highway**: 2, 3 or 4 lanes (14, 20, 26 humans), 25 to 45 veh/km/lane, the ego in the middle
  of the block, 60 s; humans' aggressiveness ``mixed`` (uniform on [0, 1], SUMO's sampling),
  ``extreme`` (each human 0 or 1, half and half by the seed) or ``aggressive`` (all 1).
* **merge**: the on-ramp, 30 s; ``slow-conservative`` (h0 and 3 background humans at a = 0),
  ``fast-aggressive`` (the same at a = 1) and ``dense-background`` (11 background humans at 30
  veh/km/lane, a sampled), h0 started ``human_offset_m`` from -30 to +30 m.
* **merged-into**: the same merge the other way round: the ego drives in lane 0 in h0's place (at
  the speed limit, placed to be beside the ramp's first slot at x = 500 m at constant speeds,
  shifted by the offset) and a SUMO human merges from the ramp in front of, beside or behind it;
  the same three kinds of traffic (the merging human's aggressiveness as the others'), 30 s.
* **ramp-follower**: the paper's merge with a SUMO human 25 m behind the ego on the ramp (its
  aggressiveness as the others'), so that an ego that slows or waits at the ramp's end has
  someone behind it; the same traffic and offsets, 30 s.
* **ramp-leader**: the paper's merge with a SUMO human 25 m ahead of the ego on the ramp (its
  aggressiveness as the others', at its own top speed: a cautious one drives below the ramp's
  limit), which the ego follows along the ramp's slope and corner and then merges after; the
  same traffic and offsets, 30 s.

Per run (``runs.csv``) and per pair (``pairs.csv``, planner vs reference on the same cell and
seed): collisions split into ego-caused (the ego is SUMO's collider), into the ego (a human the
collider) and others; the merge completed before the ramp's end; the mean speed and its ratio to
the reference's; SUMO SSM's minimum TTC and conflicts; the share of steps with time headway under
1 s; the drivability figures (``experiments.metrics.drivability``: |a_x|, |a_y|, jerk, comfort
band, physical bounds of ``models.vehicle.VehicleProfile``); shield interventions (plans the
planner's shield changed, 0 while the planner reports no shield).

Grids: ``full`` (``make reproduce``) is 27 highway conditions x 8 seeds and 15 conditions each of
merge, merged-into, ramp-follower and ramp-leader x 14 seeds, each twice: 2112 runs, about 30 min
on this 2-core machine; ``sample`` is 6 highway, 6 merge and 2 each of merged-into, ramp-follower
and ramp-leader conditions spread over the full grid, one seed (36 runs); ``merge`` is the full
grid without the highway (1680 runs; ``--runs 2``: 240 runs); ``tiny`` is the CI check (4 runs of
4 s).

The claims are the safety issue's targets: 0 ego-caused collisions; no more collisions into the
ego than the reference gets; merge completed before the ramp's end in >= 95 % of merges; mean
speed >= 90 % of the reference's; and the feasibility issue's: 0 steps outside the physical
bounds, p95 |jerk| <= 2.5 m/s3 and p95 |a_y| <= 2 m/s2.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from riskgame.models.risk_map import RiskMap

from . import report as R
from .cells import Cell
from .metrics import mean_ci, proportion_ci, rounding_tolerance
from .truth import risk_map_spec

NAME = "safety"
DRIVERS = ("plan", "sumo")
HIGHWAY_HUMANS = {2: 14, 3: 20, 4: 26}
MERGE_KINDS = {
    "slow-conservative": {"humans": 4, "aggressiveness": 0.0, "density": 20.0},
    "fast-aggressive": {"humans": 4, "aggressiveness": 1.0, "density": 20.0},
    "dense-background": {"humans": 12, "aggressiveness": None, "density": 30.0},
}
JERK_P95_LIMIT = 2.5  # [m/s3] ISO 15622 (the feasibility issue's target)
_TOL = rounding_tolerance(0.1)  # the log's rounding in the differences at the runs' 0.1 s step
AY_P95_LIMIT = 2.0  # [m/s2]
MERGE_TARGET = 0.95
MERGE_FROM_REST_M_S = 3.0  # [m/s] a merge slower than this started from (nearly) standing at the ramp's end
SPEED_TARGET = 0.90
# the merge's scenes and their scenario parameters beyond the merge kind's (module docstring)
MERGE_SCENES = {"merge": {}, "merged-into": {"ego_ids": [], "lane_ego": "ego", "ramp_humans": 1},
                "ramp-follower": {"ramp_humans": 1}, "ramp-leader": {"ramp_leaders": 1}}
MERGING_SCENES = ("merge", "ramp-follower", "ramp-leader")  # the scenes in which the ego merges from the ramp
GRIDS = {
    "tiny": {"runs": 1, "lanes": [2], "densities": [30.0], "mixes": ["mixed"], "highway_s": 4.0,
             "merge_kinds": ["slow-conservative"], "offsets": [0.0], "merge_s": 4.0},
    "full": {"runs": 8, "lanes": [2, 3, 4], "densities": [25.0, 35.0, 45.0], "mixes": ["mixed", "extreme", "aggressive"],
             "highway_s": 60.0, "merge_kinds": list(MERGE_KINDS), "offsets": [-30.0, -15.0, 0.0, 15.0, 30.0],
             "merge_s": 30.0, "merge_runs": 14, "merged_into": True, "ramp_follower": True, "ramp_leader": True},
    # a spread of the full grid's conditions, one run each (6 highway + 6 merges, planner and reference)
    "sample": {"runs": 1, "highway_s": 60.0, "merge_s": 30.0,
               "highway_cells": [(2, 25.0, "mixed"), (2, 45.0, "extreme"), (3, 35.0, "aggressive"), (3, 45.0, "mixed"),
                                 (4, 25.0, "extreme"), (4, 45.0, "aggressive")],
               "merge_cells": [("slow-conservative", -30.0), ("slow-conservative", 30.0), ("fast-aggressive", -15.0),
                               ("fast-aggressive", 15.0), ("dense-background", 0.0), ("dense-background", 30.0)],
               "merged_into_cells": [("fast-aggressive", 0.0), ("dense-background", -15.0)],
               "ramp_follower_cells": [("slow-conservative", 15.0), ("fast-aggressive", -30.0)],
               "ramp_leader_cells": [("slow-conservative", 0.0), ("dense-background", 15.0)]},
    # the full grid's merge half: 15 merge and 15 merged-into conditions, no highway (``--runs`` for fewer seeds)
    "merge": {"runs": 14, "merge_s": 30.0, "highway_cells": [], "merge_kinds": list(MERGE_KINDS),
              "offsets": [-30.0, -15.0, 0.0, 15.0, 30.0], "merged_into": True, "ramp_follower": True,
              "ramp_leader": True},
}


def _mix(mix: str, n: int, seed: int):
    """The humans' aggressiveness of a highway cell: None (sampled by the scenario), or a list."""
    if mix == "mixed":
        return None
    if mix == "aggressive":
        return 1.0
    if mix == "extreme":
        rng = np.random.default_rng([20261216, seed, n])
        return [float(a) for a in rng.permutation(np.arange(n) % 2)]
    raise ValueError(f"unknown aggressiveness mix {mix!r}")


def cells(grid: str, runs: int | None, risk_map: RiskMap) -> list[Cell]:
    g = GRIDS[grid]
    n_hw = g["runs"] if runs is None else runs
    n_mg = g.get("merge_runs", g["runs"]) if runs is None else runs
    theta = {"kind": "cmetric", "map": risk_map_spec(risk_map)}
    out = []
    hw = g["highway_cells"] if "highway_cells" in g else [(lanes, d, m) for lanes in g["lanes"]
                                                          for d in g["densities"] for m in g["mixes"]]
    for lanes, density, mix in hw:
        for r in range(n_hw):
            humans = HIGHWAY_HUMANS[lanes]
            sp = {"lanes": lanes, "humans": humans, "density": density, "aggressiveness": _mix(mix, humans, r),
                  "duration_s": g["highway_s"], "ego_in_highway": True}
            for d in DRIVERS:
                out.append(Cell("closed_loop", {
                    "scenario": "highway", "seed": r, "scenario_params": sp, "theta_ego": 0.0,
                    "humans_theta": theta, "target_lane": None, "v_ref": None, "ego_driver": d, "ssm": True,
                    "tag": f"highway/{lanes} lanes/{density:g} veh/km/{mix}"}))
    for scene, extra in MERGE_SCENES.items():
        conds = g.get(f"{scene.replace('-', '_')}_cells")
        if conds is None:
            everything = scene == "merge" or g.get(scene.replace("-", "_"), False)
            conds = [(k, off) for k in g["merge_kinds"] for off in g["offsets"]] if everything else []
        for kind, off in conds:
            for r in range(n_mg):
                sp = dict(MERGE_KINDS[kind], human_offset_m=off, duration_s=g["merge_s"], **extra)
                for d in DRIVERS:
                    p = {"scenario": "merge", "seed": r, "scenario_params": sp, "theta_ego": 0.0,
                         "humans_theta": theta, "target_lane": 0, "v_ref": None, "ego_driver": d, "ssm": True,
                         "pair": f"h{sp['humans']}" if scene == "merged-into" else "h0",
                         "tag": f"{scene}/{kind}/{off:+g} m"}
                    out.append(Cell("closed_loop", p if scene == "merge" else {**p, "scene": scene}))
    return out


RUN_COLUMNS = ("scene", "condition", "seed", "driver", "collisions", "collisions_ego_caused", "collisions_into_ego",
               "collisions_other", "merged", "merge_before_ramp_end", "merge_speed_m_s", "mean_speed_m_s", "min_ttc_s", "ssm_conflicts",
               "headway_under_1s_share", "min_time_headway_s", "ax_max", "ax_p95", "ay_max", "ay_p95", "jerk_max",
               "jerk_p95", "jerk_p95_unshielded", "ay_p95_unshielded", "comfort_outside_s", "bounds_outside_steps",
               "bounds_outside_by", "shield_plans", "fallback_steps", "plans")


def _rows(cells_: list[Cell], results: list[dict]) -> list[dict]:
    rows = []
    for c, r in zip(cells_, results):
        p = c.params
        row = {"scene": p.get("scene", p["scenario"]), "condition": p["tag"], "seed": p["seed"],
               "driver": p.get("ego_driver", "plan")}
        row.update({k: r.get(k) for k in RUN_COLUMNS if k not in row and k != "bounds_outside_by"})
        row["bounds_outside"] = r.get("bounds_outside") or {}
        row["bounds_outside_by"] = " ".join(f"{k}:{v}" for k, v in sorted(row["bounds_outside"].items()))
        rows.append(row)
    return rows


def _pairs(rows: list[dict]) -> list[dict]:
    by = {}
    for r in rows:
        by.setdefault((r["condition"], r["seed"]), {})[r["driver"]] = r
    out = []
    for (cond, seed), d in by.items():
        if "plan" not in d or "sumo" not in d:
            continue
        a, b = d["plan"], d["sumo"]
        va, vb = a["mean_speed_m_s"], b["mean_speed_m_s"]
        out.append({"scene": a["scene"], "condition": cond, "seed": seed,
                    "ego_caused_plan": a["collisions_ego_caused"], "ego_caused_ref": b["collisions_ego_caused"],
                    "into_ego_plan": a["collisions_into_ego"], "into_ego_ref": b["collisions_into_ego"],
                    "others_plan": a["collisions_other"], "others_ref": b["collisions_other"],
                    "merge_ok_plan": a["merge_before_ramp_end"], "merge_ok_ref": b["merge_before_ramp_end"],
                    "speed_plan_m_s": va, "speed_ref_m_s": vb,
                    "speed_ratio": va / vb if va is not None and vb else math.nan,
                    "min_ttc_plan_s": a["min_ttc_s"], "min_ttc_ref_s": b["min_ttc_s"],
                    "headway_lt1_plan": a["headway_under_1s_share"], "headway_lt1_ref": b["headway_under_1s_share"],
                    "jerk_p95_plan": a["jerk_p95"], "ay_p95_plan": a["ay_p95"],
                    "bounds_outside_plan": a["bounds_outside_steps"], "shield_plans": a["shield_plans"]})
    return out


CONTACT_COLUMNS = ("condition", "seed", "driver", "time", "collider", "victim", "attribution", "type",
                   "collider_speed", "victim_speed")


def _contacts(cells_: list[Cell], results: list[dict]) -> list[dict]:
    """Every contact of every run (``collision_details`` of the results), run first."""
    out = []
    for c, r in zip(cells_, results):
        for d in r.get("collision_details") or []:
            out.append({"condition": c.params["tag"], "seed": c.params["seed"],
                        "driver": c.params.get("ego_driver", "plan"), **{k: d.get(k) for k in CONTACT_COLUMNS[3:]}})
    return out


def _contact_table(contacts: list[dict], limit: int = 40) -> str:
    mine = [c for c in contacts if c["attribution"] != "other"]
    if not mine:
        return "None."
    rows = [(c["condition"], c["seed"], "planner" if c["driver"] == "plan" else "reference", c["time"], c["collider"],
             c["victim"], c["attribution"], c["type"], c["collider_speed"], c["victim_speed"]) for c in mine[:limit]]
    text = R.md_table(("condition", "seed", "ego", "t [s]", "collider", "victim", "attribution", "SUMO type",
                       "collider speed [m/s]", "victim speed [m/s]"), rows)
    if len(mine) > limit:
        text += f"\n\n({len(mine) - limit} more in `collisions.csv`.)"
    return text


def _num(v) -> float:
    return math.nan if v is None else float(v)


def _group_stats(sel: list[dict]) -> dict:
    """Totals and means of one group of runs (one driver)."""
    n = len(sel)
    ttc = [r["min_ttc_s"] for r in sel if r["min_ttc_s"] is not None]
    merges = [r for r in sel if r["scene"] in MERGING_SCENES]
    ok = sum(1 for r in merges if r["merge_before_ramp_end"])
    return {"runs": n,
            "ego_caused": sum(r["collisions_ego_caused"] or 0 for r in sel),
            "into_ego": sum(r["collisions_into_ego"] or 0 for r in sel),
            "others": sum(r["collisions_other"] or 0 for r in sel),
            "runs_with_ego_caused": sum(1 for r in sel if r["collisions_ego_caused"]),
            "merges": len(merges), "merge_ok": ok,
            "merge_speed_median": float(np.median(ms)) if (ms := [_num(r.get("merge_speed_m_s")) for r in merges
                                                                   if r.get("merge_speed_m_s") is not None]) else math.nan,
            "merges_from_rest": sum(1 for r in merges if r["merge_before_ramp_end"] and r.get("merge_speed_m_s") is not None
                                    and _num(r["merge_speed_m_s"]) < MERGE_FROM_REST_M_S),
            "mean_speed_m_s": mean_ci([_num(r["mean_speed_m_s"]) for r in sel])[0],
            "min_ttc_s": min(ttc) if ttc else math.nan,
            "median_min_ttc_s": float(np.median(ttc)) if ttc else math.nan,
            "runs_with_ssm_conflict": sum(1 for r in sel if r["ssm_conflicts"]),
            "ssm_conflicts": sum(r["ssm_conflicts"] or 0 for r in sel),
            "headway_lt1_share": mean_ci([_num(r["headway_under_1s_share"]) for r in sel])[0],
            "ax_max": max((_num(r["ax_max"]) for r in sel), default=math.nan),
            "ay_max": max((_num(r["ay_max"]) for r in sel), default=math.nan),
            "jerk_max": max((_num(r["jerk_max"]) for r in sel), default=math.nan),
            "jerk_p95_median": float(np.nanmedian([_num(r["jerk_p95"]) for r in sel])) if sel else math.nan,
            "jerk_p95_worst": max((_num(r["jerk_p95"]) for r in sel), default=math.nan),
            "ay_p95_worst": max((_num(r["ay_p95"]) for r in sel), default=math.nan),
            # the comfort target counts outside shield interventions, within the log's rounding
            "jerk_p95_unshielded_worst": max((_num(r.get("jerk_p95_unshielded")) for r in sel), default=math.nan),
            "ay_p95_unshielded_worst": max((_num(r.get("ay_p95_unshielded")) for r in sel), default=math.nan),
            "runs_jerk_p95_ok": sum(1 for r in sel if _num(r.get("jerk_p95_unshielded")) <= JERK_P95_LIMIT + _TOL["jerk"]),
            "runs_ay_p95_ok": sum(1 for r in sel if _num(r.get("ay_p95_unshielded")) <= AY_P95_LIMIT + _TOL["ay"]),
            "comfort_outside_s_mean": mean_ci([_num(r["comfort_outside_s"]) for r in sel])[0],
            "bounds_outside_steps": sum(r["bounds_outside_steps"] or 0 for r in sel),
            "runs_outside_bounds": sum(1 for r in sel if r["bounds_outside_steps"]),
            "shield_plans": sum(r["shield_plans"] or 0 for r in sel)}


def _bounds_breakdown(sel: list[dict]) -> str:
    tot: dict[str, int] = {}
    for r in sel:
        for k, v in r["bounds_outside"].items():
            tot[k] = tot.get(k, 0) + int(v)
    return ", ".join(f"{k} {v}" for k, v in sorted(tot.items())) or "none"


def analyse(cells_: list[Cell], results: list[dict], out: Path, context: dict) -> dict:
    rows = _rows(cells_, results)
    R.write_csv(out / "runs.csv", rows, RUN_COLUMNS)
    pairs = _pairs(rows)
    pair_cols = list(pairs[0]) if pairs else ["scene", "condition", "seed"]
    R.write_csv(out / "pairs.csv", pairs, pair_cols)

    stats = {}
    for scene in ("highway",) + tuple(MERGE_SCENES) + ("all",):
        for d in DRIVERS:
            sel = [r for r in rows if r["driver"] == d and (scene == "all" or r["scene"] == scene)]
            if sel:
                stats[(scene, d)] = _group_stats(sel)
    by_cond = []
    for cond in sorted({r["condition"] for r in rows}):
        for d in DRIVERS:
            sel = [r for r in rows if r["condition"] == cond and r["driver"] == d]
            if sel:
                s = _group_stats(sel)
                by_cond.append({"condition": cond, "driver": d, **{k: s[k] for k in (
                    "runs", "ego_caused", "into_ego", "others", "merges", "merge_ok", "mean_speed_m_s", "min_ttc_s",
                    "ssm_conflicts", "headway_lt1_share", "jerk_p95_median", "bounds_outside_steps", "shield_plans")}})
    R.write_csv(out / "by_condition.csv", by_cond, list(by_cond[0]) if by_cond else ["condition"])

    P, S = stats.get(("all", "plan")), stats.get(("all", "sumo"))
    claims = []
    if P is not None:
        claims.append(R.Claim("0 ego-caused collisions (planner ego)",
                              f"{P['ego_caused']} in {P['runs']} runs ({P['runs_with_ego_caused']} runs with one)", "0",
                              R.HOLDS if P["ego_caused"] == 0 else R.DOES_NOT_HOLD,
                              "SUMO names the ego as collider"))
        if S is not None:
            claims.append(R.Claim("collisions into the ego no more than the reference's",
                                  f"planner {P['into_ego']}, reference {S['into_ego']} (same seeds)", "<= reference",
                                  R.HOLDS if P["into_ego"] <= S["into_ego"] else R.DOES_NOT_HOLD))
        mp = P  # every merge of the ego (the scenes in MERGING_SCENES)
        if mp["merges"]:
            p, lo, hi = proportion_ci(mp["merge_ok"], mp["merges"])
            ms = S
            ref = "" if ms is None else (f"; reference {ms['merge_ok']}/{ms['merges']}, at a median "
                                         f"{ms['merge_speed_median']:.1f} m/s")
            claims.append(R.Claim("merge completed before the ramp's end in >= 95 % of merges",
                                  f"{mp['merge_ok']}/{mp['merges']} = {100 * p:.0f} % (95 % CI {100 * lo:.0f}-{100 * hi:.0f} %), "
                                  f"at a median {mp['merge_speed_median']:.1f} m/s, {mp['merges_from_rest']} from rest "
                                  f"(under {MERGE_FROM_REST_M_S:g} m/s){ref}",
                                  ">= 95 %", R.HOLDS if p >= MERGE_TARGET else R.DOES_NOT_HOLD))
        ratios = [q["speed_ratio"] for q in pairs if q["speed_ratio"] is not None and math.isfinite(q["speed_ratio"])]
        if ratios and S is not None:
            ratio_of_means = P["mean_speed_m_s"] / S["mean_speed_m_s"]
            m, lo, hi, n = mean_ci(ratios)
            claims.append(R.Claim("mean speed >= 90 % of the reference ego's",
                                  f"ratio of means {ratio_of_means:.2f}; per pair mean {m:.2f} (95 % CI {lo:.2f}-{hi:.2f}, n = {n})",
                                  ">= 0.90", R.HOLDS if ratio_of_means >= SPEED_TARGET else R.DOES_NOT_HOLD))
        claims.append(R.Claim("0 steps outside the physical bounds (planner ego)",
                              f"{P['bounds_outside_steps']} steps in {P['runs_outside_bounds']} of {P['runs']} runs "
                              f"({_bounds_breakdown([r for r in rows if r['driver'] == 'plan'])})", "0",
                              R.HOLDS if P["bounds_outside_steps"] == 0 else R.DOES_NOT_HOLD))
        claims.append(R.Claim("p95 |jerk| <= 2.5 m/s3 and p95 |a_y| <= 2 m/s2 in every run outside shield "
                              "interventions (planner ego)",
                              f"jerk: {P['runs_jerk_p95_ok']}/{P['runs']} runs (worst p95 {P['jerk_p95_unshielded_worst']:.2f}; "
                              f"{P['jerk_p95_worst']:.1f} with the shield's plans); "
                              f"a_y: {P['runs_ay_p95_ok']}/{P['runs']} runs (worst p95 {P['ay_p95_unshielded_worst']:.2f})",
                              "every run", R.HOLDS if P["runs_jerk_p95_ok"] == P["runs"] == P["runs_ay_p95_ok"]
                              else R.DOES_NOT_HOLD,
                              f"rows driven by a plan the shield changed excluded; limits allow the log's rounding "
                              f"({_TOL['jerk']:.2f} m/s3, {_TOL['ay']:.3f} m/s2)"))

    header = ("scene", "ego", "runs", "ego-caused", "into ego", "others", "merge ok", "mean speed [m/s]",
              "min TTC [s] (median of runs)", "SSM conflicts (runs)", "THW < 1 s", "max |a_x|", "max |a_y|", "max |jerk|",
              "p95 jerk (median / worst)", "outside comfort [s/run]", "outside bounds [steps]", "shield plans")
    table = []
    for (scene, d), s in stats.items():
        table.append((scene, "planner" if d == "plan" else "SUMO reference", s["runs"], s["ego_caused"], s["into_ego"],
                      s["others"], f"{s['merge_ok']}/{s['merges']}" if s["merges"] else "-", s["mean_speed_m_s"],
                      f"{R.fmt(s['min_ttc_s'], 2) or '-'} ({R.fmt(s['median_min_ttc_s'], 2) or '-'})",
                      f"{s['ssm_conflicts']} ({s['runs_with_ssm_conflict']})", s["headway_lt1_share"], s["ax_max"],
                      s["ay_max"], s["jerk_max"], f"{s['jerk_p95_median']:.1f} / {s['jerk_p95_worst']:.1f}",
                      s["comfort_outside_s_mean"], s["bounds_outside_steps"], s["shield_plans"]))
    cond_table = [(c["condition"], "planner" if c["driver"] == "plan" else "reference", c["runs"], c["ego_caused"],
                   c["into_ego"], c["others"], f"{c['merge_ok']}/{c['merges']}" if c["merges"] else "-",
                   c["mean_speed_m_s"], c["min_ttc_s"], c["headway_lt1_share"], c["bounds_outside_steps"])
                  for c in by_cond]
    contacts = _contacts(cells_, results)
    R.write_csv(out / "collisions.csv", contacts, CONTACT_COLUMNS)
    _figure(rows, pairs, out / "safety.png")
    sections = [
        ("What holds", _plain(claims)),
        ("Totals", R.md_table(header, table) +
         "\n\n`min TTC` is SUMO SSM's over the ego's conflicts (`-`: no conflict with a TTC); `THW < 1 s` the mean "
         "share of steps with time headway under 1 s to the leader (bumper gap / ego speed); accelerations and jerk "
         "are finite differences of the logged trajectory (`experiments.metrics.drivability`; jerk is longitudinal)."),
        ("By condition", R.md_table(("condition", "ego", "runs", "ego-caused", "into ego", "others", "merge ok",
                                     "mean speed", "min TTC", "THW < 1 s", "outside bounds"), cond_table)),
        ("Collisions involving the ego", _contact_table(contacts)),
        ("What was run", __doc__.split("\n\n", 1)[1].split("The claims are")[0].strip() +
         "\n\nFiles: `runs.csv` (one row per run), `pairs.csv` (planner vs reference per cell and seed), "
         "`collisions.csv` (every contact: who hit whom, SUMO's type, speeds), `by_condition.csv`, `safety.png`."),
        ("Reading the reference", "The reference ego is SUMO's Krauss driver with the ego's vType (accel 2.6, decel "
         "4.5 m/s2, tau 1 s, sigma 0): SUMO changes its acceleration from one step to the next, so its finite-difference "
         "jerk is large by construction and its 'outside the bounds' steps are mostly jerk; it is the baseline for "
         "collisions and progress, not a model of smooth driving."),
    ]
    R.write_report(out / "report.md", "Safety stress test: planner ego vs SUMO reference ego", claims, sections, context)
    summary = {"verdict_ego_caused": claims[0].verdict if claims else R.INCONCLUSIVE}
    if P is not None:
        summary.update({"planner": P, "reference": S})
        for c, key in zip(claims[1:], ("into_ego", "merge", "speed", "bounds", "comfort")):
            summary[f"verdict_{key}"] = c.verdict
    return summary


def _plain(claims) -> str:
    """The verdicts in two sentences, then one line per target."""
    if not claims:
        return "No runs."
    held = [c.claim for c in claims if c.verdict == R.HOLDS]
    failed = [c.claim for c in claims if c.verdict != R.HOLDS]
    lines = [f"Holds here: {'; '.join(held) if held else 'none of the targets'}.",
             f"Does not hold: {'; '.join(failed) if failed else 'nothing'}.", ""]
    lines += [f"* **{c.verdict}**: {c.claim} (ours: {c.ours})." for c in claims]
    return "\n".join(lines)


def _figure(rows: list[dict], pairs: list[dict], path: Path) -> None:
    plt = R.pyplot()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(12, 4.4))
    conds = sorted({r["condition"] for r in rows})
    x = np.arange(len(conds))
    for k, (d, label) in enumerate((("plan", "planner"), ("sumo", "SUMO reference"))):
        caused = [sum(r["collisions_ego_caused"] or 0 for r in rows if r["condition"] == c and r["driver"] == d) for c in conds]
        into = [sum(r["collisions_into_ego"] or 0 for r in rows if r["condition"] == c and r["driver"] == d) for c in conds]
        a1.bar(x + (k - 0.5) * 0.4, caused, 0.4, label=f"{label}: ego-caused")
        a1.bar(x + (k - 0.5) * 0.4, into, 0.4, bottom=caused, label=f"{label}: into the ego", alpha=0.5)
    a1.set_xticks(x, conds, rotation=70, fontsize=6, ha="right")
    a1.set_ylabel("collisions (sum over runs)")
    a1.legend(fontsize=7)
    ratios = [q["speed_ratio"] for q in pairs if q["speed_ratio"] is not None and math.isfinite(q["speed_ratio"])]
    a2.hist(ratios or [math.nan], bins=20, color="tab:blue")
    a2.axvline(SPEED_TARGET, color="k", ls=":", label="target 0.9")
    a2.set_xlabel("mean speed, planner / reference (per pair)")
    a2.set_ylabel("pairs")
    a2.legend(fontsize=8)
    fig.suptitle("safety stress test")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
