"""The planner service: one ego's planner on a Zenoh network (:class:`PlannerService`), or many
egos' from one state subscription (:class:`MultiPlannerService`, a pool of planning processes).
Either way each ego is one :class:`EgoEndpoint` with the keys, status and token below.

Subscribes to ``riskgame/<world>/state``, plans for its ego on every valid state, publishes
``riskgame.plan/1`` on ``riskgame/<world>/plan/<ego>`` (and, at a configured rate, the
cross-check ``riskgame.verify/1``, run by :mod:`riskgame.service.verify_worker` in a process of
its own), answers its status queryable and holds its liveliness token.

Every incoming state is decoded with the plausibility bounds of the planner's road
(``planner.plausibility``; reason ``implausible``) and validated beyond the codec: the right
world, steps increasing (a state at step 0 starts a new run; a state more than
``max_step_gap`` steps ahead is taken only once the next state follows it, reason
``step_jump``). Anything else is dropped and counted by reason; the service never stops for
bad input. A state without the ego before the ego has appeared in the run is expected (it has
not departed yet): one INFO line per run and the counter ``ego_absent``, not a rejection; an ego
that vanishes after it was seen is rejected as ``unknown_ego``. Planning
(``planner.loop.PlannerLoop``) runs on its own thread; the Zenoh callback only validates and
hands over the latest state (an older state still waiting is superseded and counted).
"""

from __future__ import annotations

import json
import logging
import multiprocessing
import os
import signal
import threading
import time
import traceback
from dataclasses import asdict, dataclass, field
from functools import partial

import numpy as np
import zenoh

from riskgame.models.json_file import write_json
from riskgame.models.road import RoadModel
from riskgame.models.scene import WorldState
from riskgame.planner.core import PlannerConfig, shield_settings
from riskgame.planner.estimates import FixedTheta, ThetaSource
from riskgame.planner.loop import PlannerLoop, StateRefused
from riskgame.planner.plausibility import StateLimits

from . import keys
from .codec import VerifyReport, decode_state, encode_plan, encode_verify
from .counters import RejectCounter
from .heap import freeze_heap
from .verify_worker import VerifyJob, VerifySettings, VerifyWorker, job_from_outcome
from .zenoh_session import (LivelinessWatch, declare_decoding_subscriber, declare_json_publisher, put_json,
                            status_queryable)

_LOG = logging.getLogger(__name__)


def _warm_up() -> float:
    """Load (or compile) every compiled kernel a plan uses, the solver's and CMetric's, before the
    service goes live: the first estimate of a human must not stall planning while numba compiles
    (measured: a live fuzz test waited more than 30 s for one plan in a fresh clone). Seconds taken."""
    from riskgame.models.cmetric import warm_up as warm_cmetric
    from riskgame.solvers.riccati import warm_up as warm_solvers

    return warm_solvers() + warm_cmetric()


@dataclass(frozen=True)
class ServiceConfig:
    """What one planner process serves."""

    world: str = "default"
    ego: str = "ego"
    verify_every: int = 0  # cross-check every k-th plan by an independent route (0: never)
    verify: VerifySettings = field(default_factory=VerifySettings)  # size limit, time budget, tolerances
    history_s: float = 5.0  # [s] of history kept per vehicle (the CMetric window)
    limits: StateLimits | None = None  # plausibility bounds of a state; None: from the road (StateLimits.for_road)
    max_step_gap: int = 10  # [steps] a state further ahead of the last is taken only once another follows it
    dump_games: str | None = None  # folder: every LQ game solved (its last approximation) as riskgame.lq_game/1


