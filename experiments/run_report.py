"""What happened in a co-simulation run: a summary from its log and plans, and a figure.

``safety_figures(log_dir, ego)`` is the safety and drivability part every run summary and
experiment result carries:

* collisions split by who hit whom (``collisions.csv``, else the ``collision`` events):
  ``collisions_ego_caused`` (this ego is the collider), ``collisions_into_ego`` (another vehicle
  hits this ego), ``collisions_other`` (neither);
* SUMO's SSM device (when the run had it, ``ssm.xml``): ``ssm_conflicts``, ``min_ttc_s``,
  ``max_drac``, ``min_pet_s`` over the ego's conflicts (None without the device; ``min_ttc_s`` is
  also None when no conflict had a TTC);
* time headway to the leader (``experiments.metrics.leader_headway``, the one bumper gap):
  ``headway_under_1s_share`` of the ego's steps, ``min_time_headway_s``;
* ``mean_speed_m_s`` and the drivability figures of ``experiments.metrics.drivability``.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from riskgame.sumo_scenarios.runlog import read_collisions, read_events, read_run_json, read_ssm, read_trajectory_log

from . import metrics

HEADWAY_LIMIT_S = 1.0  # [s] time headway below which a step counts as close following


def _pairwise_min(ego, other) -> tuple[float, float]:
    """(min centre distance [m], min bumper gap along x [m]) over the steps both exist."""
    common, ie, io = np.intersect1d(ego.step, other.step, return_indices=True)
    if common.size == 0:
        return math.inf, math.inf
    dx = ego.x[ie] - other.x[io]
    dy = ego.y[ie] - other.y[io]
    dist = np.hypot(dx, dy)
    same_lane = np.abs(dy) < 1.6
    gap = np.abs(dx) - 0.5 * (ego.length[ie] + other.length[io])
    gap = np.where(same_lane, gap, np.inf)
    return float(dist.min()), float(gap.min()) if np.isfinite(gap).any() else math.inf


def collision_split(log_dir: str | Path, ego: str = "ego") -> dict:
    """Collisions of a run split for ``ego``: ``collisions`` (all), ``collisions_ego_caused``,
    ``collisions_into_ego``, ``collisions_other``, each contact as a dict (``collision_details``:
    time, collider, victim, attribution seen from ``ego``, SUMO's type, both speeds) and as text."""
    rows = read_collisions(log_dir)
    if rows:
        pairs = [(c.collider, c.victim, c.time, c.type, c.collider_speed, c.victim_speed) for c in rows]
    else:  # a log without collisions.csv: the events name collider and victim ("A hit B (...)")
        pairs = []
        for ev in read_events(log_dir):
            if ev.kind == "collision":
                words = ev.detail.split()
                if len(words) >= 3 and words[1] == "hit":
                    pairs.append((words[0], words[2], ev.time, words[3].strip("();") if len(words) > 3 else "",
                                  math.nan, math.nan))
    caused = sum(1 for c, v, *_ in pairs if c == ego)
    into = sum(1 for c, v, *_ in pairs if v == ego and c != ego)
    def side(c, v):
        return "ego_caused" if c == ego else "into_ego" if v == ego else "other"

    return {"collisions": len(pairs), "collisions_ego_caused": caused, "collisions_into_ego": into,
            "collisions_other": len(pairs) - caused - into,
            "collision_details": [{"time": t, "collider": c, "victim": v, "attribution": side(c, v), "type": k,
                                   "collider_speed": cs, "victim_speed": vs} for c, v, t, k, cs, vs in pairs],
            "collision_list": [f"{t:.1f}s {c} hit {v} ({k})" + (f", {cs:.1f} into {vs:.1f} m/s" if math.isfinite(cs) else "")
                               for c, v, t, k, cs, vs in pairs]}


def safety_figures(log_dir: str | Path, ego: str = "ego", table=None, profile=None, shield_steps=None) -> dict:
    """The safety and drivability figures of ``ego`` in a run (module docstring); ``shield_steps``:
    the steps whose plan the shield changed (``metrics.drivability``)."""
    table = read_trajectory_log(log_dir) if table is None else table
    e = table.vehicle(ego)
    out = collision_split(log_dir, ego)
    ssm_on = (Path(log_dir) / "ssm.xml").is_file()
    mine = [c for c in read_ssm(log_dir) if c.ego == ego] if ssm_on else []
    ttc = [c.min_ttc for c in mine if math.isfinite(c.min_ttc)]
    drac = [c.max_drac for c in mine if math.isfinite(c.max_drac)]
    pet = [c.pet for c in mine if math.isfinite(c.pet)]
    out["ssm"] = ssm_on
    out["ssm_conflicts"] = len(mine) if ssm_on else None
    out["min_ttc_s"] = min(ttc) if ttc else None
    out["max_drac"] = max(drac) if drac else None
    out["min_pet_s"] = min(pet) if pet else None
    if len(e):
        gaps, thw = metrics.leader_headway(e, table)
        out["headway_under_1s_share"] = float(np.mean(thw < HEADWAY_LIMIT_S))
        out["min_time_headway_s"] = float(thw.min()) if np.isfinite(thw).any() else None
        out["min_leader_gap_m"] = float(gaps.min()) if np.isfinite(gaps).any() else None
        out["mean_speed_m_s"] = float(e.speed.mean())
    else:
        out.update(headway_under_1s_share=None, min_time_headway_s=None, min_leader_gap_m=None, mean_speed_m_s=None)
    out.update(metrics.drivability(e, profile, shield_steps))
    return out


def summarize_run(log_dir: str | Path, plans: list[dict], ego: str = "ego") -> dict:
    """Merge outcome, minimum distances, collisions, thetas, plan and solve-time statistics."""
    table = read_trajectory_log(log_dir)
    meta = read_run_json(log_dir)
    events = read_events(log_dir)
    geom = meta["scenario"]["geometry"]
    y_min = geom["road_y_min"]
    merge_x = geom.get("merge_x")
    e = table.vehicle(ego)
    out: dict = {"scenario": meta["scenario"]["name"], "seed": meta["scenario"]["seed"],
                 "steps": int(meta["counts"]["steps"]), "sim_time_s": float(meta["counts"]["sim_time"])}
    on_main = e.y > y_min
    merged_at = None
    if on_main.any():
        # first step from which the ego stays on the main carriageway
        last_off = np.where(~on_main)[0]
        k = 0 if last_off.size == 0 else int(last_off[-1]) + 1
        if k < len(e):
            merged_at = float(e.time[k])
    out["merged"] = merged_at is not None
    out["merge_time_s"] = merged_at
    out["merge_before_ramp_end"] = bool(merged_at is not None and merge_x is not None
                                        and float(e.x[np.searchsorted(e.time, merged_at)]) <= merge_x)
    # the speed it merged at: a merge from rest at the ramp's end counts as merged too
    out["merge_speed_m_s"] = float(e.speed[np.searchsorted(e.time, merged_at)]) if merged_at is not None else None
    humans = {}
    truth = {}
    for vid in table.ids():
        if vid == ego:
            continue
        h = table.vehicle(vid)
        if len(h) and h.role[0] != "human":
            continue
        dist, gap = _pairwise_min(e, h)
        humans[vid] = {"min_distance_m": dist, "min_gap_same_lane_m": gap}
        truth[vid] = float(h.aggressiveness[0])
    counts = meta["counts"]
    out["ego_driver"] = meta.get("bridge", {}).get("ego_driver", "plan")
    out["collisions"] = int(counts["collisions"])
    out["collision_events"] = [f"{ev.time:.1f}s {ev.vehicle}: {ev.detail}" for ev in events if ev.kind == "collision"]
    out["safety"] = safety_figures(log_dir, ego, table)
    out["fallback_steps"] = int(counts["fallback_steps"])
    out["plans_applied"] = int(counts["plans_applied"])
    mine = [p for p in plans if p["ego"] == ego]
    last_theta = {}
    for p in mine:
        for hid, est in p["humans"].items():
            last_theta[hid] = est
    for hid, rec in humans.items():
        est = last_theta.get(hid)
        rec["theta"] = None if est is None else est["theta"]
        rec["class"] = None if est is None else est["class"]
        rec["true_aggressiveness"] = truth.get(hid)
    out["humans"] = humans
    ms = np.array([p["solve_ms"] for p in mine if not p["fallback"]] or [math.nan])
    out["plans"] = len(mine)
    out["fallback_plans"] = sum(1 for p in mine if p["fallback"])
    out["not_converged_plans"] = sum(1 for p in mine if not p["converged"] and not p["fallback"])
    out["breakdown_shrinks"] = sum(len(p["breakdown_clamped"]) for p in mine)
    out["bound_rebounds"] = sum(int(p.get("bound_rebounds") or 0) for p in mine)
    out["solve_ms_median"] = float(np.nanmedian(ms)) if np.isfinite(ms).any() else None
    out["solve_ms_p99"] = float(np.nanpercentile(ms, 99)) if np.isfinite(ms).any() else None
    out["shield_plans"] = sum(1 for p in mine if _shield_intervened(p.get("shield")))
    return out


def _shield_intervened(info) -> bool:
    """Did a plan's ``shield`` entry (a plan summary's, if the planner reports one) intervene?"""
    if not info:
        return False
    if isinstance(info, dict):
        return bool(info.get("intervened", info.get("active", info.get("interventions", False))))
    return bool(getattr(info, "intervened", getattr(info, "active", False)))


def append_safety_section(report: Path, results: list[dict]) -> None:
    """Append "Safety and drivability of these runs" to an experiment's ``report.md``: the
    collision split and drivability figures over its closed-loop ``results`` (nothing when the
    results carry none, e.g. SUMO-only runs)."""
    rs = [r for r in results if isinstance(r, dict) and "collisions_ego_caused" in r]
    if not rs or not Path(report).is_file():
        return

    def worst(key):
        vals = [r[key] for r in rs if r.get(key) is not None and math.isfinite(r[key])]
        return f"{max(vals):.2f}" if vals else "n/a"

    def median(key):
        vals = [r[key] for r in rs if r.get(key) is not None and math.isfinite(r[key])]
        return f"{float(np.median(vals)):.2f}" if vals else "n/a"

    caused = sum(r["collisions_ego_caused"] for r in rs)
    into = sum(r["collisions_into_ego"] for r in rs)
    other = sum(r["collisions_other"] for r in rs)
    thw = [r["headway_under_1s_share"] for r in rs if r.get("headway_under_1s_share") is not None]
    text = [
        "", "## Safety and drivability of these runs", "",
        f"{len(rs)} closed-loop runs: collisions **{caused} caused by the ego** (SUMO names it the collider), "
        f"{into} into the ego, {other} among others ({sum(1 for r in rs if r['collisions_ego_caused'])} runs with an "
        f"ego-caused collision). Time headway under 1 s in {100 * float(np.mean(thw)) if thw else float('nan'):.1f} % "
        "of the ego's steps (mean over runs).", "",
        f"Ego drivability (finite differences of the logged trajectory): max |a_x| {worst('ax_max')} m/s2, "
        f"max |a_y| {worst('ay_max')} m/s2, max |jerk| {worst('jerk_max')} m/s3; p95 |jerk| median {median('jerk_p95')}"
        f" / worst {worst('jerk_p95')} m/s3, p95 |a_y| worst {worst('ay_p95')} m/s2; "
        f"{sum(r['comfort_outside_s'] for r in rs):.0f} s outside the comfort band in total; "
        f"{sum(r['bounds_outside_steps'] for r in rs)} steps outside the physical bounds "
        f"({sum(1 for r in rs if r['bounds_outside_steps'])} runs).",
    ]
    with open(report, "a") as fh:
        fh.write("\n".join(text) + "\n")


def _fmt(v, unit: str = "", digits: int = 2) -> str:
    return "n/a" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.{digits}f}{unit}"


