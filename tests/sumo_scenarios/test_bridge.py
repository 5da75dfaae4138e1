"""The co-simulation bridge against real libsumo (every run in a spawned worker, see conftest)."""

from __future__ import annotations

import math

import numpy as np
import pytest

import sumo_workers as w
from riskgame.models.scene import Plan, TrajectoryPoint
from riskgame.sumo_scenarios import SCENARIOS
from riskgame.sumo_scenarios.bridge import heading_from_sumo, plan_problem, point_at, sumo_angle

PLAN_TOLERANCE_M = 0.01  # [m] moveToXY places the ego exactly; allow for the CSV's mm rounding
# the bridge's mechanics tested by placing the ego where no car can get in a step (a ram, off the
# road): the plan's point is taken as it is, not followed within the car's reach (tracking)
TELEPORT = {"track_plans": False}


# ---------------------------------------------------------------------------------------------
# pure helpers (no SUMO)


def _traj(n=5, dt=0.1, t0=1.0, v=10.0):
    return tuple(TrajectoryPoint(t=t0 + i * dt, x=v * i * dt, y=0.0, speed=v, heading=0.0) for i in range(n))


def test_point_at_interpolates_and_bounds():
    tr = _traj()
    assert point_at(tr, 1.2) == tr[2]
    p = point_at(tr, 1.25)
    assert p.x == pytest.approx(2.5) and p.speed == pytest.approx(10.0)
    assert point_at(tr, 0.95) is None and point_at(tr, 1.45) is None


def test_point_at_heading_takes_the_short_way_round():
    a = TrajectoryPoint(t=0.0, x=0, y=0, speed=1, heading=math.pi - 0.1)
    b = TrajectoryPoint(t=1.0, x=0, y=0, speed=1, heading=-math.pi + 0.1)
    assert abs(math.remainder(point_at((a, b), 0.5).heading - math.pi, 2 * math.pi)) < 1e-12


def test_heading_conversion_round_trip():
    for deg, rad in ((90.0, 0.0), (0.0, math.pi / 2), (180.0, -math.pi / 2), (270.0, math.pi)):
        assert heading_from_sumo(deg) == pytest.approx(rad)
        assert sumo_angle(rad) == pytest.approx(deg)


@pytest.mark.parametrize(
    "mutate, problem",
    [
        (lambda p: p.__class__(**{**p.__dict__, "ego": "other"}), "plan is for"),
        (lambda p: p.__class__(**{**p.__dict__, "trajectory": ()}), "empty"),
        (lambda p: p.__class__(**{**p.__dict__, "step": 99}), "future"),
        (lambda p: p.__class__(**{**p.__dict__, "trajectory": p.trajectory[::-1]}), "not increasing"),
        (lambda p: p.__class__(**{**p.__dict__, "trajectory": (TrajectoryPoint(1.0, math.inf, 0, 1),)}), "non-finite x"),
        (lambda p: p.__class__(**{**p.__dict__, "trajectory": (TrajectoryPoint(1.0, 0, 0, -1.0),)}), "negative speed"),
    ],
)
def test_plan_problem_names_the_defect(mutate, problem):
    good = Plan("default", "ego", 10, 1.0, 0.1, _traj())
    assert plan_problem(good, "ego", 10) is None
    assert problem in plan_problem(mutate(good), "ego", 10)


# ---------------------------------------------------------------------------------------------
# SUMO runs


