"""The co-simulation bridge: SUMO (libsumo) in, :class:`WorldState` out, plans driving the egos.

One :class:`CoSimulation` owns one libsumo simulation. **libsumo runs at most one simulation per
process**: a second ``CoSimulation`` raises until the first is closed (``close()`` is idempotent
and always releases libsumo; the context manager closes on any exit). Run parallel simulations in
separate processes.

Stepping primitives (the Zenoh node paces them; batch experiments use :func:`run_loop`)::

    with CoSimulation(scenario, log_dir) as sim:
        ws = sim.observe()              # WorldState of the current step k (time k * dt)
        sim.apply({"ego": plan})        # latest plan per ego (None = no new plan)
        ws = sim.step()                 # advance to k + 1; the egos follow their plans

Lock-step: wait for the plan answering ``ws.step`` before ``step()`` (reproducible). Real time:
call ``step()`` on a wall clock and ``apply()`` whenever a plan arrives; the latest plan wins.
``apply()`` touches no libsumo state and may be called from another thread (e.g. a Zenoh
callback); call everything else from the thread that created the simulation.

Conventions (``riskgame.state/1``): ``x, y`` is the **centre** of the vehicle box [m] (SUMO
reports the front bumper; the bridge converts both ways, using the vehicle length);
``heading = pi/2 - radians(sumo_angle)`` [rad], CCW from +x, wrapped to (-pi, pi];
``lane_pos`` is SUMO's front-bumper position along the lane [m]; an off-road vehicle has
``edge == ""``, ``lane_index == -1``, ``lane_pos == lateral_offset == 0``.

Driving an ego
--------------
A plan answering step ``p`` (``plan.step``) drives steps ``p .. p + staleness_limit_steps``.
Before SUMO steps from ``k`` to ``k + 1`` the bridge takes the plan's point at time
``t_{k+1} = (k + 1) dt`` (linear interpolation between trajectory points, so ``plan.dt`` need not
equal the step; before the first point, from the ego's observed state at step ``p``) and calls ``moveToXY(ego, "", -1, x_front, y_front, angle, keepRoute=2)`` and
``setSpeed(ego, speed)`` with speed mode 0 and lane-change mode 0 (SUMO's checks off: the plan
is the driver). After the step the ego is at the planned point, if the car can get there: a point
out of its reach (metres from its motion, or a speed change beyond its vType's ``accel`` and
``emergencyDecel``; a plan answering an older state, in real time) is not jumped to; the car
follows the plan's path within those limits instead (``tracking``, ``BridgeConfig.track_plans``),
counted in ``plan_points_out_of_reach`` and ``plan_jump_max_m``.

Without a usable plan - none yet, stale, no point for ``t_{k+1}``, or ``moveToXY`` failed - the
ego falls back to SUMO's own safe driving (speed mode 31, lane-change mode 1621,
``setSpeed(-1)``, its route restored if ``moveToXY`` replaced it, snapped back onto its route if
it was off-road). Each transition is one log line and one event:
``ego: fallback to SUMO driving (no plan for step 120)``, ``ego: plans resumed at step 131``.
A malformed plan (non-finite values, negative speed, times not increasing, wrong ego, from the
future, or older than the plan in use) is rejected in :meth:`CoSimulation.apply`, counted and
logged; the previous plan stays.

The reference ego
-----------------
``BridgeConfig(ego_driver="sumo")`` never drives the egos by plans: SUMO's own models (Krauss car
following, LC2013 lane changing) drive them throughout with their ordinary passenger-car vType
(``population.EGO_VTYPE``), no ``moveToXY``. Plans offered to ``apply()`` are counted as
``plans_ignored``. Run on the same seed, this is the baseline for safety and progress.

Collisions
----------
Each new contact (a pair colliding over consecutive steps counts once) is attributed from SUMO's
``simulation.getCollisions()``: ``ego_caused`` when an ego is the collider, ``into_ego`` when a
non-ego hits an ego, ``other`` otherwise. It is one ``collision`` event (``"<collider> hit
<victim> (<type>) on <lane> at <pos> m; ..."``), one row of ``collisions.csv`` (who, roles,
type, lane, position, both speeds) and a count in ``collisions_ego_caused``,
``collisions_into_ego``, ``collisions_other`` (summing to ``collisions``).

SUMO front ends
---------------
libsumo (in-process) by default; ``BridgeConfig(gui=True)`` runs ``sumo-gui`` through traci (the
same API, a separate process; it needs a display: without one, :class:`NoDisplayError`), and
``traci=True`` runs plain ``sumo`` through traci. ``ssm=True`` equips the egos with SUMO's SSM
device (TTC, DRAC, PET; ``ssm.xml`` in the log dir); ``fcd_output`` writes SUMO's FCD output.
"""

from __future__ import annotations

import bisect
import dataclasses
import logging
import math
import os
import sys
import threading
import time as _time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from operator import itemgetter
from pathlib import Path

from riskgame.models.scene import Plan, TrajectoryPoint, VehicleState, WorldState

from .binaries import find_sumo
from .runlog import RunLogWriter
from .scenarios import ROLE_EGO, ROLE_HUMAN, Scenario, make_scenario
from .tracking import TrackingLimits, track_step

log = logging.getLogger(__name__)