def format_safety(f: dict, indent: str = "  ") -> list[str]:
    """The safety and drivability lines of a summary (``safety_figures``)."""
    lines = [f"{indent}collisions: {f['collisions']} ({f['collisions_ego_caused']} caused by the ego, "
             f"{f['collisions_into_ego']} into the ego, {f['collisions_other']} others)"]
    lines += [f"{indent}  {c}" for c in f["collision_list"]]
    if not f["ssm"]:
        ssm = "SSM device off"
    elif not f["ssm_conflicts"]:
        ssm = "SSM conflicts 0 (no encounter crossed a TTC, DRAC or PET threshold)"
    else:
        ssm = f"SSM conflicts {f['ssm_conflicts']}, min TTC {_fmt(f['min_ttc_s'], ' s')}, max DRAC {_fmt(f['max_drac'], ' m/s2')}"
    thw = "no leader" if f["min_time_headway_s"] is None else f"min {_fmt(f['min_time_headway_s'], ' s')}"
    lines.append(f"{indent}safety: {ssm}; time headway < 1 s in {100 * (f['headway_under_1s_share'] or 0):.1f} % of "
                 f"steps ({thw}); mean speed {_fmt(f['mean_speed_m_s'], ' m/s')}")
    bounds = ", ".join(f"{k} {n}" for k, n in f["bounds_outside"].items())
    lines.append(f"{indent}drivability: |a_x| max {_fmt(f['ax_max'])} p95 {_fmt(f['ax_p95'])} m/s2, |a_y| max "
                 f"{_fmt(f['ay_max'])} p95 {_fmt(f['ay_p95'])} m/s2, |jerk| max {_fmt(f['jerk_max'])} p95 "
                 f"{_fmt(f['jerk_p95'])} m/s3; {f['comfort_outside_s']:.1f} s outside the comfort band, "
                 f"{f['bounds_outside_steps']} steps outside the physical bounds" + (f" ({bounds})" if bounds else ""))
    return lines