@pytest.mark.parametrize(
    "name, params",
    [("merge", {}), ("merge", {"humans": 6}), ("highway", {}), ("highway", {"lanes": 2}), ("highway", {"lanes": 3, "ego_in_highway": True}),
     ("merge", {"ego_ids": [], "lane_ego": "ego", "ramp_humans": 1, "humans": 3, "aggressiveness": 0.0})],
    ids=["merge", "merge-background", "highway", "highway-2lanes", "highway-3lanes-ego", "merge-ramp-human"],
)
def test_smoke_every_scenario(sumo, tmp_path, name, params):
    """Each registered scenario builds and runs headless for 5 s; the log is complete."""
    assert name in SCENARIOS
    r = sumo.run(w.run_job, name, 50, 0, str(tmp_path), None, params)
    ids = set(r["egos"]) | set(r["humans"])
    assert set(r["log"]) == ids  # every vehicle departed at once and is logged
    for vid, rows in r["log"].items():
        assert rows["step"] == list(range(1, 51)), vid
        assert all(s >= 0 for s in rows["speed"])
        assert rows["x"][-1] > rows["x"][0]  # moving along +x
    assert r["counters"]["steps"] == 50 and r["counters"]["departures"] == len(ids)
    assert r["counters"]["collisions"] == 0 and r["counters"]["teleports"] == 0
    assert r["run_json"]["status"] == "closed"
    assert r["run_json"]["true_aggressiveness"] == r["true_aggressiveness"]
    kinds = {e[1] for e in r["events"]}
    assert "departure" in kinds
    # the true aggressiveness is in the log for humans, empty (NaN) for egos
    for vid, rows in r["log"].items():
        if vid in r["egos"]:
            assert all(math.isnan(a) for a in rows["aggressiveness"])
        else:
            assert rows["aggressiveness"][0] == pytest.approx(r["true_aggressiveness"][vid], abs=1e-4)


def test_same_seed_same_bytes(sumo, tmp_path):
    out = sumo.run(w.determinism_job, str(tmp_path))
    assert len(out["a"]) > 10_000
    assert out["a"] == out["b"]
    assert out["a"] != out["c"]


@pytest.mark.parametrize("dt_plan", [None, 0.2], ids=["plan-dt=step", "plan-dt=0.2"])
def test_straight_plan_is_followed(sumo, tmp_path, dt_plan):
    """Constant-speed straight plans in the highway (at the ego's speed: within its reach): the
    ego is where the plan says."""
    ctl = w.StraightPlanner(speed=None, dt_plan=dt_plan)
    r = sumo.run(w.run_job, "highway", 150, 1, str(tmp_path), ctl, {"ego_in_highway": True, "lanes": 3})
    ego = r["log"]["ego"]
    errors = []
    for step, x, y in zip(ego["step"], ego["x"], ego["y"]):
        plan = r["plans"].get(step - 1)  # the plan answering the previous state drove this step
        if plan is not None:
            t, px, py = plan[0] if dt_plan is None else (plan[0][0] - 0.1, plan[0][1] - 0.1 * ego["speed"][0], plan[0][2])
            errors.append(math.hypot(x - px, y - py))
    assert len(errors) == 149
    assert max(errors) < PLAN_TOLERANCE_M
    if dt_plan is None:
        assert np.allclose(ego["speed"], ego["speed"][0])  # the speed it departed at, planned throughout
    assert r["counters"]["plans_applied"] == 149 and r["counters"]["fallback_steps"] == 0
    assert r["counters"]["plan_points_out_of_reach"] == 0


def test_a_planned_egos_acceleration_is_its_executed_one(sumo, tmp_path):
    """SUMO's reported acceleration of a moveToXY'd vehicle is not what it did (0 where it comes
    back onto a lane from beside the road); the state the planner gets says what the ego did:
    the change of its speed over the step."""
    ctl = w.AcceleratingLaneChangePlanner(accel=1.5, y1=4.4, duration=1.0, back_after=2.0)
    r = sumo.run(w.run_job, "highway", 40, 1, str(tmp_path), ctl, {"ego_in_highway": True, "lanes": 2})
    seen = r["seen"]
    steps = sorted(seen)[2:]  # planned from the second state on
    assert len(steps) > 30
    for k in steps:
        (v0, _), (v1, a1) = seen[k - 1], seen[k]
        assert a1 == pytest.approx((v1 - v0) / 0.1, abs=1e-9)
        assert a1 == pytest.approx(1.5, abs=1e-6)  # the plan's, across the lane change too
    assert -1 in set(r["log"]["ego"]["lane_index"])  # it was beside the road and came back
    assert r["log"]["ego"]["lane_index"][-1] == 1