class EgoEndpoint:
    """One ego on the network: its admission of states, its plan and verify publishers, its
    status queryable and liveliness token, and its counters; the planning is elsewhere (a local
    :class:`PlannerLoop` in :class:`PlannerService`, a pool's in :class:`MultiPlannerService`).

    ``admit`` runs on the Zenoh callback thread, ``take`` and ``publish`` on the planning side;
    ``cond`` (shared by the egos of one service) guards the pending state and the counters.
    ``shared_rejects``: rejections counted before the state reached any ego (decoding), added to
    this ego's ``rejected`` in its status.
    """

    def __init__(self, session: zenoh.Session, config: ServiceConfig, planner: PlannerConfig, limits: StateLimits,
                 verifier: VerifyWorker | None = None, cond: threading.Condition | None = None,
                 shared_rejects: RejectCounter | None = None, role_config: dict | None = None):
        keys.validate_chunk("world", config.world)
        keys.validate_chunk("ego", config.ego)
        if config.max_step_gap < 1:
            raise ValueError(f"max_step_gap must be at least 1, got {config.max_step_gap}")
        self.config, self.planner, self.limits = config, planner, limits
        self.rejects = RejectCounter()
        self._shared_rejects = shared_rejects
        self._extra_config = role_config or {}
        self._cond = cond or threading.Condition()
        self._lock = self._cond
        self._pending: WorldState | None = None
        self._last_step: int | None = None
        self._jump: int | None = None  # a step far ahead of the last, not yet followed by another
        self._new_run = False
        self._ego_seen = False  # the ego was in a state of this run
        self._absent_logged = False  # the INFO line of an ego not yet in this run's world
        self._estimates_failing = False  # the last plan had human estimates that failed
        self._started = time.monotonic()
        self._solve_ms: list[float] = []
        self.counters = {"states": 0, "plans": 0, "fallback_plans": 0, "not_converged": 0,
                         "breakdown_shrinks": 0, "superseded": 0, "plan_failed": 0, "ego_absent": 0,
                         "estimate_failures": 0, "shield_interventions": 0, "shield_unresolved": 0}
        self._plan_failures = RejectCounter(logger=_LOG)  # rate-limited log of planning failures
        self._verifier = verifier
        w, e = config.world, config.ego
        self._session = session
        self._plan_pub = declare_json_publisher(session, keys.plan_key(w, e))
        self._verify_pub = declare_json_publisher(session, keys.verify_key(w, e))
        self._status = status_queryable(session, keys.planner_status_key(w, e), self.status)
        self._token = None

    def go_live(self) -> None:
        """Declare the liveliness token: from now on the bridge waits for this ego's plans."""
        w, e = self.config.world, self.config.ego
        self._token = self._session.liveliness().declare_token(keys.planner_alive_key(w, e))
        _LOG.info("planner for ego %s in world %s ready", e, w)

    def withdraw(self) -> None:
        """Undeclare the liveliness token (the bridge stops waiting for this ego)."""
        token, self._token = self._token, None
        if token is not None:
            try:
                token.undeclare()
            except zenoh.ZError:
                pass

    # ---------------------------------------------------------------------------- receiving
    def admit(self, state: WorldState, where: str) -> bool:
        """Check one decoded state for this ego and hold it as the pending one (True), or count
        why not (False). The caller notifies ``cond`` when True."""
        if state.world != self.config.world:
            self.rejects.reject("wrong_world", f"state for world {state.world!r}", key=where)
            return False
        with self._cond:
            # the order is checked before the ego's presence: a restarted bridge's step 0 comes
            # before its ego departs, and must still start the new run
            last, gap = self._last_step, self.config.max_step_gap
            if last is not None and state.step <= last:
                if state.step != 0:
                    self.rejects.reject("out_of_order", f"step {state.step} after step {last}", key=where)
                    return False
                _LOG.info("ego %s: state at step 0 after step %d: a new run, history and warm start reset",
                          self.config.ego, last)
                self._new_run = True  # the planning side resets its loop
                self._ego_seen = self._absent_logged = False
            elif last is not None and state.step > last + gap:
                jump = self._jump
                if not (jump is not None and jump < state.step <= jump + gap):
                    # one state far ahead would make every later state of the run out_of_order:
                    # it is taken only once the next state follows it
                    self._jump = state.step
                    self.rejects.reject("step_jump", f"step {state.step} is {state.step - last} steps after step "
                                        f"{last} (more than {gap}); taken once a state follows it", key=where)
                    return False
                _LOG.info("ego %s: steps resumed at %d after a gap from step %d", self.config.ego, state.step, last)
            self._jump = None
            self._last_step = state.step
            if not any(v.id == self.config.ego for v in state.vehicles):
                if self._ego_seen:  # it was there in this run and has gone
                    self.rejects.reject("unknown_ego", f"step {state.step}: ego {self.config.ego!r} not in the state",
                                        key=where)
                    return False
                self.counters["ego_absent"] += 1
                if not self._absent_logged:
                    self._absent_logged = True
                    _LOG.info("step %d: ego %r not in the world yet; planning starts when it appears",
                              state.step, self.config.ego)
                return False
            self._ego_seen = True
            if self._pending is not None:
                self.counters["superseded"] += 1
            self._pending = state
            self.counters["states"] += 1
            return True

    def take(self) -> tuple[WorldState, bool, bool] | None:
        """The pending state (and whether the loop must reset first, and whether this plan is to be
        cross-checked), or None; call with ``cond`` held."""
        state, self._pending = self._pending, None
        if state is None:
            return None
        new_run, self._new_run = self._new_run, False
        k = self.config.verify_every
        check = self._verifier is not None and (self.counters["plans"] + 1) % k == 0
        return state, new_run, check

    # ----------------------------------------------------------------------------- publishing
    def publish(self, result: EgoPlan) -> None:
        """Count and log one planning result and publish its plan (and hand over its check)."""
        if result.refused is not None:  # the admission checked both; counted like a rejection all the same
            self.rejects.reject(*result.refused)
            return
        if result.error is not None:
            kind, message, trace = result.error
            with self._lock:
                self.counters["plan_failed"] += 1
                first = self.counters["plan_failed"] == 1
            if first:
                _LOG.error("step %d: ego %s: planning failed, no plan sent (later failures: one line each, "
                           "rate-limited)\n%s", result.step, self.config.ego, trace.rstrip())
            self._plan_failures.reject(kind, f"step {result.step}: {message}")
            return
        failed = result.estimate_failures
        if bool(failed) != self._estimates_failing:  # one line per streak, not one per step
            self._estimates_failing = bool(failed)
            if failed:
                _LOG.warning("step %d: ego %s: %d human estimate(s) failed, neutral theta instead: %s", result.step,
                             self.config.ego, failed, result.estimate_why)
            else:
                _LOG.info("step %d: ego %s: human estimates recovered", result.step, self.config.ego)
        with self._lock:
            self.counters["estimate_failures"] += failed
            self.counters["plans"] += 1
            self.counters["fallback_plans"] += int(result.fallback)
            self.counters["not_converged"] += int(not result.converged and not result.fallback)
            self.counters["breakdown_shrinks"] += len(result.breakdown_clamped)
            if result.shield_rule is not None:
                self.counters["shield_interventions"] += 1
                self.counters["shield_unresolved"] += int(result.shield_unresolved)
            self._solve_ms.append(result.solve_ms)
            del self._solve_ms[:-1000]
        put_json(self._plan_pub, None, result.payload)
        if result.fallback:
            _LOG.warning("step %d: fallback plan for %s (%s)", result.step, self.config.ego, result.reason)
        elif result.breakdown_clamped:
            _LOG.info("step %d: ego %s: breakdown, theta shrunk for %s", result.step, self.config.ego,
                      ", ".join(result.breakdown_clamped))
        if result.shield_rule is not None:
            _LOG.debug("step %d: ego %s: shield %s", result.step, self.config.ego, result.shield_rule)
        if result.checked and self._verifier is not None:
            if result.job is None:
                self._verifier.skip(self.config.world, self.config.ego, result.step, "no game solved (fallback plan)")
            else:
                self._verifier.submit(result.job)  # never waits for the check

    def publish_verify(self, report: VerifyReport) -> None:
        put_json(self._verify_pub, None, encode_verify(report))

    # ------------------------------------------------------------------------------- status
    def status(self) -> dict:
        with self._lock:
            counters = dict(self.counters)
            ms = np.array(self._solve_ms) if self._solve_ms else np.zeros(1)
        rejected = self.rejects.snapshot()
        if self._shared_rejects is not None:
            for reason, n in self._shared_rejects.snapshot().items():
                rejected[reason] = rejected.get(reason, 0) + n
        counters["rejected"] = rejected
        if self._verifier is not None:
            counters.update({f"verify_{k}": v for k, v in self._verifier.counts().items()})
            last = self._verifier.latest()
            counters["verify_latest"] = None if last is None else json.loads(encode_verify(last))
        counters["solve_ms_median"] = float(np.median(ms))
        counters["solve_ms_p99"] = float(np.percentile(ms, 99))
        cfg = asdict(self.config)
        cfg["limits"] = asdict(self.limits)  # the bounds in force (from the road unless configured)
        cfg["planner"] = {"horizon": self.planner.horizon, "dt": self.planner.dt,
                          "max_humans": self.planner.max_humans, "radius_m": self.planner.radius_m,
                          "theta_ego": self.planner.theta_ego, "target_lane": self.planner.target_lane,
                          "shield": asdict(shield_settings(self.planner)[0])}
        cfg.update(self._extra_config)
        return {"role": "planner", "world": self.config.world, "id": self.config.ego,
                "uptime_s": time.monotonic() - self._started, "config": cfg, "counters": counters}

    def close(self) -> None:
        self.withdraw()
        for ent in (self._status, self._plan_pub, self._verify_pub):
            try:
                ent.undeclare()
            except zenoh.ZError:
                pass
        self.rejects.flush()