SPEED_MODE_SUMO = 31  # all of SUMO's speed checks (the default)
SPEED_MODE_PLANNED = 0  # no checks: the plan sets the speed
LANE_CHANGE_MODE_SUMO = 1621  # SUMO's default lane-change mode
LANE_CHANGE_MODE_PLANNED = 0  # no autonomous lane changes
KEEP_ROUTE_ANYWHERE = 2  # moveToXY: place exactly at x, y, even off the network
KEEP_ROUTE_ON_ROUTE = 1  # moveToXY: closest position on the vehicle's route
_INVALID = -1073741824  # libsumo's INVALID_INT_VALUE / INVALID_DOUBLE_VALUE

Controller = Callable[[WorldState], Mapping[str, Plan | None]]


class NoDisplayError(RuntimeError):
    """sumo-gui was asked for but there is no display to open it on."""


class SimulationError(RuntimeError):
    """SUMO stopped the simulation (a fatal error of libsumo / traci, e.g. a vehicle it cannot
    insert as routed); the message is one line: when, and SUMO's reason."""


EGO_DRIVERS = ("plan", "sumo")
SSM_FILE = "ssm.xml"


def _attribution(collider_role: str, victim_role: str) -> str:
    """``ego_caused`` (an ego is the collider), ``into_ego`` (a non-ego hits an ego) or ``other``."""
    if collider_role == ROLE_EGO:
        return "ego_caused"
    if victim_role == ROLE_EGO:
        return "into_ego"
    return "other"


def display_problem() -> str | None:
    """Why sumo-gui cannot open a window here (None: it can, as far as the environment tells)."""
    if sys.platform.startswith(("win", "darwin")):
        return None
    if os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"):
        return None
    return "no display (neither DISPLAY nor WAYLAND_DISPLAY is set)"


class _OrderChanged(Exception):
    """The subscribed vehicles changed since the cached order was made."""


def _libsumo():
    """Import libsumo lazily (importing this package never needs SUMO)."""
    import libsumo

    return libsumo


def _traci():
    """Import traci lazily: the same API as libsumo, SUMO in a separate process (sumo-gui)."""
    import traci

    return traci


@dataclass(frozen=True)
class BridgeConfig:
    """Settings of the bridge (one per co-simulation)."""

    world: str = "default"  # world name in the WorldState (Zenoh key chunk)
    step_length: float = 0.1  # [s] SUMO step
    staleness_limit_steps: int = 10  # a plan for step p drives steps p .. p + this
    collision_action: str = "warn"  # SUMO --collision.action: warn | remove | teleport | none
    check_junctions: bool = True  # SUMO --collision.check-junctions
    log_flush_every: int = 10  # [steps] flush the CSV logs this often
    extra_sumo_args: tuple[str, ...] = ()  # appended to SUMO's command line
    ego_driver: str = "plan"  # "plan": plans drive the egos; "sumo": SUMO's own models (the reference ego)
    ssm: bool = False  # equip the egos with SUMO's SSM device (ssm.xml in the log dir; needs a log dir)
    ssm_thresholds: tuple[float, float, float] = (3.0, 3.0, 2.0)  # SSM conflict thresholds: TTC [s], DRAC [m/s2], PET [s] (SUMO's defaults)
    ssm_range_m: float = 50.0  # [m] SSM device range (SUMO's default)
    fcd_output: str | None = None  # path of SUMO's FCD output (--fcd-output), None: none
    gui: bool = False  # run sumo-gui through traci instead of libsumo (needs a display)
    traci: bool = False  # run SUMO through traci (a separate process) instead of libsumo; implied by gui
    track_plans: bool = True  # a plan point out of the car's reach is followed along the plan's path
    #                           within the ego's vType limits (``tracking``); False: placed there anyway
    plan_reach_tol_m: float = 0.2  # [m] a plan point this close to the kinematic continuation is within reach

    def __post_init__(self):
        if self.ego_driver not in EGO_DRIVERS:
            raise ValueError(f"ego_driver must be plan|sumo, got {self.ego_driver!r}")
        if len(self.ssm_thresholds) != 3 or not all(t > 0 for t in self.ssm_thresholds):
            raise ValueError(f"ssm_thresholds must be three positive numbers (TTC, DRAC, PET), got {self.ssm_thresholds!r}")
        if not self.ssm_range_m > 0:
            raise ValueError(f"ssm_range_m must be > 0 m, got {self.ssm_range_m}")
        if self.collision_action not in ("warn", "remove", "teleport", "none"):
            raise ValueError(f"collision_action must be warn|remove|teleport|none, got {self.collision_action!r}")
        if not self.step_length > 0:
            raise ValueError(f"step_length must be > 0 s, got {self.step_length}")
        if self.staleness_limit_steps < 0:
            raise ValueError(f"staleness_limit_steps must be >= 0, got {self.staleness_limit_steps}")
        if not (math.isfinite(self.plan_reach_tol_m) and self.plan_reach_tol_m > 0):
            raise ValueError(f"plan_reach_tol_m must be > 0 m, got {self.plan_reach_tol_m}")