def test_merge_lane_change_plan(sumo, tmp_path):
    """SUMO merges the ego by itself; a planned move from the acceleration lane into the target
    lane is followed, and SUMO maps the ego onto the highway's right lane afterwards."""
    fb = sumo.submit(w.run_job, "merge", 240, 0, str(tmp_path / "sumo"), None, {})
    ctl = w.MergeLaneChangePlanner(speed=None, y1=-1.6, duration=3.0)  # on at the ego's speed: within its reach
    r = sumo.run(w.run_job, "merge", 220, 0, str(tmp_path / "planned"), ctl, {})

    ego = fb.result(timeout=120)["log"]["ego"]
    assert ("hw_acc", 0) in set(zip(ego["edge"], ego["lane_index"]))  # on the acceleration lane
    assert ego["y"][-1] == pytest.approx(-1.6, abs=0.05)  # merged into the target lane

    ego, plans = r["log"]["ego"], r["plans"]
    assert min(plans) > 50  # SUMO drove it up the ramp first
    errs = [math.hypot(x - plans[s - 1][0][1], y - plans[s - 1][0][2]) for s, x, y in zip(ego["step"], ego["x"], ego["y"]) if s - 1 in plans]
    assert len(errs) == 220 - min(plans) and max(errs) < PLAN_TOLERANCE_M
    assert r["counters"]["plan_points_out_of_reach"] == 0
    assert ego["y"][-1] == pytest.approx(-1.6, abs=0.01)
    assert (ego["edge"][-1], ego["lane_index"][-1]) in {("hw_acc", 1), ("hw_out", 0)}


def _jumps(ego: dict, dt: float = 0.1) -> list[float]:
    """Per step: the distance of the ego's logged position from its own motion's continuation."""
    out = []
    for k in range(1, len(ego["step"])):
        v0, v1 = ego["speed"][k - 1], ego["speed"][k]
        h0, h1 = ego["heading"][k - 1], ego["heading"][k]
        xh = ego["x"][k - 1] + 0.5 * dt * (v0 * math.cos(h0) + v1 * math.cos(h1))
        yh = ego["y"][k - 1] + 0.5 * dt * (v0 * math.sin(h0) + v1 * math.sin(h1))
        out.append(math.hypot(ego["x"][k] - xh, ego["y"][k] - yh))
    return out


def test_a_plan_point_out_of_the_car_s_reach_is_followed_within_its_limits_not_jumped_to(sumo, tmp_path):
    """Plans that put the ego 8 m farther on and 5 m/s faster than it is, for 2 s (a late plan in
    real time): the ego is not moved there; it follows the plans' path, speeding up within its
    vType's accel (2.6 m/s2) and the jerk bound; counted. Placing it anyway (track_plans=False,
    the behaviour before) jumps it 8 m at every step of the 2 s."""
    jobs = {track: sumo.submit(w.run_job, "highway", 80, 1, str(tmp_path / str(track)), w.AheadPlanner(30, 50),
                               {"ego_in_highway": True, "lanes": 3}, {"track_plans": track})
            for track in (True, False)}
    tracked, placed = jobs[True].result(timeout=120), jobs[False].result(timeout=120)
    ego = tracked["log"]["ego"]
    assert max(_jumps(ego)) < 0.05  # the logged mm rounding and the lateral correction at most
    a = np.diff(ego["speed"]) / 0.1  # a[k]: over step k -> k + 1 (speeds logged to 1 mm/s)
    assert a.max() <= 2.6 + 0.02 and a.min() >= -9.0 - 0.02
    steps = np.asarray(ego["step"][1:])
    window = (steps >= 31) & (steps <= 50)  # driven by the plans out of reach
    assert a[window].max() == pytest.approx(2.6, abs=0.02)  # speeding up towards the plans' speed, at most at accel
    assert np.abs(np.diff(a[window])).max() <= 10.0 * 0.1 + 0.03  # the jerk bound, 10 m/s3
    c = tracked["counters"]
    assert c["plan_points_out_of_reach"] >= 20 and 7.0 < c["plan_jump_max_m"] < 9.5
    assert tracked["run_json"]["counts"]["plan_points_out_of_reach"] == c["plan_points_out_of_reach"]
    p = placed["counters"]
    assert p["plan_points_out_of_reach"] == 0  # not tested, not counted
    assert sum(j > 5.0 for j in _jumps(placed["log"]["ego"])) >= 19