def format_summary(s: dict) -> str:
    lines = [f"scenario {s['scenario']} (seed {s['seed']}): {s['steps']} steps, {s['sim_time_s']:.1f} s simulated"]
    if s["merged"]:
        lines.append(f"  merged: yes, at t = {s['merge_time_s']:.1f} s"
                     + (" (before the ramp's end)" if s["merge_before_ramp_end"] else " (after the ramp's end)"))
    else:
        lines.append("  merged: no")
    lines += format_safety(s["safety"])
    for hid, h in s["humans"].items():
        th = "n/a" if h["theta"] is None else f"{h['theta']:+.2f} ({h['class']})"
        gap = "never in the same lane" if not math.isfinite(h["min_gap_same_lane_m"]) else f"{h['min_gap_same_lane_m']:.1f} m"
        lines.append(f"  {hid}: min distance {h['min_distance_m']:.1f} m, min same-lane gap {gap}, theta {th}, "
                     f"true aggressiveness {h['true_aggressiveness']:.2f}")
    lines.append(f"  plans: {s['plans']} received by the watcher, {s['plans_applied']} applied by the bridge, "
                 f"{s['fallback_plans']} fallback plans, {s['fallback_steps']} SUMO-driven ego steps, "
                 f"{s['not_converged_plans']} not converged, {s['breakdown_shrinks']} theta shrinks "
                 f"({s.get('bound_rebounds', 0)} breakdowns mapped onto the bound instead), "
                 f"{s['shield_plans']} with a shield intervention")
    if s["solve_ms_median"] is not None:
        lines.append(f"  solve time: median {s['solve_ms_median']:.1f} ms, p99 {s['solve_ms_p99']:.1f} ms")
    return "\n".join(lines)