@dataclass(frozen=True)
class BridgeCounters:
    """Counters of a co-simulation (ego-steps summed over egos)."""

    steps: int  # simulation steps done
    sim_time: float  # [s]
    plans_received: int  # valid plans accepted by apply()
    plans_rejected: int  # malformed plans (or plans for unknown egos) dropped by apply()
    plans_applied: int  # ego-steps driven by a plan
    fallback_steps: int  # ego-steps driven by SUMO (including before the first plan)
    collisions: int  # distinct collisions (a pair colliding over consecutive steps counts once)
    teleports: int
    departures: int
    arrivals: int
    fallback_steps_by_ego: Mapping[str, int] = dataclasses.field(default_factory=dict)
    collisions_ego_caused: int = 0  # of ``collisions``: an ego is the collider
    collisions_into_ego: int = 0  # a non-ego (human) is the collider, an ego the victim
    collisions_other: int = 0  # neither
    plans_ignored: int = 0  # plans offered while SUMO drives the egos (ego_driver="sumo")
    plan_points_out_of_reach: int = 0  # ego-steps whose plan point the car could not reach (tracked instead)
    plan_jump_max_m: float = 0.0  # [m] the farthest such point from the car's kinematic continuation

    def to_dict(self) -> dict:
        return dataclasses.asdict(self) | {"fallback_steps_by_ego": dict(self.fallback_steps_by_ego)}


# --------------------------------------------------------------------------------------------
# plans