@dataclass(frozen=True)
class EgoPlan:
    """One ego's planning result for one state, from the planning side (a thread or a pool process:
    picklable) to the ego's :class:`EgoEndpoint`. Exactly one of: ``payload`` (a plan),
    ``refused`` (reason, detail), ``error`` (exception type, message, traceback text)."""

    ego: str
    step: int
    payload: bytes | None = None  # riskgame.plan/1
    fallback: bool = False
    converged: bool = False
    breakdown_clamped: tuple[str, ...] = ()
    solve_ms: float = 0.0  # [ms] the solver's own time
    reason: str | None = None  # of a fallback plan
    estimate_failures: int = 0  # humans given the neutral theta for a failure
    estimate_why: str = ""  # the first such failure's class
    checked: bool = False  # this plan is one to cross-check (``job`` None: no game was solved)
    job: VerifyJob | None = None
    refused: tuple[str, str] | None = None
    error: tuple[str, str, str] | None = None
    shield_rule: str | None = None  # the RSS shield's rule when it intervened
    shield_unresolved: bool = False


def dump_game(folder: str, world: str, ego: str, step: int, out) -> None:
    """Write the LQ game the plan came from (the iterative solve's last approximation, the thetas
    it played) to ``folder/<world>-<ego>-<step>.json`` as ``riskgame.lq_game/1``, readable by
    ``riskgame solve`` and ``riskgame verify``."""
    from pathlib import Path

    from riskgame.solvers.game_io import game_to_dict

    game = None if out.result is None else out.result.lq_game
    if game is None:
        return
    write_json(Path(folder) / f"{world}-{ego}-{step:06d}.json", game_to_dict(game))