def test_no_plan_falls_back_and_resumes(sumo, tmp_path):
    """Plans for steps 20..49, then none: after the staleness limit (10) SUMO drives; the ego
    keeps going. The transitions are events with the reason."""
    ctl = w.StraightPlanner(24.0, send_steps=(20, 50))
    r = sumo.run(w.run_job, "highway", 120, 2, str(tmp_path), ctl, {"ego_in_highway": True})
    c = r["counters"]
    assert c["plans_applied"] == 30 + 10  # 30 fresh steps + 10 within the staleness limit
    assert c["fallback_steps"] == 119 - 40
    fb = [e for e in r["events"] if e[1] in ("fallback", "resume")]
    assert [(e[0], e[1]) for e in fb] == [(1, "fallback"), (20, "resume"), (60, "fallback")]
    assert "no plan for step 1" in fb[0][3] and "stale" in fb[2][3]
    ego = r["log"]["ego"]
    assert ego["speed"][-1] > 15.0 and ego["x"][-1] > ego["x"][60] + 40.0  # SUMO drives it on
    assert ego["edge"][-1] == "hw"


def test_nan_plans_are_rejected_and_the_ego_keeps_driving(sumo, tmp_path):
    r = sumo.run(w.run_job, "merge", 100, 0, str(tmp_path), w.NaNPlanner(20.0), {})
    c = r["counters"]
    assert c["plans_rejected"] >= 99 and c["plans_received"] == 0 and c["plans_applied"] == 0
    assert c["fallback_steps"] == 99
    ego = r["log"]["ego"]
    assert all(math.isfinite(x) for x in ego["x"])
    assert ego["x"][-1] > ego["x"][0] + 150.0  # ~20 m/s for ~10 s under SUMO


def test_off_road_plan_then_fallback_returns_to_the_road(sumo, tmp_path):
    ctl = w.OffRoadPlanner(25.0, send_steps=(0, 30))  # 40 m to the side at once: placed there (no tracking)
    r = sumo.run(w.run_job, "highway", 100, 0, str(tmp_path), ctl, {"ego_in_highway": True, "lanes": 2}, TELEPORT)
    ego = r["log"]["ego"]
    assert ego["y"][20] == pytest.approx(40.0) and ego["edge"][20] == ""  # off the network, as planned
    assert ego["edge"][-1] == "hw" and abs(ego["y"][-1]) < 3.2  # back on the road under SUMO
    assert ego["x"][-1] > ego["x"][40]


def test_raising_controller_does_not_stop_the_run(sumo, tmp_path):
    r = sumo.run(w.run_job, "merge", 30, 0, str(tmp_path), w.RaisingController(), {})
    assert r["counters"]["steps"] == 30 and r["counters"]["fallback_steps"] == 29


def test_one_simulation_per_process_and_robust_close(sumo, tmp_path):
    out = sumo.run(w.one_per_process_job, str(tmp_path))
    assert out["second_error"] is not None and "one per process" in out["second_error"]
    assert out["third_vehicles"] == 2
    assert out["step_after_close"] is not None


def test_collision_is_detected_once_per_contact(sumo, tmp_path):
    """Plans that put the ego onto h3 for 2 s: SUMO reports the contact every step; the bridge
    logs it once (one event, one count) with both vehicles named."""
    r = sumo.run(w.run_job, "highway", 45, 0, str(tmp_path), w.RamPlanner("h3", 20, 40), {"ego_in_highway": True, "lanes": 2},
                 TELEPORT)  # placed onto h3 at once
    assert r["counters"]["collisions"] == 1
    (col,) = [e for e in r["events"] if e[1] == "collision"]
    assert col[0] == 21 and {"h3", "ego"} <= set(col[3].replace("(", " ").split())


def test_latest_plan_wins_and_older_plans_are_rejected(sumo, tmp_path):
    out = sumo.run(w.plan_order_job, str(tmp_path))
    c = out["counters"]
    assert c["plans_received"] == 2  # two valid plans for the same step: the later one drives
    assert c["plans_rejected"] == 2  # the older plan, and the plan for the human h0
    assert out["ego"] == pytest.approx(out["expected"], abs=1e-9)


def test_a_vehicle_sumo_cannot_insert_is_a_one_line_error_and_sumo_restarts(sumo, tmp_path):
    out = sumo.run(w.fatal_job, str(tmp_path))
    assert out["message"] is not None and "\n" not in out["message"]
    assert out["message"].startswith("SUMO stopped at t = 0.0 s:") and "'ego'" in out["message"]
    assert out["after_steps"] == 10
