"""Safety and drivability figures from run logs, and the safety experiment's grid and analysis
(no SUMO: synthetic trajectories and logs written by the run-log writer)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from riskgame.experiments import exp_safety, metrics as M, report as R
from riskgame.experiments.run_report import collision_split
from riskgame.models.risk_map import default_risk_map
from riskgame.models.vehicle import VehicleProfile
from riskgame.sumo_scenarios.runlog import RunLogWriter, TrajectoryTable, read_ssm

DT = 0.1


def traj(t, x, y, v, vid="ego", heading=None, length=5.0, steps=None):
    """A logged trajectory: positions and speeds rounded as the run log writes them (mm, mm/s)."""
    n = len(t)
    steps = np.arange(n) if steps is None else np.asarray(steps)
    h = np.zeros(n) if heading is None else np.asarray(heading, float)
    return TrajectoryTable(step=steps.astype(np.int64), time=np.round(np.asarray(t, float), 3), id=np.array([vid] * n),
                           role=np.array(["ego"] * n), x=np.round(np.asarray(x, float), 3), y=np.round(np.asarray(y, float), 3),
                           speed=np.round(np.asarray(v, float), 3), heading=np.round(h, 5), accel=np.zeros(n),
                           edge=np.array(["e"] * n), lane_index=np.zeros(n, np.int64), lane_pos=np.zeros(n),
                           lateral_offset=np.zeros(n), length=np.full(n, length), width=np.full(n, 1.8),
                           aggressiveness=np.full(n, np.nan))


def test_constant_acceleration_is_measured_and_has_no_jerk():
    t = np.arange(100) * DT
    a = 1.7
    d = M.drivability(traj(t, 10 + 12 * t + 0.5 * a * t ** 2, np.full(100, -1.6), 12 + a * t))
    assert d["ax_max"] == pytest.approx(a, abs=0.01) and d["ax_p95"] == pytest.approx(a, abs=0.01)
    assert d["jerk_max"] < 0.2 and d["ay_max"] < 0.2
    assert d["comfort_outside_s"] == 0 and d["bounds_outside_steps"] == 0 and d["drive_steps"] == 96


def test_lateral_acceleration_on_a_circle_is_v2_over_r():
    v, r = 20.0, 200.0
    t = np.arange(120) * DT
    phi = v * t / r
    d = M.drivability(traj(t, r * np.sin(phi), r * (1 - np.cos(phi)), np.full(120, v), heading=phi))
    assert d["ay_max"] == pytest.approx(v * v / r, abs=0.05) and d["ay_p95"] == pytest.approx(v * v / r, abs=0.05)
    assert d["ax_max"] < 0.01 and d["bounds_outside_steps"] == 0


def test_a_step_in_acceleration_is_a_jerk_of_delta_a_over_dt_and_leaves_the_bounds():
    n, k = 100, 50
    acc = np.where(np.arange(n) >= k, 2.0, 0.0)
    v = 20 + np.concatenate([[0.0], np.cumsum(acc[:-1] * DT)])
    x = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * DT)])
    d = M.drivability(traj(np.arange(n) * DT, x, np.zeros(n), v))
    assert d["jerk_max"] == pytest.approx(2.0 / DT, abs=0.2)  # above jerk_max = 10 m/s3
    assert d["bounds_outside"] == {"jerk": 1} and d["bounds_outside_steps"] == 1
    assert d["comfort_outside_s"] == pytest.approx(DT)


def test_the_comfort_p95_outside_shield_interventions_leaves_out_the_rows_those_plans_drove():
    """Jerky speed (alternating acceleration) on the first 30 steps, smooth after: the shield's
    steps 0-29 excluded, the p95 is that of the smooth part; the rows of a step and of the next
    are the ones that plan drove."""
    n = 100
    acc = np.where(np.arange(n) < 30, np.where(np.arange(n) % 2 == 0, 1.0, -1.0), 0.5)
    v = 20 + np.concatenate([[0.0], np.cumsum(acc[:-1] * DT)])
    x = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * DT)])
    log = traj(np.arange(n) * DT, x, np.zeros(n), v)
    whole = M.drivability(log)
    assert whole["jerk_p95"] == pytest.approx(20.0, abs=0.3) == whole["jerk_p95_unshielded"]
    free = M.drivability(log, shield_steps=range(30))
    assert free["jerk_p95"] == whole["jerk_p95"] and free["jerk_p95_unshielded"] < 0.3
    assert M.drivability(log, shield_steps=range(20))["jerk_p95_unshielded"] == pytest.approx(20.0, abs=0.3)
    tol = M.rounding_tolerance(DT)
    assert tol["jerk"] == pytest.approx(4 * M.LOG_ROUNDING_M / DT ** 2)


def test_bands_come_from_the_vehicle_profile():
    t = np.arange(60) * DT
    hard = traj(t, 30 * t - 2.5 * t ** 2, np.zeros(60), 30 - 5.0 * t)  # braking 5 m/s2: outside comfort, inside bounds
    d = M.drivability(hard)
    assert d["brake_max"] == pytest.approx(5.0, abs=0.01) and d["bounds_outside_steps"] == 0
    assert d["comfort_outside_s"] == pytest.approx(56 * DT)
    strong = M.drivability(hard, VehicleProfile(b_comfort=3.5, b_max=4.0, b_emergency=4.5))
    assert strong["bounds_outside"] == {"brake": 56}
    fast = M.drivability(traj(t, 10 * t + 1.5 * t ** 2, np.zeros(60), 10 + 3.0 * t))  # 3 m/s2 > a_max 2.6
    assert fast["bounds_outside"] == {"accel": 56}


def test_gaps_in_the_steps_are_not_differenced_across():
    t = np.arange(12) * DT
    steps = [0, 1, 2, 3, 4, 5, 20, 21, 22, 23, 24, 25]
    v = [10] * 6 + [30] * 6
    d = M.drivability(traj(t, np.cumsum(v) * DT, np.zeros(12), v, steps=steps))
    assert d["drive_steps"] == 4 and d["ax_max"] < 0.01
    assert M.drivability(traj(t[:4], [0, 1, 2, 3], [0] * 4, [10] * 4))["drive_steps"] == 0


def test_leader_headway_uses_the_bumper_gap_of_the_car_ahead_in_the_lane():
    ego = traj([0.0, 0.1], [0.0, 2.0], [0.0, 0.0], [20.0, 20.0])
    others = [traj([0.0, 0.1], [20.0, 22.0], [0.0, 0.0], [20.0, 20.0], vid="lead"),  # gap 15 m: 0.75 s
              traj([0.0, 0.1], [8.0, 10.0], [3.2, 3.2], [20.0, 20.0], vid="side"),  # next lane: not a leader
              traj([0.0, 0.1], [-10.0, -8.0], [0.0, 0.0], [20.0, 20.0], vid="back")]
    table = TrajectoryTable(**{f: np.concatenate([getattr(v, f) for v in [ego, *others]]) for f in ego.__dataclass_fields__})
    gaps, thw = M.leader_headway(ego, table)
    assert gaps == pytest.approx([15.0, 15.0]) and thw == pytest.approx([0.75, 0.75])
    alone = M.leader_headway(ego, TrajectoryTable(**{f: getattr(ego, f) for f in ego.__dataclass_fields__}))
    assert np.isinf(alone[0]).all() and np.isinf(alone[1]).all()


def _log(tmp_path, structured: bool):
    w = RunLogWriter(tmp_path, {"h1": 0.5, "h2": 0.5})
    rows = [("ego", "h1", "ego", "human", "ego_caused"), ("h2", "ego", "human", "ego", "into_ego"),
            ("h1", "h2", "human", "human", "other")]
    for i, (c, v, cr, vr, a) in enumerate(rows):
        w.event(10 * i, i, "collision", c, f"{c} hit {v} (collision) on hw_0 at 10.0 m")
        if structured:
            w.collision(10 * i, i, c, v, cr, vr, a, "collision", "hw_0", 10.0, 20.0, 15.0)
    w.close()
    if not structured:
        (tmp_path / "collisions.csv").unlink()  # a log written before the file existed


@pytest.mark.parametrize("structured", [True, False], ids=["collisions.csv", "events only"])
def test_collision_split_from_either_log(tmp_path, structured):
    _log(tmp_path, structured)
    s = collision_split(tmp_path, "ego")
    assert (s["collisions"], s["collisions_ego_caused"], s["collisions_into_ego"], s["collisions_other"]) == (3, 1, 1, 1)
    assert s["collision_list"][0].startswith("0.0s ego hit h1 (collision)")
    # seen from another vehicle the same contacts split differently
    h2 = collision_split(tmp_path, "h2")
    assert (h2["collisions_ego_caused"], h2["collisions_into_ego"], h2["collisions_other"]) == (1, 1, 1)


def test_unknown_attribution_is_refused(tmp_path):
    w = RunLogWriter(tmp_path, {})
    with pytest.raises(ValueError, match="attribution"):
        w.collision(1, 0.1, "a", "b", "human", "human", "blame", "collision", "l", 0.0, 1.0, 1.0)
    w.close()


def test_read_ssm_parses_conflicts_and_na(tmp_path):
    (tmp_path / "ssm.xml").write_text("""<?xml version="1.0"?>