def plan_for(loop: PlannerLoop, world: str, state: WorldState, reset: bool, check: bool,
             dump_games: str | None = None, keep: list | None = None) -> EgoPlan:
    """Step ``loop`` on ``state`` (after a reset if ``reset``) and encode its plan; never raises
    for one state the loop cannot plan for. ``dump_games``: a folder for the game solved
    (:func:`dump_game`). ``keep``: a list the plan's outcome is appended to, for the caller to
    drop once the plan is out (freeing the solve's arrays and objects takes 0.1-0.2 ms with 3-6
    humans, which need not stand between a plan and its publication)."""
    ego = loop.ego_id
    try:
        if reset:
            loop.reset()
        failures = loop.counters.estimate_failures
        try:
            out = loop.step(state)
        except StateRefused as err:
            return EgoPlan(ego, state.step, refused=(err.reason, err.detail))
        if keep is not None:
            keep.append(out)
        s = out.plan.solver
        if dump_games is not None:
            dump_game(dump_games, world, ego, state.step, out)
        failed = loop.counters.estimate_failures - failures
        why = ""
        if failed:
            why = next((e.cls for e in loop.estimates.values() if e.cls.startswith("neutral (") and
                        "history" not in e.cls), "")
        job = job_from_outcome(world, ego, state.step, out) if check else None
        sh = out.plan.shield
        intervened = sh is not None and sh.intervened
        return EgoPlan(ego, state.step, encode_plan(out.plan), bool(s.fallback), bool(s.converged),
                       tuple(s.breakdown_clamped), float(s.solve_ms), s.reason, failed, why, check, job,
                       shield_rule=sh.rule if intervened else None,
                       shield_unresolved=bool(intervened and sh.unresolved))
    except Exception as exc:  # one state the planner cannot plan for must not end the service
        return EgoPlan(ego, state.step, error=(type(exc).__name__, str(exc), traceback.format_exc()))