def plan_problem(plan: Plan, ego: str, step: int) -> str | None:
    """Why ``plan`` cannot drive ``ego`` at ``step`` (None if it is well-formed)."""
    if plan.ego != ego:
        return f"plan is for {plan.ego!r}"
    if not plan.trajectory:
        return "empty trajectory"
    if plan.step > step:
        return f"plan answers step {plan.step}, in the future of step {step}"
    if not (math.isfinite(plan.dt) and plan.dt > 0):
        return f"dt {plan.dt!r} is not a positive number"
    prev_t = -math.inf
    for i, p in enumerate(plan.trajectory):
        for name in ("t", "x", "y", "speed", "heading", "accel"):
            v = getattr(p, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                return f"non-finite {name} at point {i}"
        if p.speed < 0:
            return f"negative speed {p.speed} at point {i}"
        if p.t <= prev_t:
            return f"times not increasing at point {i}"
        prev_t = p.t
    return None


def point_at(trajectory: tuple[TrajectoryPoint, ...], t: float, tol: float = 1e-6) -> TrajectoryPoint | None:
    """The trajectory's state at time ``t`` [s], linearly interpolated; None outside its span."""
    times = [p.t for p in trajectory]
    if t < times[0] - tol or t > times[-1] + tol:
        return None
    i = bisect.bisect_left(times, t - tol)
    if i >= len(times) or abs(times[i] - t) <= tol:
        return trajectory[min(i, len(times) - 1)]
    a, b = trajectory[i - 1], trajectory[i]
    w = (t - a.t) / (b.t - a.t)
    dh = math.remainder(b.heading - a.heading, 2 * math.pi)
    return TrajectoryPoint(
        t=t,
        x=a.x + w * (b.x - a.x),
        y=a.y + w * (b.y - a.y),
        speed=a.speed + w * (b.speed - a.speed),
        heading=a.heading + w * dh,
        accel=a.accel + w * (b.accel - a.accel),
    )


def _wrap(angle: float) -> float:
    """Wrap to (-pi, pi]."""
    a = math.remainder(angle, 2 * math.pi)
    return math.pi if a == -math.pi else a


def heading_from_sumo(angle_deg: float) -> float:
    """SUMO angle [deg, clockwise from north] -> heading [rad, CCW from +x]."""
    return _wrap(math.pi / 2 - math.radians(angle_deg))


def sumo_angle(heading: float) -> float:
    """heading [rad, CCW from +x] -> SUMO angle [deg, clockwise from north] in [0, 360)."""
    return math.degrees(math.pi / 2 - heading) % 360.0


_VEHICLE_FIELDS = ("id", "role", "x", "y", "speed", "heading", "accel", "edge", "lane_index",
                   "lane_pos", "lateral_offset", "length", "width")  # fmt: skip


def _vehicle_factory() -> Callable[..., VehicleState]:
    """``make(id, role, x, ..., width)``: a :class:`VehicleState` from its 13 fields in order.

    The frozen dataclass's ``__init__`` sets each field through ``object.__setattr__``, a few
    times slower than filling the instance dict at once; the bridge builds one per vehicle per
    step. So where ``VehicleState`` is a plain frozen dataclass with exactly these fields (no
    slots, no ``__post_init__``) ``make`` fills the dict in one go, checked once here to give an
    instance equal to the constructor's; for anything else it is the ordinary constructor.
    """
    cls = VehicleState
    plain = (
        dataclasses.is_dataclass(cls)
        and tuple(f.name for f in dataclasses.fields(cls)) == _VEHICLE_FIELDS
        and not hasattr(cls, "__slots__")
        and not hasattr(cls, "__post_init__")
        and cls.__new__ is object.__new__
    )
    if not plain:
        return cls
    new, set_dict = object.__new__, object.__setattr__

    def make(id, role, x, y, speed, heading, accel, edge, lane_index, lane_pos, lateral_offset, length, width) -> VehicleState:  # noqa: A002
        v = new(cls)
        set_dict(v, "__dict__", {"id": id, "role": role, "x": x, "y": y, "speed": speed, "heading": heading,
                                 "accel": accel, "edge": edge, "lane_index": lane_index, "lane_pos": lane_pos,
                                 "lateral_offset": lateral_offset, "length": length, "width": width})  # fmt: skip
        return v

    probe = ("h1", ROLE_HUMAN, 1.5, -2.0, 3.0, 0.25, -0.5, "e", 1, 7.0, 0.0, 4.5, 1.8)
    a, b = make(*probe), cls(*probe)
    if not (a == b and a.__dict__ == b.__dict__ and list(a.__dict__) == list(b.__dict__) and repr(a) == repr(b)):
        return cls
    return make


_make_vehicle = _vehicle_factory()
_HALF_PI = math.pi / 2
_TWO_PI = 2 * math.pi


# --------------------------------------------------------------------------------------------
# the bridge

def sumo_command(scenario: Scenario, log_dir: Path | None = None, config: BridgeConfig = BridgeConfig(), seed: int | None = None) -> list[str]:
    """The SUMO command line (for ``libsumo.start`` / ``traci.start``) that :class:`CoSimulation` uses."""
    args = [
        str(find_sumo(gui=config.gui)), "-c", str(scenario.files.cfg),
        "--step-length", f"{config.step_length:g}",
        "--seed", str(scenario.seed if seed is None else int(seed)),
        "--no-step-log", "true",
        "--duration-log.disable", "true",
        "--collision.action", config.collision_action,
        "--collision.check-junctions", "true" if config.check_junctions else "false",
        "--collision.mingap-factor", "0",  # a collision is physical contact, not a small gap
    ]  # fmt: skip
    if log_dir is not None:
        # SUMO's messages go into the log dir; its warnings (emergency braking of a planned ego,
        # collisions: those are events too) only into sumo-warnings.log, not onto the console
        log_dir = Path(log_dir)
        args += ["--message-log", str(log_dir / "sumo.log"),
                 "--error-log", str(log_dir / "sumo-warnings.log"), "--no-warnings", "true"]  # fmt: skip
    if config.ssm:
        if log_dir is None:
            raise ValueError("the SSM device writes into the log dir: give a log_dir with ssm=True")
        ttc, drac, pet = config.ssm_thresholds
        args += ["--device.ssm.explicit", ",".join(scenario.ego_ids),
                 "--device.ssm.measures", "TTC DRAC PET",
                 "--device.ssm.thresholds", f"{ttc:g} {drac:g} {pet:g}",
                 "--device.ssm.range", f"{config.ssm_range_m:g}",
                 "--device.ssm.trajectories", "false",
                 "--device.ssm.file", str(Path(log_dir) / SSM_FILE)]  # fmt: skip
    if config.fcd_output:
        args += ["--fcd-output", str(config.fcd_output)]
    if config.gui:
        args += ["--start", "true", "--quit-on-end", "true"]
    return args + list(config.extra_sumo_args)


_ACTIVE: CoSimulation | None = None


class CoSimulation:
    """One SUMO co-simulation of a :class:`Scenario` (see the module docstring).

    Parameters
    ----------
    scenario
        What to simulate (``make_scenario``).
    log_dir
        Where ``trajectories.csv``, ``events.csv``, ``run.json``, ``sumo.log`` and
        ``sumo-warnings.log`` go; None: no log files (SUMO's warnings then go to stderr).
    config
        Bridge settings.
    seed
        SUMO's random seed; default ``scenario.seed``.
    """

    def __init__(self, scenario: Scenario, log_dir: str | Path | None = None, config: BridgeConfig = BridgeConfig(), seed: int | None = None):
        global _ACTIVE
        if _ACTIVE is not None and not _ACTIVE.closed:
            raise RuntimeError(
                "another CoSimulation is running in this process and libsumo allows only one per "
                "process: close() it first, or run this one in a subprocess"
            )
        use_traci = config.gui or config.traci
        if config.gui:
            problem = display_problem()
            if problem is not None:
                raise NoDisplayError(f"sumo-gui needs a display: {problem}; run without the GUI (libsumo), or under xvfb-run")
        ls = _traci() if use_traci else _libsumo()
        if use_traci:
            if ls.isLoaded():
                raise RuntimeError("traci already has a simulation open in this process; close it first")
        elif ls.simulation.isLoaded():
            raise RuntimeError("libsumo already has a simulation loaded in this process (libsumo allows one); call libsumo.close() first")
        self.backend = "traci" if use_traci else "libsumo"
        self.scenario = scenario
        self.config = config
        self.seed = scenario.seed if seed is None else int(seed)
        self.dt = float(config.step_length)
        self.closed = False
        self.step_index = 0
        self.time = 0.0
        self._ls = ls
        self._c = ls.constants
        self._vars = (
            self._c.VAR_POSITION, self._c.VAR_SPEED, self._c.VAR_ANGLE, self._c.VAR_ACCELERATION,
            self._c.VAR_ROAD_ID, self._c.VAR_LANE_INDEX, self._c.VAR_LANEPOSITION, self._c.VAR_LANEPOSITION_LAT,
        )  # fmt: skip
        self._roles = {v.id: v.role for v in scenario.vehicles}
        self._egos = tuple(scenario.ego_ids)
        self._routes = {v.id: v.route for v in scenario.vehicles}
        self._dims: dict[str, tuple[float, float]] = {}  # id -> (length, width) [m]
        self._get_vars = itemgetter(*self._vars)  # a subscription result -> its values in _vars order
        self._static: dict[str, tuple[str, float, float, float]] = {}  # id -> (role, length / 2, length, width)
        self._order: tuple[str, ...] = ()  # subscribed ids in WorldState order, while the set stays the same
        self._plans: dict[str, Plan] = {}
        self._plans_lock = threading.Lock()  # apply() may run on another thread (a Zenoh callback)
        self._mode: dict[str, str] = {}  # ego -> "plan" | "sumo" (absent: not yet decided)
        self._applied: dict[str, TrajectoryPoint] = {}  # ego -> the plan point it was moved to this step
        self._last: dict[str, VehicleState] = {}
        self._history: dict[str, dict[int, TrajectoryPoint]] = {}  # ego -> step -> observed state, recent steps
        self._collision_pairs: set[tuple[str, str]] = set()
        self._rejecting: dict[str, str] = {}  # ego -> reason of the current streak of rejections
        self._unknown_plan_ids: set[str] = set()
        self._n = dict(plans_received=0, plans_rejected=0, plans_applied=0, fallback_steps=0,
                       collisions=0, teleports=0, departures=0, arrivals=0, collisions_ego_caused=0,
                       collisions_into_ego=0, collisions_other=0, plans_ignored=0,
                       plan_points_out_of_reach=0, plan_jump_max_m=0.0)  # fmt: skip
        self._limits: dict[str, TrackingLimits] = {}  # ego -> its plan-following limits (vType)
        self._tracking: set[str] = set()  # egos in a streak of plan points out of reach
        self.ego_driver = config.ego_driver
        self._fallback_by_ego = {e: 0 for e in self._egos}
        self._world = WorldState(config.world, 0, 0.0, self.dt, ())
        self._wall0 = _time.perf_counter()

        self.log_dir = Path(log_dir).resolve() if log_dir is not None else None
        self.sumo_args = sumo_command(scenario, self.log_dir, config, self.seed)
        self._log: RunLogWriter | None = None
        if self.log_dir is not None:
            self._log = RunLogWriter(self.log_dir, scenario.true_aggressiveness(), config.log_flush_every)
        try:
            ls.start(self.sumo_args)
        except Exception:
            if self._log is not None:
                self._log.close()
            raise
        _ACTIVE = self
        log.info("started %s (seed %d, %d vehicles, egos %s) log_dir=%s", scenario.name, self.seed, len(scenario.vehicles), list(self._egos), self.log_dir)
        self._update_meta("running")
        if self._log is not None:
            self._log.flush()

    # -- public API ----------------------------------------------------------------------------

    def observe(self) -> WorldState:
        """The WorldState of the current step (no simulation work; empty before the first step)."""
        return self._world

    def apply(self, plans: Mapping[str, Plan | None]) -> None:
        """Offer the latest plan per ego; None (or a missing ego) means no new plan.

        A malformed plan is rejected (counted, logged once per streak) and the ego keeps its
        previous plan until that goes stale. Never raises for bad plans.
        """
        with self._plans_lock:
            for ego, plan in plans.items():
                if plan is None:
                    continue
                if self.ego_driver == "sumo":  # the reference ego: SUMO drives, plans are not used
                    self._n["plans_ignored"] += 1
                    continue
                self._offer(ego, plan)

    def _offer(self, ego: str, plan: Plan) -> None:
        """Validate one plan and make it the ego's latest (caller holds the lock)."""
        if ego not in self._fallback_by_ego:
            self._n["plans_rejected"] += 1
            if ego not in self._unknown_plan_ids:
                self._unknown_plan_ids.add(ego)
                log.warning("%s: plan for a vehicle that is not an ego of %s; ignored", ego, self.scenario.name)
            return
        prev = self._plans.get(ego)
        try:
            problem = plan_problem(plan, ego, self.step_index)
            if problem is None and prev is not None and plan.step < prev.step:
                problem = f"older than the plan in use (step {prev.step})"  # out of order
        except Exception as exc:  # e.g. a trajectory that is not a sequence of points
            problem = f"unreadable plan ({type(exc).__name__}: {exc})"
        if problem is not None:
            self._n["plans_rejected"] += 1
            if self._rejecting.get(ego) != problem:
                log.warning("%s: rejected plan for step %s at step %d (%s); keeping the previous plan", ego, getattr(plan, "step", "?"), self.step_index, problem)
            self._rejecting[ego] = problem
            return
        self._rejecting.pop(ego, None)
        solver = getattr(plan, "solver", None)
        if getattr(solver, "fallback", False) and not (prev is not None and getattr(prev.solver, "fallback", False)):
            log.info("%s: planner sent a fallback plan at step %d (%s)", ego, plan.step, getattr(solver, "reason", None))
        self._plans[ego] = plan
        self._n["plans_received"] += 1

    def step(self) -> WorldState:
        """Drive the egos for one step, advance SUMO by ``dt`` and return the new WorldState."""
        if self.closed:
            raise RuntimeError("step() on a closed CoSimulation")
        ls = self._ls
        t_next = self.time + self.dt
        if self.ego_driver == "plan":
            for ego in self._egos:
                if ego in self._last:
                    self._control(ego, t_next)
        try:
            ls.simulationStep()
        except ls.FatalTraCIError as exc:
            raise SimulationError(f"SUMO stopped at t = {self.time:.1f} s: {' '.join(str(exc).split())}") from None
        self.step_index += 1
        self.time = ls.simulation.getTime()
        self._events_after_step()
        self._world = self._read_world()
        if self._log is not None:
            # refresh run.json's counters at a flush, at most once per wall-clock second
            if self._log.write_state(self._world) and _time.perf_counter() - self._meta_wall > 1.0:
                self._update_meta("running")
        return self._world

    @property
    def counters(self) -> BridgeCounters:
        return BridgeCounters(steps=self.step_index, sim_time=self.time, fallback_steps_by_ego=dict(self._fallback_by_ego), **self._n)

    @property
    def fallback_steps(self) -> int:
        return self._n["fallback_steps"]

    @property
    def plans_applied(self) -> int:
        return self._n["plans_applied"]

    @property
    def collisions(self) -> int:
        return self._n["collisions"]

    def ssm_file(self) -> Path | None:
        """SUMO's SSM output of this run (complete after ``close()``), None without ``ssm``."""
        return self.log_dir / SSM_FILE if self.config.ssm and self.log_dir is not None else None

    def close(self) -> None:
        """Stop SUMO and finish the logs. Idempotent; safe after errors."""
        global _ACTIVE
        if self.closed:
            return
        self.closed = True
        try:
            self._ls.close()
        except Exception as exc:  # a failed SUMO must still release the slot and the logs
            log.warning("libsumo.close() failed: %s", exc)
        finally:
            if _ACTIVE is self:
                _ACTIVE = None
            self._update_meta("closed")
            if self._log is not None:
                self._log.close()
            c = self.counters
            log.info("closed %s after %d steps (%.1f s): %d plan steps, %d fallback steps, %d collisions, %d teleports",
                     self.scenario.name, c.steps, c.sim_time, c.plans_applied, c.fallback_steps, c.collisions, c.teleports)  # fmt: skip

    def __enter__(self) -> CoSimulation:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- driving -------------------------------------------------------------------------------

    def _target(self, ego: str, t_next: float) -> tuple[TrajectoryPoint | None, str, tuple]:
        k = self.step_index
        with self._plans_lock:
            plan = self._plans.get(ego)
        if plan is None:
            return None, f"no plan for step {k}", ()
        if k - plan.step > self.config.staleness_limit_steps:
            return None, f"plan from step {plan.step} is stale at step {k}, limit {self.config.staleness_limit_steps} steps", ()
        traj = plan.trajectory
        if t_next < traj[0].t:
            # plan.dt longer than the step: the first point lies beyond t_next; start from the
            # ego's observed state at the plan's step (the state the plan answers)
            seen = self._history.get(ego, {}).get(plan.step)
            if seen is not None:
                traj = (seen,) + traj
        pt = point_at(traj, t_next)
        if pt is None:
            span = f"{plan.trajectory[0].t:.2f}..{plan.trajectory[-1].t:.2f} s"
            return None, f"plan from step {plan.step} covers {span}, not t={t_next:.2f} s", ()
        return pt, "", traj

    def _control(self, ego: str, t_next: float) -> None:
        ls = self._ls
        pt, reason, path = self._target(ego, t_next)
        if pt is not None and self.config.track_plans:
            pt = self._reachable(ego, pt, path)
        if pt is not None:
            try:
                if self._mode.get(ego) != "plan":
                    ls.vehicle.setSpeedMode(ego, SPEED_MODE_PLANNED)
                    ls.vehicle.setLaneChangeMode(ego, LANE_CHANGE_MODE_PLANNED)
                length = self._dims[ego][0]
                xf = pt.x + 0.5 * length * math.cos(pt.heading)
                yf = pt.y + 0.5 * length * math.sin(pt.heading)
                ls.vehicle.moveToXY(ego, "", -1, xf, yf, sumo_angle(pt.heading), KEEP_ROUTE_ANYWHERE)
                ls.vehicle.setSpeed(ego, pt.speed)
            except ls.TraCIException as exc:
                pt, reason = None, f"moveToXY failed at step {self.step_index}: {exc}"
        if pt is not None:
            self._applied[ego] = pt
            self._n["plans_applied"] += 1
            if self._mode.get(ego) != "plan":
                first = ego not in self._mode
                self._mode[ego] = "plan"
                msg = f"plans {'drive it from' if first else 'resumed at'} step {self.step_index}"
                log.info("%s: %s", ego, msg)
                self._event("resume", ego, msg)
            return
        self._n["fallback_steps"] += 1
        self._fallback_by_ego[ego] += 1
        if self._mode.get(ego) != "sumo":
            was_planned = self._mode.get(ego) == "plan"
            self._mode[ego] = "sumo"
            msg = f"fallback to SUMO driving ({reason})"
            (log.warning if was_planned else log.info)("%s: %s", ego, msg)
            self._event("fallback", ego, msg)
            self._hand_back_to_sumo(ego, was_planned)

    def _reachable(self, ego: str, pt: TrajectoryPoint, path: tuple) -> TrajectoryPoint:
        """``pt``, or where the car gets to following its plan's path when ``pt`` is out of its
        reach (``tracking.track_step``; counted, one log line per streak)."""
        limits = self._limits.get(ego)
        if limits is None:
            ls = self._ls
            limits = self._limits[ego] = TrackingLimits(accel=float(ls.vehicle.getAccel(ego)),
                                                        decel=float(ls.vehicle.getEmergencyDecel(ego)),
                                                        tol_m=self.config.plan_reach_tol_m)
        now = self._last[ego]
        out, err = track_step(now.x, now.y, now.speed, now.heading, now.accel, pt, path, self.dt, limits)
        if out is pt:
            self._tracking.discard(ego)
            return pt
        self._n["plan_points_out_of_reach"] += 1
        self._n["plan_jump_max_m"] = max(self._n["plan_jump_max_m"], err)
        if ego not in self._tracking:
            self._tracking.add(ego)
            with self._plans_lock:
                plan = self._plans.get(ego)
            log.info("%s: the plan's point for step %d (plan from step %s) is %.2f m from the car's reach; "
                     "following the plan's path within the car's limits", ego, self.step_index + 1,
                     getattr(plan, "step", "?"), err)
        return out

    def _hand_back_to_sumo(self, ego: str, was_planned: bool) -> None:
        """SUMO's safe driving: default modes, own speed, original route, back on the road."""
        ls = self._ls
        try:
            ls.vehicle.setSpeedMode(ego, SPEED_MODE_SUMO)
            ls.vehicle.setLaneChangeMode(ego, LANE_CHANGE_MODE_SUMO)
            ls.vehicle.setSpeed(ego, -1)
            if not was_planned:
                return
            final = self._routes[ego][-1]
            if ls.vehicle.getRoute(ego)[-1] != final:  # keepRoute=2 replaced the route
                ls.vehicle.changeTarget(ego, final)
            last = self._last.get(ego)
            if last is not None and (last.edge == "" or last.lane_index < 0):
                ls.vehicle.moveToXY(ego, "", -1, *self._front(last), sumo_angle(last.heading), KEEP_ROUTE_ON_ROUTE)
                log.warning("%s: off-road at (%.1f, %.1f); placed back onto its route", ego, last.x, last.y)
        except ls.TraCIException as exc:
            log.warning("%s: could not fully hand back to SUMO: %s", ego, exc)

    @staticmethod
    def _front(v: VehicleState) -> tuple[float, float]:
        return v.x + 0.5 * v.length * math.cos(v.heading), v.y + 0.5 * v.length * math.sin(v.heading)

    # -- reading -------------------------------------------------------------------------------

    def _event(self, kind: str, vehicle: str, detail: str) -> None:
        if self._log is not None:
            self._log.event(self.step_index, self.time, kind, vehicle, detail)

    def _events_after_step(self) -> None:
        ls = self._ls
        for vid in ls.simulation.getDepartedIDList():
            ls.vehicle.subscribe(vid, self._vars)
            length, width = ls.vehicle.getLength(vid), ls.vehicle.getWidth(vid)
            self._dims[vid] = (length, width)
            self._n["departures"] += 1
            role = self._roles.get(vid, ROLE_HUMAN)
            self._roles[vid] = role
            self._static[vid] = (role, 0.5 * length, length, width)
            if vid not in self._routes:
                self._routes[vid] = tuple(ls.vehicle.getRoute(vid))
            self._event("departure", vid, f"{role} on {ls.vehicle.getLaneID(vid)} at {ls.vehicle.getLanePosition(vid):.1f} m, {ls.vehicle.getSpeed(vid):.1f} m/s")
        for vid in ls.simulation.getArrivedIDList():
            self._n["arrivals"] += 1
            self._last.pop(vid, None)
            self._event("arrival", vid, "left the network")
            if vid in self._fallback_by_ego:
                log.info("%s: arrived at step %d", vid, self.step_index)
        for vid in ls.simulation.getStartingTeleportIDList():
            self._n["teleports"] += 1
            self._event("teleport", vid, "SUMO teleports it (jammed)")
            log.warning("%s: teleported by SUMO at step %d", vid, self.step_index)
        pairs = set()
        for col in ls.simulation.getCollisions():
            pair = tuple(sorted((col.collider, col.victim)))
            pairs.add(pair)
            if pair not in self._collision_pairs:
                self._collision(col)
        self._collision_pairs = pairs

    def _collision(self, col) -> None:
        """Count, attribute and log one new contact (``col``: a libsumo/traci ``Collision``)."""
        roles = self._roles
        c_role, v_role = roles.get(col.collider, ROLE_HUMAN), roles.get(col.victim, ROLE_HUMAN)
        who = _attribution(c_role, v_role)
        self._n["collisions"] += 1
        self._n[f"collisions_{who}"] += 1
        c_speed, v_speed = float(col.colliderSpeed), float(col.victimSpeed)
        detail = (f"{col.collider} hit {col.victim} ({col.type}) on {col.lane} at {col.pos:.1f} m; "
                  f"{who}, {c_role} {c_speed:.1f} m/s into {v_role} {v_speed:.1f} m/s")
        self._event("collision", col.collider, detail)
        if self._log is not None:
            self._log.collision(self.step_index, self.time, col.collider, col.victim, c_role, v_role, who,
                                str(col.type), str(col.lane), float(col.pos), c_speed, v_speed)
        log.warning("collision at step %d: %s", self.step_index, detail)

    def _read_world(self) -> WorldState:
        results = self._ls.vehicle.getAllSubscriptionResults()
        order = self._order
        if len(order) == len(results):
            try:  # the same vehicles as at the last step (the usual case): same order, no sort
                vehicles = self._vehicles(results, order)
            except _OrderChanged:
                order = None
        else:
            order = None
        if order is None:
            roles = self._roles
            self._order = order = tuple(sorted(results, key=lambda vid: (roles.get(vid, ROLE_HUMAN) != ROLE_EGO, len(vid), vid)))
            vehicles = self._vehicles(results, order)
        keep = self.config.staleness_limit_steps + 1
        egos = set()
        for i, v in enumerate(vehicles):  # egos sort first
            if v.role != ROLE_EGO:
                break
            egos.add(v.id)
            hist = self._history.setdefault(v.id, {})
            before = hist.get(self.step_index - 1)
            pt = self._applied.pop(v.id, None)
            if before is not None and pt is not None and self._mode.get(v.id) == "plan":
                # moveToXY'd to the plan's point: that point's speed is what the ego did (SUMO
                # keeps its old speed where the ego comes back onto a lane), and the executed
                # acceleration is the change of that speed (SUMO reports 0 there)
                v = dataclasses.replace(v, speed=pt.speed, accel=(pt.speed - before.speed) / self.dt)
                vehicles[i] = v
            self._last[v.id] = v
            hist[self.step_index] = TrajectoryPoint(self.time, v.x, v.y, v.speed, v.heading, v.accel)
            hist.pop(self.step_index - keep, None)
        if len(self._last) != len(egos):
            for ego in list(self._last):
                if ego not in egos:
                    del self._last[ego]
        return WorldState(self.config.world, self.step_index, self.time, self.dt, tuple(vehicles))

    def _vehicles(self, results: Mapping[str, Mapping[int, object]], order: tuple[str, ...]) -> list[VehicleState]:
        """The VehicleStates of ``results`` (libsumo's subscription results) in ``order``.

        Raises :class:`_OrderChanged` if an id of ``order`` has no result. Per vehicle: centre
        from front bumper, heading from SUMO's angle (the same arithmetic as
        :func:`heading_from_sumo`), off-road vehicles without lane data.
        """
        get, static, make = self._get_vars, self._static, _make_vehicle
        cos, sin, radians, remainder, pi = math.cos, math.sin, math.radians, math.remainder, math.pi
        vehicles = []
        append = vehicles.append
        for vid in order:
            r = results.get(vid)
            if r is None:
                raise _OrderChanged(vid)
            (xf, yf), speed, angle, accel, edge, lane_index, lane_pos, lateral = get(r)
            if xf == _INVALID and yf == _INVALID:  # off the network and not placed this step
                continue
            heading = remainder(_HALF_PI - radians(angle), _TWO_PI)
            if heading == -pi:
                heading = pi
            role, half, length, width = static[vid]
            if lane_index == _INVALID or lane_index < 0:  # off-road
                edge, lane_index, lane_pos, lateral = "", -1, 0.0, 0.0
            append(make(vid, role, xf - half * cos(heading), yf - half * sin(heading), speed, heading, accel,
                        edge, lane_index, lane_pos, lateral, length, width))  # fmt: skip
        return vehicles

    def _update_meta(self, status: str) -> None:
        self._meta_wall = _time.perf_counter()
        if self._log is None:
            return
        self._log.set_meta(
            {
                "schema": "riskgame.run/1",
                "status": status,
                "scenario": self.scenario.to_dict(),
                "seed": self.seed,
                "bridge": dataclasses.asdict(self.config) | {"extra_sumo_args": list(self.config.extra_sumo_args),
                                                             "ssm_thresholds": list(self.config.ssm_thresholds),
                                                             "backend": self.backend},
                "sumo_args": self.sumo_args,
                "true_aggressiveness": self.scenario.true_aggressiveness(),
                "counts": self.counters.to_dict(),
                "wall_s": round(_time.perf_counter() - self._wall0, 3),
            }
        )


# --------------------------------------------------------------------------------------------
# in-process loop


def run_loop(sim: CoSimulation, controller: Controller | None, steps: int) -> BridgeCounters:
    """Lock-step loop without Zenoh: observe -> controller -> apply -> step, ``steps`` times.

    ``controller(world_state) -> {ego_id: Plan | None}``. If it raises, that step gets no plans
    (the egos fall back); the error is logged (with traceback the first time) and the loop goes on.
    """
    errors = 0
    for _ in range(int(steps)):
        ws = sim.observe()
        if controller is not None:
            try:
                plans = controller(ws)
            except Exception:
                errors += 1
                if errors == 1:
                    log.exception("controller failed at step %d; its egos get no plan this step", ws.step)
                plans = {}
            if plans:
                sim.apply(plans)
        sim.step()
    if errors:
        log.error("controller failed at %d of %d steps", errors, steps)
    return sim.counters


@dataclass(frozen=True)
class RunResult:
    """What :func:`run_headless` did."""

    scenario: Scenario
    log_dir: Path
    counters: BridgeCounters
    wall_s: float  # [s]


def run_headless(
    scenario_name: str,
    steps: int | None = None,
    seed: int = 0,
    log_dir: str | Path | None = None,
    controller: Controller | None = None,
    *,
    scenario_params: Mapping[str, object] | None = None,
    config: BridgeConfig = BridgeConfig(),
) -> RunResult:
    """Build ``scenario_name`` for ``seed`` and run it headless for ``steps`` (default: its duration).

    The scenario's files and the run log go to ``log_dir`` (default: a fresh temporary folder).
    ``controller`` drives the egos (None: SUMO drives them throughout).
    """
    import tempfile

    if log_dir is None:
        log_dir = tempfile.mkdtemp(prefix=f"riskgame-run-{scenario_name}-s{seed}-")
    log_dir = Path(log_dir)
    scenario = make_scenario(scenario_name, seed, out_dir=log_dir, **dict(scenario_params or {}))
    n = scenario.steps if steps is None else int(steps)
    t0 = _time.perf_counter()
    with CoSimulation(scenario, log_dir, config) as sim:
        run_loop(sim, controller, n)
    return RunResult(scenario, log_dir.resolve(), sim.counters, _time.perf_counter() - t0)