<SSMLog>
    <conflict begin="2.10" end="6.40" ego="ego" foe="h3">
        <minTTC time="3.30" position="100.0,-1.6" type="2" value="0.84"/>
        <maxDRAC time="3.30" position="100.0,-1.6" type="2" value="4.12"/>
        <PET time="NA" position="NA" type="NA" value="NA"/>
    </conflict>
    <conflict begin="8.00" end="9.00" ego="ego" foe="h1">
        <maxDRAC time="8.50" position="1,2" type="2" value="3.50"/>
    </conflict>
</SSMLog>
""")
    a, b = read_ssm(tmp_path)
    assert (a.ego, a.foe, a.begin, a.min_ttc, a.min_ttc_time, a.max_drac) == ("ego", "h3", 2.1, 0.84, 3.3, 4.12)
    assert math.isnan(a.pet) and math.isnan(b.min_ttc) and b.max_drac == 3.5
    assert read_ssm(tmp_path / "missing") == ()


def test_full_grid_meets_the_issue_and_pairs_every_run():
    cells = exp_safety.cells("full", None, default_risk_map())
    hw = [c.params for c in cells if c.params["scenario"] == "highway"]
    mg = [c.params for c in cells if c.params["scenario"] == "merge"]
    assert len(hw) >= 2 * 200 and len(mg) >= 2 * 200
    assert {p["scenario_params"]["lanes"] for p in hw} == {2, 3, 4}
    assert min(p["scenario_params"]["density"] for p in hw) == 25 and max(p["scenario_params"]["density"] for p in hw) == 45
    assert {p["scenario_params"]["duration_s"] for p in hw} == {60.0}
    offs = {p["scenario_params"]["human_offset_m"] for p in mg}
    assert min(offs) == -30 and max(offs) == 30
    for group in (hw, mg):
        key = lambda p: (p["tag"], p["seed"])  # noqa: E731
        assert all(sum(1 for q in group if key(q) == key(p)) == 2 for p in group[:20])
        assert {p["ego_driver"] for p in group} == {"plan", "sumo"} and all(p["ssm"] for p in group)
    assert len({c.key for c in cells}) == len(cells)


def _result(caused=0, into=0, merged=True, speed=25.0, jerk_p95=1.0, bounds=0, merge_speed=20.0):
    return {"collisions": caused + into, "collisions_ego_caused": caused, "collisions_into_ego": into,
            "collisions_other": 0, "merged": merged, "merge_before_ramp_end": merged, "mean_speed_m_s": speed,
            "merge_speed_m_s": merge_speed if merged else None, "jerk_p95_unshielded": jerk_p95, "ay_p95_unshielded": 0.5,
            "min_ttc_s": 2.0, "ssm_conflicts": 1, "headway_under_1s_share": 0.1, "min_time_headway_s": 0.8,
            "ax_max": 2.0, "ax_p95": 1.0, "ay_max": 1.0, "ay_p95": 0.5, "jerk_max": 3.0, "jerk_p95": jerk_p95,
            "comfort_outside_s": 0.0, "bounds_outside_steps": bounds, "bounds_outside": {"jerk": bounds} if bounds else {},
            "shield_plans": 0, "fallback_steps": 0, "plans": 10,
            "collision_details": [{"time": 3.0, "collider": "ego", "victim": "h1", "attribution": "ego_caused",
                                   "type": "collision", "collider_speed": 30.0, "victim_speed": 20.0}] * caused
            + [{"time": 4.0, "collider": "h2", "victim": "ego", "attribution": "into_ego", "type": "side",
                "collider_speed": 25.0, "victim_speed": 24.0}] * into}


def test_analysis_says_plainly_what_holds(tmp_path):
    cells = exp_safety.cells("tiny", None, default_risk_map())
    drivers = [c.params["ego_driver"] for c in cells]
    good = [_result() if d == "plan" else _result(speed=24.0) for d in drivers]
    s = exp_safety.analyse(cells, good, tmp_path, {"command": "test"})
    assert s["verdict_ego_caused"] == R.HOLDS and s["verdict_into_ego"] == R.HOLDS and s["verdict_speed"] == R.HOLDS
    assert s["verdict_merge"] == R.HOLDS and s["verdict_bounds"] == R.HOLDS and s["verdict_comfort"] == R.HOLDS
    slow = [_result(merge_speed=0.5) if d == "plan" else _result() for d in drivers]
    exp_safety.analyse(cells, slow, tmp_path, {"command": "test"})
    assert "at a median 0.5 m/s, 1 from rest" in (tmp_path / "report.md").read_text()
    bad = [_result(caused=1, into=2, speed=10.0, merged=False, jerk_p95=9.0, bounds=3) if d == "plan" else _result()
           for d in drivers]
    s = exp_safety.analyse(cells, bad, tmp_path, {"command": "test"})
    assert all(s[k] == R.DOES_NOT_HOLD for k in ("verdict_ego_caused", "verdict_into_ego", "verdict_merge",
                                                  "verdict_speed", "verdict_bounds", "verdict_comfort"))
    report = (tmp_path / "report.md").read_text()
    assert "**does not hold**: 0 ego-caused collisions" in report and "2 in 2 runs" in report
    contacts = (tmp_path / "collisions.csv").read_text().splitlines()
    assert len(contacts) == 1 + 2 * 3 and ",plan,4.0000,h2,ego,into_ego,side," in contacts[2]
    assert "| h2 | ego | into_ego | side |" in report
    pairs = (tmp_path / "pairs.csv").read_text().splitlines()
    assert len(pairs) == 1 + len(cells) // 2 and ",0.4000," in pairs[1]  # speed ratio 10 / 25


def test_the_merge_grid_is_the_full_grids_merge_half():
    """``--grid merge``: the full grid's 15 merge, 15 merged-into, 15 ramp-follower and 15
    ramp-leader conditions, no highway; ``--runs`` seeds each, planner and reference."""
    from riskgame.experiments.exp_safety import cells
    from riskgame.models.risk_map import default_risk_map

    rm = default_risk_map()
    merge = cells("merge", 2, rm)
    full = [c for c in cells("full", 2, rm) if c.params["scenario"] == "merge"]
    assert len(merge) == 4 * 15 * 2 * 2 and all(c.params["scenario"] == "merge" for c in merge)
    assert [c.key for c in merge] == [c.key for c in full]


def test_the_full_grid_has_the_merge_the_other_way_round(tmp_path):
    """Scene ``merged-into``: the ego in lane 0, a SUMO human merging from the ramp, the merge's
    three kinds of traffic and five offsets, 14 seeds, planner and reference; the cells before it
    keep their keys; the analysis reports it as a scene of its own and counts no merge for it."""
    cells = exp_safety.cells("full", None, default_risk_map())
    mi = [c for c in cells if c.params.get("scene") == "merged-into"]
    assert len(mi) == 3 * 5 * 14 * 2 and len(cells) == 2112
    sp = mi[0].params["scenario_params"]
    assert sp["lane_ego"] == "ego" and sp["ego_ids"] == [] and sp["ramp_humans"] == 1
    assert mi[0].params["pair"] == f"h{sp['humans']}" and mi[0].params["target_lane"] == 0
    assert all("scene" not in c.params for c in cells
               if c.params.get("scene") not in ("merged-into", "ramp-follower", "ramp-leader"))
    rf = [c for c in cells if c.params.get("scene") == "ramp-follower"]
    assert len(rf) == 3 * 5 * 14 * 2 and rf[0].params["scenario_params"]["ramp_humans"] == 1
    assert "lane_ego" not in rf[0].params["scenario_params"] and rf[0].params["pair"] == "h0"
    rl = [c for c in cells if c.params.get("scene") == "ramp-leader"]
    assert len(rl) == 3 * 5 * 14 * 2 and rl[0].params["scenario_params"]["ramp_leaders"] == 1
    sample = exp_safety.cells("sample", None, default_risk_map())
    results = [_result() for _ in sample]
    s = exp_safety.analyse(sample, results, tmp_path, {"command": "test"})
    assert s["planner"]["merges"] == sum(c.params["tag"].startswith(("merge/", "ramp-follower/", "ramp-leader/"))
                                         for c in sample) // 2
    assert "| merged-into | planner |" in (tmp_path / "report.md").read_text()