class PlannerService(EgoEndpoint):
    """Plans for one ego. Use as a context manager; ``run(stop)`` blocks until ``stop`` is set."""

    def __init__(self, session: zenoh.Session, config: ServiceConfig, road: RoadModel,
                 planner: PlannerConfig = PlannerConfig(), theta_source: ThetaSource = FixedTheta()):
        keys.validate_chunk("world", config.world)
        keys.validate_chunk("ego", config.ego)
        self.road, self.theta_source = road, theta_source
        self.loop = PlannerLoop(config.ego, road, planner, theta_source, history_s=config.history_s,
                                limits=config.limits)
        verifier = VerifyWorker(config.verify, self.publish_verify) if config.verify_every > 0 else None
        super().__init__(session, config, planner, self.loop.limits, verifier)
        self._sub = declare_decoding_subscriber(session, keys.state_key(config.world),
                                                partial(decode_state, limits=self.loop.limits), self._on_state,
                                                self.rejects)
        _LOG.info("compiled kernels loaded in %.2f s", _warm_up())
        freeze_heap()  # no full collection of the start-up's objects in the middle of a plan
        self.go_live()

    def _on_state(self, state: WorldState, sample) -> None:
        if self.admit(state, str(sample.key_expr)):
            with self._cond:
                self._cond.notify()

    def run(self, stop: threading.Event) -> None:
        """Plan for each handed-over state until ``stop`` is set."""
        while not stop.is_set():
            with self._cond:
                if self._pending is None:
                    self._cond.wait(timeout=0.1)
                taken = self.take()
            if taken is not None:
                self.plan_once(*taken)

    def plan_once(self, state: WorldState, reset: bool = False, check: bool | None = None) -> None:
        """Plan for one state and publish the plan (and, at the configured rate, its check)."""
        with self._lock:
            reset = reset or self._new_run
            self._new_run = False
            if check is None:
                check = self._verifier is not None and (self.counters["plans"] + 1) % self.config.verify_every == 0
        outcome: list = []
        self.publish(plan_for(self.loop, self.config.world, state, reset, check, self.config.dump_games, outcome))
        del outcome[:]  # freed once the plan is out
        self.loop.finish()  # the next plan's bookkeeping, once this one is out

    def close(self) -> None:
        if self._verifier is not None:  # first: a cancelled check is still published
            self._verifier.close()
        self.withdraw()
        try:
            self._sub.undeclare()
        except zenoh.ZError:
            pass
        super().close()

    def __enter__(self) -> PlannerService:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# ------------------------------------------------------------------------------ many egos
@dataclass(frozen=True)
class MultiServiceConfig:
    """What one multi-ego planner process serves (each ego as :class:`ServiceConfig` says)."""

    world: str = "default"
    egos: tuple[str, ...] = ()  # served from the start
    all_egos: bool = False  # also every ego (role "ego") that appears in a state, unless another planner serves it
    workers: int = 0  # planning processes, each owning some egos' loops; 0: one per core (at most one per ego given)
    threads: bool = False  # plan in this process, one thread per ego, instead (the GIL serializes most of it)
    verify_every: int = 0  # cross-check every k-th plan of each ego independently (0: never); one check at a time
    verify: VerifySettings = field(default_factory=VerifySettings)
    history_s: float = 5.0  # [s] of history kept per vehicle (the CMetric window)
    limits: StateLimits | None = None  # plausibility bounds; None: from the road
    max_step_gap: int = 10  # [steps] see ServiceConfig
    ready_timeout_s: float = 300.0  # [s] wait this long for the pool's processes to load the kernels

    def __post_init__(self):
        if not self.egos and not self.all_egos:
            raise ValueError("a multi-ego service needs egos or all_egos")
        if len(set(self.egos)) != len(self.egos):
            raise ValueError(f"egos given twice: {', '.join(sorted(e for e in self.egos if self.egos.count(e) > 1))}")
        if self.workers < 0 or self.verify_every < 0:
            raise ValueError("workers and verify_every must be >= 0")

    def for_ego(self, ego: str) -> ServiceConfig:
        return ServiceConfig(world=self.world, ego=ego, verify_every=self.verify_every, verify=self.verify,
                             history_s=self.history_s, limits=self.limits, max_step_gap=self.max_step_gap)


