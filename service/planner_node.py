"""The planner service: one ego's planner on a Zenoh network.

Subscribes to ``riskgame/<world>/state``, plans for its ego on every valid state, publishes
``riskgame.plan/1`` on ``riskgame/<world>/plan/<ego>`` (and, at a configured rate, the CasADi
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
import threading
import time
from dataclasses import asdict, dataclass, field
from functools import partial

import numpy as np
import zenoh

from riskgame.models.road import RoadModel
from riskgame.models.scene import WorldState
from riskgame.planner.core import PlannerConfig, shield_settings
from riskgame.planner.estimates import FixedTheta, ThetaSource
from riskgame.planner.loop import PlannerLoop, StateRefused
from riskgame.planner.plausibility import StateLimits

from . import keys
from .codec import VerifyReport, decode_state, encode_plan, encode_verify
from .counters import RejectCounter
from .verify_worker import VerifySettings, VerifyWorker, job_from_outcome
from .zenoh_session import declare_decoding_subscriber, declare_json_publisher, put_json, status_queryable

_LOG = logging.getLogger("riskgame.planner")


@dataclass(frozen=True)
class ServiceConfig:
    """What one planner process serves."""

    world: str = "default"
    ego: str = "ego"
    verify_every: int = 0  # cross-check every k-th plan with CasADi (0: never)
    verify: VerifySettings = field(default_factory=VerifySettings)  # size limit, time budget, tolerances
    history_s: float = 5.0  # [s] of history kept per vehicle (the CMetric window)
    limits: StateLimits | None = None  # plausibility bounds of a state; None: from the road (StateLimits.for_road)
    max_step_gap: int = 10  # [steps] a state further ahead of the last is taken only once another follows it


class PlannerService:
    """Plans for one ego. Use as a context manager; ``run(stop)`` blocks until ``stop`` is set."""

    def __init__(self, session: zenoh.Session, config: ServiceConfig, road: RoadModel,
                 planner: PlannerConfig = PlannerConfig(), theta_source: ThetaSource = FixedTheta()):
        keys.validate_chunk("world", config.world)
        keys.validate_chunk("ego", config.ego)
        if config.max_step_gap < 1:
            raise ValueError(f"max_step_gap must be at least 1, got {config.max_step_gap}")
        self.config, self.road, self.planner, self.theta_source = config, road, planner, theta_source
        self.rejects = RejectCounter()
        self._lock = threading.Lock()
        self._cond = threading.Condition(self._lock)
        self._pending: WorldState | None = None
        self._last_step: int | None = None
        self._jump: int | None = None  # a step far ahead of the last, not yet followed by another
        self.loop = PlannerLoop(config.ego, road, planner, theta_source, history_s=config.history_s,
                                limits=config.limits)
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
        w, e = config.world, config.ego
        self._session = session
        self._plan_pub = declare_json_publisher(session, keys.plan_key(w, e))
        self._verify_pub = declare_json_publisher(session, keys.verify_key(w, e))
        self._verifier = VerifyWorker(config.verify, self._publish_verify) if config.verify_every > 0 else None
        self._sub = declare_decoding_subscriber(session, keys.state_key(w),
                                                partial(decode_state, limits=self.loop.limits), self._on_state,
                                                self.rejects)
        self._status = status_queryable(session, keys.planner_status_key(w, e), self.status)
        from riskgame.solvers.riccati import warm_up
        _LOG.info("compiled kernels loaded in %.2f s", warm_up())
        self._token = session.liveliness().declare_token(keys.planner_alive_key(w, e))
        _LOG.info("planner for ego %s in world %s ready", e, w)

    # ---------------------------------------------------------------------------- receiving
    def _on_state(self, state: WorldState, sample) -> None:
        where = str(sample.key_expr)
        if state.world != self.config.world:
            self.rejects.reject("wrong_world", f"state for world {state.world!r}", key=where)
            return
        with self._cond:
            # the order is checked before the ego's presence: a restarted bridge's step 0 comes
            # before its ego departs, and must still start the new run
            last, gap = self._last_step, self.config.max_step_gap
            if last is not None and state.step <= last:
                if state.step != 0:
                    self.rejects.reject("out_of_order", f"step {state.step} after step {last}", key=where)
                    return
                _LOG.info("state at step 0 after step %d: a new run, history and warm start reset", last)
                self._new_run = True  # the planning thread resets its loop
                self._ego_seen = self._absent_logged = False
            elif last is not None and state.step > last + gap:
                jump = self._jump
                if not (jump is not None and jump < state.step <= jump + gap):
                    # one state far ahead would make every later state of the run out_of_order:
                    # it is taken only once the next state follows it
                    self._jump = state.step
                    self.rejects.reject("step_jump", f"step {state.step} is {state.step - last} steps after step "
                                        f"{last} (more than {gap}); taken once a state follows it", key=where)
                    return
                _LOG.info("steps resumed at %d after a gap from step %d", state.step, last)
            self._jump = None
            self._last_step = state.step
            if not self.loop.has_ego(state):
                if self._ego_seen:  # it was there in this run and has gone
                    self.rejects.reject("unknown_ego", f"step {state.step}: ego {self.config.ego!r} not in the state",
                                        key=where)
                    return
                self.counters["ego_absent"] += 1
                if not self._absent_logged:
                    self._absent_logged = True
                    _LOG.info("step %d: ego %r not in the world yet; planning starts when it appears",
                              state.step, self.config.ego)
                return
            self._ego_seen = True
            if self._pending is not None:
                self.counters["superseded"] += 1
            self._pending = state
            self.counters["states"] += 1
            self._cond.notify()

    # ----------------------------------------------------------------------------- planning
    def run(self, stop: threading.Event) -> None:
        """Plan for each handed-over state until ``stop`` is set."""
        while not stop.is_set():
            with self._cond:
                if self._pending is None:
                    self._cond.wait(timeout=0.1)
                state, self._pending = self._pending, None
            if state is not None:
                try:
                    self.plan_once(state)
                except Exception as exc:  # one state the planner cannot plan for must not end the service
                    with self._lock:
                        self.counters["plan_failed"] += 1
                        first = self.counters["plan_failed"] == 1
                    if first:
                        _LOG.exception("step %d: planning failed, no plan sent (later failures: one line each, "
                                       "rate-limited)", state.step)
                    self._plan_failures.reject(type(exc).__name__, f"step {state.step}: {exc}")

    def plan_once(self, state: WorldState) -> None:
        """Plan for one state and publish the plan (and, at the configured rate, its check)."""
        with self._lock:
            new_run, self._new_run = self._new_run, False
        if new_run:
            self.loop.reset()
        failures = self.loop.counters.estimate_failures
        try:
            out = self.loop.step(state)
        except StateRefused as err:  # the callback checked both; counted like a rejection all the same
            self.rejects.reject(err.reason, err.detail)
            return
        plan = out.plan
        s = plan.solver
        failed = self.loop.counters.estimate_failures - failures
        with self._lock:
            self.counters["estimate_failures"] += failed
        if bool(failed) != self._estimates_failing:  # one line per streak, not one per step
            self._estimates_failing = bool(failed)
            if failed:
                why = next((e.cls for e in self.loop.estimates.values() if e.cls.startswith("neutral (") and
                            "history" not in e.cls), "")
                _LOG.warning("step %d: %d human estimate(s) failed, neutral theta instead: %s", state.step, failed, why)
            else:
                _LOG.info("step %d: human estimates recovered", state.step)
        payload = encode_plan(plan)
        with self._lock:
            self.counters["plans"] += 1
            self.counters["fallback_plans"] += int(s.fallback)
            self.counters["not_converged"] += int(not s.converged and not s.fallback)
            self.counters["breakdown_shrinks"] += len(s.breakdown_clamped)
            if plan.shield is not None and plan.shield.intervened:
                self.counters["shield_interventions"] += 1
                self.counters["shield_unresolved"] += int(plan.shield.unresolved)
            self._solve_ms.append(s.solve_ms)
            del self._solve_ms[:-1000]
        put_json(self._plan_pub, None, payload)
        if s.fallback:
            _LOG.warning("step %d: fallback plan (%s)", state.step, s.reason)
        elif s.breakdown_clamped:
            _LOG.info("step %d: breakdown, theta shrunk for %s", state.step, ", ".join(s.breakdown_clamped))
        if plan.shield is not None and plan.shield.intervened:
            _LOG.debug("step %d: shield %s against %s (decel %.1f m/s2)", state.step, plan.shield.rule,
                       plan.shield.against, plan.shield.decel)
        if self._verifier is not None and self.counters["plans"] % self.config.verify_every == 0:
            job = job_from_outcome(state.world, self.config.ego, state.step, out)
            if job is None:
                self._verifier.skip(state.world, self.config.ego, state.step, "no game solved (fallback plan)")
            else:
                self._verifier.submit(job)  # never waits for the check

    def _publish_verify(self, report: VerifyReport) -> None:
        put_json(self._verify_pub, None, encode_verify(report))

    # ------------------------------------------------------------------------------- status
    def status(self) -> dict:
        with self._lock:
            counters = dict(self.counters)
            ms = np.array(self._solve_ms) if self._solve_ms else np.zeros(1)
        counters["rejected"] = self.rejects.snapshot()
        if self._verifier is not None:
            counters.update({f"verify_{k}": v for k, v in self._verifier.counts().items()})
            last = self._verifier.latest()
            counters["verify_latest"] = None if last is None else json.loads(encode_verify(last))
        counters["solve_ms_median"] = float(np.median(ms))
        counters["solve_ms_p99"] = float(np.percentile(ms, 99))
        cfg = asdict(self.config)
        cfg["limits"] = asdict(self.loop.limits)  # the bounds in force (from the road unless configured)
        cfg["planner"] = {"horizon": self.planner.horizon, "dt": self.planner.dt,
                          "max_humans": self.planner.max_humans, "radius_m": self.planner.radius_m,
                          "theta_ego": self.planner.theta_ego, "target_lane": self.planner.target_lane,
                          "shield": asdict(shield_settings(self.planner)[0])}
        return {"role": "planner", "world": self.config.world, "id": self.config.ego,
                "uptime_s": time.monotonic() - self._started, "config": cfg, "counters": counters}

    def close(self) -> None:
        if self._verifier is not None:  # first: a cancelled check is still published
            self._verifier.close()
        for ent in (self._token, self._status, self._sub, self._plan_pub, self._verify_pub):
            try:
                ent.undeclare()
            except zenoh.ZError:
                pass
        self.rejects.flush()

    def __enter__(self) -> PlannerService:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
