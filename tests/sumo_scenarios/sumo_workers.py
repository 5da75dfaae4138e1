"""Jobs that run SUMO, executed in spawned worker processes (libsumo: one simulation per process).

Each job builds its scenario, runs it with the bridge, closes it and returns plain data, so a
worker process can run many jobs one after another. Controllers are module-level classes so
that they pickle by reference.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from riskgame.models.scene import Plan, TrajectoryPoint
from riskgame.sumo_scenarios import (
    CoSimulation,
    make_scenario,
    read_events,
    read_run_json,
    read_trajectory_log,
    run_headless,
)

HORIZON = 30  # points per plan


class StraightPlanner:
    """Plans ``ego`` along +x at constant ``speed`` on the line ``y`` (default: its current y);
    ``speed=None``: the ego's speed at the first plan (a plan within the car's reach from the start).

    ``active(step)`` decides whether a plan is sent; ``dt_plan`` may differ from the sim step.
    Every plan is kept (``plans[step]``) so the test can compare.
    """

    def __init__(self, speed: float | None, y: float | None = None, dt_plan: float | None = None, send_steps: tuple[int, int] | None = None, ego: str = "ego"):
        self.speed, self.y, self.dt_plan, self.send_steps, self.ego = speed, y, dt_plan, send_steps, ego
        self.plans: dict[int, tuple[TrajectoryPoint, ...]] = {}

    def __call__(self, ws):
        ego = ws.by_id().get(self.ego)
        if ego is None:
            return {}
        if self.send_steps is not None and not (self.send_steps[0] <= ws.step < self.send_steps[1]):
            return {}
        dt = self.dt_plan or ws.dt
        if self.speed is None:  # the ego's speed when first planned: a plan the car can drive
            self.speed = ego.speed
        y = ego.y if self.y is None else self.y
        pts = tuple(
            TrajectoryPoint(t=ws.time + (i + 1) * dt, x=ego.x + self.speed * (i + 1) * dt, y=y, speed=self.speed, heading=0.0)
            for i in range(HORIZON)
        )
        self.plans[ws.step] = pts
        return {self.ego: Plan(ws.world, self.ego, ws.step, ws.time, dt, pts)}


class LaneChangePlanner:
    """From its first plan on, moves the ego from ``y0`` to ``y1`` over ``duration`` s (cosine
    profile) while driving at constant ``speed`` (None: the ego's at the first plan); one open-loop
    reference, re-sent every step."""

    def __init__(self, speed: float | None, y1: float, duration: float = 3.0, ego: str = "ego"):
        self.speed, self.y1, self.duration, self.ego = speed, y1, duration, ego
        self.ref = None  # (t0, x0, y0)
        self.plans: dict[int, tuple[TrajectoryPoint, ...]] = {}

    def state(self, t):
        t0, x0, y0 = self.ref
        s = min(max((t - t0) / self.duration, 0.0), 1.0)
        y = y0 + (self.y1 - y0) * 0.5 * (1 - math.cos(math.pi * s))
        dy = (self.y1 - y0) * 0.5 * math.pi * math.sin(math.pi * s) / self.duration if 0 < s < 1 else 0.0
        return x0 + self.speed * (t - t0), y, math.atan2(dy, self.speed)

    def __call__(self, ws):
        ego = ws.by_id().get(self.ego)
        if ego is None:
            return {}
        if self.ref is None:
            self.ref = (ws.time, ego.x, ego.y)
            if self.speed is None:  # the ego's speed when first planned
                self.speed = ego.speed
        pts = []
        for i in range(HORIZON):
            t = ws.time + (i + 1) * ws.dt
            x, y, h = self.state(t)
            pts.append(TrajectoryPoint(t=t, x=x, y=y, speed=self.speed, heading=h))
        self.plans[ws.step] = tuple(pts)
        return {self.ego: Plan(ws.world, self.ego, ws.step, ws.time, ws.dt, tuple(pts))}


class AcceleratingLaneChangePlanner(LaneChangePlanner):
    """The lane change of ``LaneChangePlanner`` while speeding up at ``accel`` [m/s2] from the
    ego's speed at the first plan (and, after ``back_after`` s, the same way back); records the ego's (speed, accel) as each state reports them
    (``seen[step]``)."""

    def __init__(self, accel: float, y1: float, duration: float = 3.0, back_after: float | None = None,
                 ego: str = "ego"):
        super().__init__(0.0, y1, duration, ego)
        self.accel, self.v0, self.back_after = accel, None, back_after
        self.seen: dict[int, tuple[float, float]] = {}

    def __call__(self, ws):
        ego = ws.by_id().get(self.ego)
        if ego is None:
            return {}
        self.seen[ws.step] = (ego.speed, ego.accel)
        if self.ref is None:
            self.ref, self.v0 = (ws.time, ego.x, ego.y), ego.speed
        t0, x0, _ = self.ref
        pts = []
        for i in range(HORIZON):
            t = ws.time + (i + 1) * ws.dt
            _, y, _ = self.state(t)
            if self.back_after is not None and t - t0 > self.back_after:  # and back, as it came
                _, y, _ = self.state(max(t0, t0 + 2 * self.back_after - (t - t0)))
            v = self.v0 + self.accel * (t - t0)
            x = x0 + self.v0 * (t - t0) + 0.5 * self.accel * (t - t0) ** 2
            pts.append(TrajectoryPoint(t=t, x=x, y=y, speed=v, heading=0.0, accel=self.accel))
        # the heading of the motion (the car's velocity points along it), from the points' differences
        prev = [(ego.x, ego.y)] + [(p.x, p.y) for p in pts[:-1]]
        pts = [TrajectoryPoint(p.t, p.x, p.y, p.speed, math.atan2(p.y - qy, p.x - qx), p.accel)
               for (qx, qy), p in zip(prev, pts)]
        self.plans[ws.step] = tuple(pts)
        return {self.ego: Plan(ws.world, self.ego, ws.step, ws.time, ws.dt, tuple(pts))}


class MergeLaneChangePlanner(LaneChangePlanner):
    """SUMO drives the ego up the ramp; from its first step on the acceleration lane on, the
    lane-change plans take over."""

    def __call__(self, ws):
        ego = ws.by_id().get(self.ego)
        if ego is None or (self.ref is None and not (ego.edge == "hw_acc" and ego.lane_index == 0)):
            return {}
        return super().__call__(ws)


class NaNPlanner(StraightPlanner):
    """Straight plans with a NaN in them."""

    def __call__(self, ws):
        out = super().__call__(ws)
        for ego, plan in out.items():
            pts = list(plan.trajectory)
            pts[2] = TrajectoryPoint(pts[2].t, float("nan"), pts[2].y, pts[2].speed)
            out[ego] = Plan(plan.world, plan.ego, plan.step, plan.time, plan.dt, tuple(pts))
        return out


class OffRoadPlanner(StraightPlanner):
    """Drives the ego 40 m to the left of the road (off the network), then stops planning."""

    def __call__(self, ws):
        out = super().__call__(ws)
        for ego, plan in out.items():
            pts = tuple(TrajectoryPoint(p.t, p.x, 40.0, p.speed) for p in plan.trajectory)
            out[ego] = Plan(plan.world, plan.ego, plan.step, plan.time, plan.dt, pts)
        return out


class RamPlanner:
    """Plans the ego onto the human ``target`` (same place, same speed) for steps [start, stop)."""

    def __init__(self, target: str, start: int, stop: int, ego: str = "ego"):
        self.target, self.start, self.stop, self.ego = target, start, stop, ego

    def __call__(self, ws):
        vs = ws.by_id()
        if self.ego not in vs or self.target not in vs or not (self.start <= ws.step < self.stop):
            return {}
        h = vs[self.target]
        pts = tuple(TrajectoryPoint(ws.time + (i + 1) * ws.dt, h.x + h.speed * (i + 1) * ws.dt, h.y, h.speed) for i in range(HORIZON))
        return {self.ego: Plan(ws.world, self.ego, ws.step, ws.time, ws.dt, pts)}


class AheadPlanner:
    """Straight plans at the ego's speed, except for steps [start, stop): plans ``ahead`` m farther
    on and ``faster`` m/s faster than the ego is (what a plan answering an older state can say)."""

    def __init__(self, start: int, stop: int, ahead: float = 8.0, faster: float = 5.0, ego: str = "ego"):
        self.start, self.stop, self.ahead, self.faster, self.ego = start, stop, ahead, faster, ego

    def __call__(self, ws):
        e = ws.by_id().get(self.ego)
        if e is None:
            return {}
        off, dv = (self.ahead, self.faster) if self.start <= ws.step < self.stop else (0.0, 0.0)
        v = e.speed + dv
        pts = tuple(TrajectoryPoint(t=ws.time + (i + 1) * ws.dt, x=e.x + off + v * (i + 1) * ws.dt, y=e.y, speed=v)
                    for i in range(HORIZON))
        return {self.ego: Plan(ws.world, self.ego, ws.step, ws.time, ws.dt, pts)}


class RaisingController:
    def __call__(self, ws):
        raise RuntimeError("controller bug")


def _table_dict(log_dir: Path, ids=None) -> dict:
    t = read_trajectory_log(log_dir)
    out = {}
    for vid in ids or t.ids():
        v = t.vehicle(vid)
        out[vid] = {k: getattr(v, k).tolist() for k in ("step", "x", "y", "speed", "heading", "edge", "lane_index", "lane_pos", "aggressiveness", "role")}
    return out


def run_job(name: str, steps: int, seed: int, log_dir: str, controller=None, scenario_params=None,
            config: dict | None = None) -> dict:
    """run_headless (with BridgeConfig(**config)) + everything a test may check, as plain data."""
    from riskgame.sumo_scenarios import BridgeConfig

    r = run_headless(name, steps, seed, log_dir, controller, scenario_params=scenario_params,
                     config=BridgeConfig(**(config or {})))
    result = {
        "counters": r.counters.to_dict(),
        "egos": list(r.scenario.ego_ids),
        "humans": list(r.scenario.human_ids),
        "true_aggressiveness": r.scenario.true_aggressiveness(),
        "geometry": r.scenario.geometry.to_dict(),
        "log": _table_dict(r.log_dir),
        "events": [(e.step, e.kind, e.vehicle, e.detail) for e in read_events(r.log_dir)],
        "run_json": read_run_json(r.log_dir),
        "wall_s": r.wall_s,
    }
    if controller is not None and hasattr(controller, "seen"):
        result["seen"] = dict(controller.seen)
    if controller is not None and hasattr(controller, "plans"):
        result["plans"] = {k: [(p.t, p.x, p.y) for p in v] for k, v in controller.plans.items()}
    return result


def determinism_job(tmp: str) -> dict:
    """The same seed twice, one other seed: file bytes (also exercises close + restart)."""
    out = {}
    for tag, seed in (("a", 5), ("b", 5), ("c", 6)):
        d = Path(tmp) / tag
        run_headless("highway", 200, seed, d, StraightPlanner(27.0), scenario_params={"ego_in_highway": True, "lanes": 3})
        out[tag] = (d / "trajectories.csv").read_bytes()
    return out


def one_per_process_job(tmp: str) -> dict:
    """A second CoSimulation while one runs must raise; after close() a new one works."""
    sc = make_scenario("merge", 0, out_dir=Path(tmp) / "a")
    first = CoSimulation(sc, Path(tmp) / "a")
    first.step()
    try:
        CoSimulation(sc, Path(tmp) / "b")
        second_error = None
    except RuntimeError as exc:
        second_error = str(exc)
    first.close()
    first.close()  # idempotent
    with CoSimulation(sc, Path(tmp) / "c") as third:
        ws = third.step()
        n = len(ws.vehicles)
    try:
        first.step()
        step_after_close = None
    except RuntimeError as exc:
        step_after_close = str(exc)
    return {"second_error": second_error, "third_vehicles": n, "step_after_close": step_after_close}


def population_job(tmp: str, seeds: tuple[int, ...], steps: int, lanes: int) -> dict:
    """Mixed population (half conservative a = 0.1, half aggressive a = 0.9) on the highway:
    per group, the mean speed and the number of lane changes, summed over ``seeds``."""
    humans = 10
    agg = [0.1, 0.9] * (humans // 2)
    stats = {"0.1": {"speed": [], "lane_changes": 0}, "0.9": {"speed": [], "lane_changes": 0}}
    for seed in seeds:
        d = Path(tmp) / f"s{seed}"
        run_headless("highway", steps, seed, d, None, scenario_params={"lanes": lanes, "humans": humans, "aggressiveness": agg})
        t = read_trajectory_log(d)
        for vid in t.ids():
            v = t.vehicle(vid)
            key = f"{v.aggressiveness[0]:.1f}"
            stats[key]["speed"].append(float(np.mean(v.speed)))
            stats[key]["lane_changes"] += int(np.count_nonzero(np.diff(v.lane_index)))
    return {k: {"mean_speed": float(np.mean(s["speed"])), "lane_changes": s["lane_changes"]} for k, s in stats.items()}


def plan_order_job(tmp: str) -> dict:
    """Real-time style use of apply(): several plans between steps (the newest wins), an
    out-of-order older plan (rejected), and apply() from another thread."""
    import threading

    sc = make_scenario("highway", 0, ego_in_highway=True, lanes=2, out_dir=Path(tmp))
    planner = StraightPlanner(25.0)
    from riskgame.sumo_scenarios import BridgeConfig

    with CoSimulation(sc, Path(tmp), BridgeConfig(track_plans=False)) as sim:  # the newest plan's point, exactly
        sim.step()
        sim.step()
        ws = sim.observe()
        newer = planner(ws)["ego"]
        older = Plan(ws.world, "ego", ws.step - 1, ws.time - ws.dt, ws.dt, tuple(TrajectoryPoint(p.t, p.x, p.y + 1.0, p.speed) for p in newer.trajectory))
        slow = Plan(ws.world, "ego", ws.step, ws.time, ws.dt, tuple(TrajectoryPoint(p.t, p.x - 1.0, p.y, 20.0) for p in newer.trajectory))
        sim.apply({"ego": slow})
        t = threading.Thread(target=sim.apply, args=({"ego": newer},))
        t.start()
        t.join()
        sim.apply({"ego": older, "h0": newer})
        after = sim.step().by_id()["ego"]
        return {"counters": sim.counters.to_dict(), "ego": (after.x, after.y, after.speed), "expected": (newer.trajectory[0].x, newer.trajectory[0].y, newer.trajectory[0].speed)}


class RearEndPlanner:
    """From step ``start`` on, plans the ego ``gap`` m (bumper to bumper) behind the human
    ``target`` in its lane, ``closing`` m/s faster than it: the ego runs into its back."""

    def __init__(self, target: str, start: int, gap: float = 3.0, closing: float = 10.0, ego: str = "ego"):
        self.target, self.start, self.gap, self.closing, self.ego = target, start, gap, closing, ego
        self.started = False

    def __call__(self, ws):
        vs = ws.by_id()
        if self.ego not in vs or self.target not in vs or ws.step < self.start:
            return {}
        h, e = vs[self.target], vs[self.ego]
        x0 = e.x if self.started else h.x - 0.5 * (h.length + e.length) - self.gap
        self.started = True
        v = h.speed + self.closing
        pts = tuple(TrajectoryPoint(ws.time + (i + 1) * ws.dt, x0 + v * (i + 1) * ws.dt, h.y, v) for i in range(HORIZON))
        return {self.ego: Plan(ws.world, self.ego, ws.step, ws.time, ws.dt, pts)}


class StopInFrontPlanner:
    """From step ``start`` on, plans the ego standing still ``gap`` m (bumper to bumper) ahead of
    the human ``target`` in its lane: the human runs into it (the ego is the victim)."""

    def __init__(self, target: str, start: int, gap: float = 2.0, ego: str = "ego"):
        self.target, self.start, self.gap, self.ego = target, start, gap, ego
        self.spot = None

    def __call__(self, ws):
        vs = ws.by_id()
        if self.ego not in vs or self.target not in vs or ws.step < self.start:
            return {}
        if self.spot is None:
            h, e = vs[self.target], vs[self.ego]
            self.spot = (h.x + 0.5 * (h.length + e.length) + self.gap, h.y)
        x, y = self.spot
        pts = tuple(TrajectoryPoint(ws.time + (i + 1) * ws.dt, x, y, 0.0) for i in range(HORIZON))
        return {self.ego: Plan(ws.world, self.ego, ws.step, ws.time, ws.dt, pts)}


def safety_job(name: str, steps: int, seed: int, log_dir: str, controller=None, scenario_params=None,
               config: dict | None = None) -> dict:
    """run_headless with BridgeConfig(**config); counters, collisions.csv, SSM conflicts, the log's bytes."""
    from riskgame.experiments.run_report import safety_figures
    from riskgame.sumo_scenarios import BridgeConfig, read_collisions, read_ssm

    r = run_headless(name, steps, seed, log_dir, controller, scenario_params=scenario_params,
                     config=BridgeConfig(**(config or {})))
    return {"counters": r.counters.to_dict(), "run_json": read_run_json(r.log_dir),
            "collisions": [c.__dict__ for c in read_collisions(r.log_dir)],
            "ssm": [c.__dict__ for c in read_ssm(r.log_dir)], "ssm_file": (Path(r.log_dir) / "ssm.xml").is_file(),
            "events": [(e.step, e.kind, e.vehicle, e.detail) for e in read_events(r.log_dir)],
            "trajectories": (Path(r.log_dir) / "trajectories.csv").read_bytes(),
            "log": _table_dict(r.log_dir), "safety": safety_figures(r.log_dir, "ego")}


def scripted_scene_job(kind: str, seed: int, log_dir: str, steps: int = 200) -> dict:
    """The planner (``experiments.closed_loop.PlannerController``, humans at theta 0) drives the
    ego while one human is scripted through libsumo, SUMO's own checks off for it:

    * ``"hard-brake"``: highway, the first human found within 60 m ahead of the ego in its lane
      (from step 40 on) brakes at 8 m/s2 to a stop;
    * ``"cut-in"``: highway, the first human found 6-14 m (bumper to bumper) ahead of the ego in
      an adjacent lane changes into the ego's lane within 1 s, without looking;
    * ``"stopped-at-ramp-end"``: the merge, the first human in lane 0 that reaches 40 m before the
      acceleration lane's end stops there at 8 m/s2 and stays (the lane the ego merges into is
      blocked at the end).

    Returns the counters, the collisions, the scripted human's id and the step it was triggered,
    and the ego's and that human's logged tracks."""
    from riskgame.experiments import closed_loop as CL
    from riskgame.planner.core import PlannerConfig
    from riskgame.planner.estimates import FixedTheta
    from riskgame.sumo_scenarios import read_collisions
    from riskgame.sumo_scenarios.roads import road_from_geometry

    merge = kind == "stopped-at-ramp-end"
    params = {} if merge else {"ego_in_highway": True, "lanes": 3, "humans": 20, "density": 30.0}
    sc = make_scenario("merge" if merge else "highway", seed, out_dir=Path(log_dir), **params)
    road = road_from_geometry(sc.geometry)
    cfg = PlannerConfig(target_lane=0 if merge else None, ileq=CL.ILEQ)
    ctrl = CL.PlannerController(road, cfg, FixedTheta(0.0), None)
    target, t0, v0, ego_lane_y = None, None, None, None
    with CoSimulation(sc, Path(log_dir)) as sim:
        ls = sim._ls  # the bridge's libsumo module: the test scripts one human through it
        ws = sim.observe()
        for _ in range(steps):
            sim.apply(ctrl(ws))
            ws = sim.step()
            by = ws.by_id()
            ego = by.get("ego")
            if ego is None:
                continue
            if target is None:
                if kind == "hard-brake" and ws.step >= 40:
                    lane = road.nearest_lane(ego.y)
                    ahead = [v for v in ws.vehicles if v.id != "ego" and road.nearest_lane(v.y) == lane
                             and 0.0 < v.x - ego.x <= 60.0]
                    if ahead:
                        target = min(ahead, key=lambda v: v.x).id
                elif kind == "cut-in" and ws.step >= 20:
                    lane = road.nearest_lane(ego.y)
                    for v in ws.vehicles:
                        gap = v.x - ego.x - 0.5 * (v.length + ego.length)
                        if v.id != "ego" and abs(road.nearest_lane(v.y) - lane) == 1 and 6.0 <= gap <= 14.0:
                            target, ego_lane_y = v.id, road.lane_y[lane]
                            ls.vehicle.setLaneChangeMode(target, 0)
                            ls.vehicle.changeLane(target, lane, 1.0)
                            break
                elif merge:
                    for v in ws.vehicles:
                        if v.id != "ego" and road.nearest_lane(v.y) == 0 and v.x >= road.ramp_end_x - 40.0:
                            target = v.id
                            break
                if target is not None:
                    t0, v0 = ws.time, by[target].speed
                    ls.vehicle.setSpeedMode(target, 0)
            if target is not None and target in by and kind != "cut-in":
                ls.vehicle.setSpeed(target, max(0.0, v0 - 8.0 * (ws.time - t0 + 0.1)))
    table = read_trajectory_log(Path(log_dir))
    out = {"kind": kind, "target": target, "t0": t0, "v0": v0, "ego_lane_y": ego_lane_y,
           "counters": sim.counters.to_dict(),
           "collisions": [c.__dict__ for c in read_collisions(Path(log_dir))]}
    for vid in ("ego", target):
        if vid is not None:
            v = table.vehicle(vid)
            out[vid] = {"x": v.x.tolist(), "y": v.y.tolist(), "speed": v.speed.tolist(), "step": v.step.tolist(),
                        "length": float(v.length[0]) if len(v) else 5.0}
    return out


def fatal_job(tmp: str) -> dict:
    """A merge whose ego departs faster than the ramp allows: SUMO refuses to insert it and stops;
    the bridge says so in one line (``SimulationError``), and a new simulation starts after it."""
    from dataclasses import replace

    from riskgame.sumo_scenarios.bridge import BridgeConfig, CoSimulation, SimulationError
    from riskgame.sumo_scenarios.scenarios import _write_run_dir, make_scenario

    sc = make_scenario("merge", 0, out_dir=Path(tmp) / "ok")
    bad = tuple(replace(v, depart_speed=60.0) if v.id == "ego" else v for v in sc.vehicles)
    sc = replace(sc, vehicles=bad, files=_write_run_dir("merge", 0, sc.files.net, bad, Path(tmp) / "bad"))
    message = None
    with CoSimulation(sc, Path(tmp) / "bad", BridgeConfig()) as sim:
        try:
            for _ in range(5):
                sim.step()
        except SimulationError as exc:
            message = str(exc)
    after = run_headless("merge", 10, 0, Path(tmp) / "after")
    return {"message": message, "after_steps": after.counters.steps}