def _pool_main(conn, road, planner, make_theta, history_s, limits, world) -> None:
    """A pool process: loads the kernels, then for each ``(state, [(ego, reset, check), ...])``
    steps those egos' loops in order, sending one :class:`EgoPlan` each and then ``None``."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides when the pool stops
    warm = _warm_up()
    freeze_heap()  # no full collection of the start-up's objects in the middle of a plan
    conn.send(warm)
    loops: dict[str, PlannerLoop] = {}
    theta = make_theta()
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):  # the parent has gone
            return
        if msg is None:
            return
        state, items = msg
        outcomes: list = []  # freed once the plans are out
        for ego, reset, check in items:
            loop = loops.get(ego)
            if loop is None:
                loop = loops[ego] = PlannerLoop(ego, road, planner, theta, history_s=history_s, limits=limits)
            conn.send(plan_for(loop, world, state, reset, check, keep=outcomes))
        conn.send(None)
        del outcomes[:]
        for ego, _, _ in items:  # the next plans' bookkeeping, once these are out
            loops[ego].finish()


class _ProcessPlanner:
    """A pool process (``_pool_main``) owning the loops of the egos sent to it."""

    def __init__(self, name: str, road, planner, make_theta, history_s, limits, world):
        ctx = multiprocessing.get_context("spawn")  # no fork of a process with zenoh's threads
        self.name = name
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_pool_main, name=name, daemon=True,
                                 args=(child, road, planner, make_theta, history_s, limits, world))
        self._proc.start()
        child.close()

    def wait_ready(self, timeout: float) -> float:
        """Seconds the process took to load the kernels; RuntimeError if it did not within ``timeout``."""
        if not self._conn.poll(timeout):
            raise RuntimeError(f"planning process {self.name} not ready after {timeout:.0f} s")
        return self._conn.recv()

    def plan(self, state: WorldState, items: list[tuple[str, bool, bool]]):
        """Yield the :class:`EgoPlan` of each item as the process sends it (EOFError: it died)."""
        self._conn.send((state, items))
        while (result := self._conn.recv()) is not None:
            yield result

    def describe_exit(self) -> str:
        self._proc.join(1.0)
        return f"exit code {self._proc.exitcode}" if self._proc.exitcode is not None else "not responding"

    def close(self, timeout: float = 5.0) -> None:
        try:
            self._conn.send(None)
        except (OSError, ValueError):
            pass
        self._proc.join(timeout)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(timeout)
        self._conn.close()


class _ThreadPlanner:
    """Plans in the calling thread (``MultiServiceConfig.threads``): one per ego."""

    name = "thread"

    def __init__(self, road, planner, theta, history_s, limits, world):
        self._args = (road, planner, theta, history_s, limits)
        self._world = world
        self._loops: dict[str, PlannerLoop] = {}

    def wait_ready(self, timeout: float) -> float:
        return 0.0

    def plan(self, state: WorldState, items: list[tuple[str, bool, bool]]):
        road, planner, theta, history_s, limits = self._args
        for ego, reset, check in items:
            loop = self._loops.get(ego)
            if loop is None:
                loop = self._loops[ego] = PlannerLoop(ego, road, planner, theta, history_s=history_s, limits=limits)
            outcome: list = []
            yield plan_for(loop, self._world, state, reset, check, keep=outcome)
            del outcome[:]  # once the caller has published this plan
            loop.finish()

    def describe_exit(self) -> str:
        return "planning thread failed"

    def close(self, timeout: float = 5.0) -> None:
        pass


class MultiPlannerService:
    """Plans for many egos from one state subscription. Use as a context manager;
    ``run(stop)`` blocks until ``stop`` is set.

    Each ego has its own :class:`EgoEndpoint` (admission, plan and verify keys, status
    queryable, liveliness token: the same keys and payloads as one :class:`PlannerService` per
    ego) and its own :class:`PlannerLoop`, owned by one pool process (``workers`` of them, egos
    assigned round-robin, a discovered ego to the least loaded); each pool process plans its
    egos one after the other for each state, fed the decoded state by a dispatcher thread, which
    publishes each ego's plan as it comes back. A pool process that dies withdraws its egos'
    liveliness tokens (the bridge then stops waiting for them: SUMO drives them) with one ERROR
    line; the other egos go on.

    ``make_theta``: a picklable callable giving the theta source (each pool process makes its own).
    With ``all_egos``, an ego that appears in a state (role ``"ego"``) is served from then on,
    unless another planner already holds its liveliness token: then one INFO line, and it is
    left to that planner for the rest of this service's life.
    """

    def __init__(self, session: zenoh.Session, config: MultiServiceConfig, road: RoadModel,
                 planner: PlannerConfig = PlannerConfig(), make_theta=FixedTheta):
        keys.validate_chunk("world", config.world)
        for ego in config.egos:
            keys.validate_chunk("ego", ego)
        self.config, self.road, self.planner = config, road, planner
        self.limits = StateLimits.for_road(road) if config.limits is None else config.limits
        self._session = session
        self._cond = threading.Condition()
        self.rejects = RejectCounter()  # decoding: before a state reaches any ego
        self._stopping = threading.Event()
        self._endpoints: dict[str, EgoEndpoint] = {}
        self._assigned: dict[int, list[str]] = {}  # planner index -> its egos, in planning order
        self._skipped: set[str] = set()
        self._dead: set[str] = set()
        self._verifier = VerifyWorker(config.verify, self._publish_verify) if config.verify_every > 0 else None
        n = config.workers or (os.cpu_count() or 1)
        if config.egos and not config.all_egos:
            n = min(n, len(config.egos))
        args = (road, planner, make_theta, config.history_s, self.limits, config.world)
        self.mode = "threads" if config.threads else "processes"
        if config.threads:
            _LOG.info("compiled kernels loaded in %.2f s", _warm_up())
            self._theta = make_theta()
            freeze_heap()  # no full collection of the start-up's objects in the middle of a plan
            self._planners: list = []
        else:
            self._planners = [_ProcessPlanner(f"riskgame-plan-{k}", *args) for k in range(n)]
            try:
                ready = [p.wait_ready(config.ready_timeout_s) for p in self._planners]
            except Exception:
                self._close_planners()
                raise
            _LOG.info("%d planning processes ready (compiled kernels loaded in %.2f s at most)", n, max(ready))
        self._threads: list[threading.Thread] = []
        for k in range(len(self._planners)):
            self._assigned[k] = []
            self._start_dispatcher(k)
        self._watch = LivelinessWatch(session, keys.planner_alive_wildcard(config.world)) if config.all_egos else None
        self._discovered: list[tuple[str, int]] = []  # egos found in a state (at that step), to declare
        self._admit_lock = threading.Lock()  # one state handed to the egos at a time
        self._latest: tuple[WorldState, str] | None = None  # the last state of this world, and its key
        # subscribed before any token is declared: a bridge that sees a token may publish at once
        self._sub = declare_decoding_subscriber(session, keys.state_key(config.world),
                                                partial(decode_state, limits=self.limits), self._on_state,
                                                self.rejects)
        for ego in config.egos:
            self._add_ego(ego)
        _LOG.info("multi-ego planner in world %s: %s, %s%s", config.world, ", ".join(config.egos) or "no ego yet",
                  f"{len(self._planners)} planning processes" if not config.threads else "one thread per ego",
                  "; also every ego that appears" if config.all_egos else "")

    # --------------------------------------------------------------------------------- egos
    @property
    def planners(self) -> int:
        """Planning processes (or, with ``threads``, planning threads)."""
        return len(self._planners)

    @property
    def egos(self) -> list[str]:
        """The egos this service plans for now."""
        with self._cond:
            return [e for e in self._endpoints if e not in self._dead]

    def _add_ego(self, ego: str) -> EgoEndpoint:
        """Declare the ego's endpoint, give it to a planner, hand it the latest state and make it live."""
        ep = EgoEndpoint(self._session, self.config.for_ego(ego), self.planner, self.limits, self._verifier,
                         self._cond, self.rejects,
                         role_config={"service": {"mode": self.mode, "planners": max(1, len(self._planners))}})
        thread = None
        if self.config.threads:
            thread = _ThreadPlanner(self.road, self.planner, self._theta, self.config.history_s, self.limits,
                                    self.config.world)
        with self._admit_lock:  # no state is handed out meanwhile: the ego gets each state once
            with self._cond:
                if thread is not None:
                    k = len(self._planners)
                    self._planners.append(thread)
                    self._assigned[k] = [ego]
                    self._start_dispatcher(k)
                else:
                    k = min(self._assigned, key=lambda i: (len(self._assigned[i]), i))
                    self._assigned[k].append(ego)
                self._endpoints[ego] = ep
            if self._latest is not None and ep.admit(*self._latest):
                with self._cond:
                    self._cond.notify_all()
        ep.go_live()
        return ep

    def _start_dispatcher(self, k: int) -> None:
        t = threading.Thread(target=self._dispatch, args=(k,), name=f"riskgame-dispatch-{k}", daemon=True)
        self._threads.append(t)
        t.start()

    # ---------------------------------------------------------------------------- receiving
    def _on_state(self, state: WorldState, sample) -> None:
        where = str(sample.key_expr)
        if self._watch is not None and state.world == self.config.world:
            new = [v.id for v in state.vehicles
                   if v.role == "ego" and v.id not in self._endpoints and v.id not in self._skipped]
            for ego in new:
                if not keys.is_valid_chunk(ego):
                    continue  # the codec refuses such ids already
                self._skipped.add(ego)  # decided once: served below, or left to the holder of its token
                if keys.planner_alive_key(self.config.world, ego) in self._watch.alive:
                    _LOG.info("ego %s: another planner holds %s; not served here", ego,
                              keys.planner_alive_key(self.config.world, ego))
                    continue
                with self._cond:
                    self._discovered.append((ego, state.step))
                    self._cond.notify_all()  # declared by the run thread (not on a zenoh callback)
        admitted = False
        with self._admit_lock:
            if state.world == self.config.world:
                self._latest = (state, where)
            for ep in list(self._endpoints.values()):
                admitted |= ep.admit(state, where)
        if admitted:
            with self._cond:
                self._cond.notify_all()

    # ----------------------------------------------------------------------------- planning
    def _dispatch(self, k: int) -> None:
        """Hand each pending state of planner ``k``'s egos to it and publish what comes back."""
        planner = self._planners[k]
        while not self._stopping.is_set():
            with self._cond:
                taken = [(ego, t) for ego in self._assigned[k] if ego not in self._dead
                         and (t := self._endpoints[ego].take()) is not None]
                if not taken:
                    self._cond.wait(timeout=0.1)
                    continue
            groups: dict[int, tuple[WorldState, list]] = {}
            for ego, (state, reset, check) in taken:
                groups.setdefault(state.step, (state, []))[1].append((ego, reset, check))
            try:
                for step in sorted(groups):
                    state, items = groups[step]
                    for result in planner.plan(state, items):
                        self._endpoints[result.ego].publish(result)
            except (EOFError, OSError, BrokenPipeError) as exc:
                if self._stopping.is_set():
                    return
                with self._cond:
                    lost = [e for e in self._assigned[k] if e not in self._dead]
                    self._dead.update(lost)
                for ego in lost:
                    self._endpoints[ego].withdraw()
                _LOG.error("planning process %s died (%s: %s); egos %s no longer planned here, their liveliness "
                           "tokens withdrawn", planner.name, type(exc).__name__, planner.describe_exit(),
                           ", ".join(lost))
                return

    def run(self, stop: threading.Event) -> None:
        """Serve until ``stop`` is set (the pool plans; this thread declares discovered egos)."""
        while not stop.is_set():
            with self._cond:
                if not self._discovered:
                    self._cond.wait(timeout=0.1)
                found, self._discovered = self._discovered, []
            for ego, step in found:
                _LOG.info("ego %s appeared at step %d: planning for it here", ego, step)
                self._add_ego(ego)

    def _publish_verify(self, report: VerifyReport) -> None:
        ep = self._endpoints.get(report.ego)
        if ep is not None:
            ep.publish_verify(report)

    # ------------------------------------------------------------------------------- status
    def status(self) -> dict[str, dict]:
        """Each ego's ``riskgame.status/1`` fields (as its queryable answers)."""
        return {ego: ep.status() for ego, ep in list(self._endpoints.items())}

    def _close_planners(self) -> None:
        for p in self._planners:
            p.close()

    def close(self) -> None:
        self._stopping.set()
        if self._verifier is not None:  # first: a cancelled check is still published
            self._verifier.close()
        for ep in list(self._endpoints.values()):
            ep.withdraw()
        for ent in (self._sub,):
            try:
                ent.undeclare()
            except zenoh.ZError:
                pass
        if self._watch is not None:
            self._watch.close()
        with self._cond:
            self._cond.notify_all()
        for t in self._threads:
            t.join(timeout=10)
        self._close_planners()
        for ep in list(self._endpoints.values()):
            ep.close()
        self.rejects.flush()

    def __enter__(self) -> MultiPlannerService:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