def plot_run(log_dir: str | Path, path: str | Path, ego: str = "ego", title: str = "") -> Path:
    """PNG: the vehicles' paths (x-y, road lanes drawn) and their speed profiles."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    table = read_trajectory_log(log_dir)
    geom = read_run_json(log_dir)["scenario"]["geometry"]
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(11, 7), gridspec_kw={"height_ratios": [1.2, 1]})
    for yc in geom["lane_centers_y"]:
        ax1.axhline(yc, color="0.85", lw=8, zorder=0)
    ramp = geom.get("ramp")
    if ramp:
        xs, ys = zip(*ramp["shape"])
        ax1.plot(xs, ys, color="0.85", lw=8, zorder=0)
        ax1.plot([ramp["acc_lane_start_x"], ramp["acc_lane_end_x"]], [ramp["acc_lane_y"]] * 2, color="0.85", lw=8,
                 zorder=0)
        ax1.axvline(ramp["acc_lane_end_x"], color="0.6", ls=":", lw=1)
    for vid in table.ids():
        v = table.vehicle(vid)
        is_ego = vid == ego
        kw = dict(lw=2.2 if is_ego else 1.2, color="tab:red" if is_ego else None)
        label = f"{vid} (ego)" if is_ego else f"{vid} (a={v.aggressiveness[0]:.2f})"
        ax1.plot(v.x, v.y, label=label, **kw)
        ax2.plot(v.time, v.speed, label=label, **kw)
    ax1.set_xlabel("x [m]")
    ax1.set_ylabel("y [m]")
    ax1.set_title(title or "trajectories")
    ax1.legend(loc="upper left", fontsize=8, ncol=3)
    ax2.set_xlabel("time [s]")
    ax2.set_ylabel("speed [m/s]")
    ax2.grid(alpha=0.3)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
