"""The planner service: one ego's planner on a Zenoh network.

Subscribes to ``riskgame/<world>/state``, plans for its ego on every valid state, publishes
``riskgame.plan/1`` on ``riskgame/<world>/plan/<ego>`` (and, at a configured rate, the CasADi
cross-check ``riskgame.verify/1``), answers its status queryable and holds its liveliness token.

Every incoming state is validated beyond the codec: the right world, steps increasing (a state
at step 0 starts a new run), the ego present. Anything else is dropped and counted by reason;
the service never stops for bad input. Planning runs on its own thread; the Zenoh callback only
validates and hands over the latest state (an older state still waiting is superseded and counted).
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import asdict, dataclass

import numpy as np
import zenoh

from riskgame.models.road import RoadModel
from riskgame.models.scene import WorldState
from riskgame.planner.core import PlannerConfig, WarmStart, plan_step, shield_settings
from riskgame.planner.estimates import FixedTheta, ThetaSource
from riskgame.planner.history import History

from . import keys
from .codec import VerifyReport, decode_state, encode_plan, encode_verify
from .counters import RejectCounter
from .zenoh_session import declare_decoding_subscriber, declare_json_publisher, put_json, status_queryable

_LOG = logging.getLogger("riskgame.planner")


@dataclass(frozen=True)
class ServiceConfig:
    """What one planner process serves."""

    world: str = "default"
    ego: str = "ego"
    verify_every: int = 0  # cross-check every k-th plan with CasADi (0: never)
    verify_max_states: int = 8  # skip the check for larger games (IPOPT's NLP grows as n^2 T)
    history_s: float = 5.0  # [s] of history kept per vehicle (the CMetric window)


class PlannerService:
    """Plans for one ego. Use as a context manager; ``run(stop)`` blocks until ``stop`` is set."""

    def __init__(self, session: zenoh.Session, config: ServiceConfig, road: RoadModel,
                 planner: PlannerConfig = PlannerConfig(), theta_source: ThetaSource = FixedTheta()):
        keys.validate_chunk("world", config.world)
        keys.validate_chunk("ego", config.ego)
        self.config, self.road, self.planner, self.theta_source = config, road, planner, theta_source
        self.rejects = RejectCounter()
        self._lock = threading.Lock()
        self._cond = threading.Condition(self._lock)
        self._pending: WorldState | None = None
        self._last_step: int | None = None
        self._warm: WarmStart | None = None
        self._history_frames = max(2, int(round(config.history_s / planner.dt)) + 1)
        self._history = History(self._history_frames)
        self._new_run = False
        self._started = time.monotonic()
        self._solve_ms: list[float] = []
        self.counters = {"states": 0, "plans": 0, "fallback_plans": 0, "not_converged": 0,
                         "breakdown_shrinks": 0, "superseded": 0, "verified": 0, "verify_failed": 0,
                         "verify_skipped": 0, "plan_failed": 0, "shield_interventions": 0,
                         "shield_unresolved": 0}
        self._plan_failures = RejectCounter(logger=_LOG)  # rate-limited log of planning failures
        self._verify_thread: threading.Thread | None = None
        w, e = config.world, config.ego
        self._session = session
        self._plan_pub = declare_json_publisher(session, keys.plan_key(w, e))
        self._verify_pub = declare_json_publisher(session, keys.verify_key(w, e))
        self._sub = declare_decoding_subscriber(session, keys.state_key(w), decode_state, self._on_state,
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
            if self._last_step is not None and state.step <= self._last_step:
                if state.step != 0:
                    self.rejects.reject("out_of_order", f"step {state.step} after step {self._last_step}",
                                        key=where)
                    return
                _LOG.info("state at step 0 after step %d: a new run, history and warm start reset",
                          self._last_step)
                self._warm = None
                self._new_run = True  # the planning thread replaces the history
            self._last_step = state.step
            if not any(v.id == self.config.ego for v in state.vehicles):
                self.rejects.reject("unknown_ego", f"step {state.step}: ego {self.config.ego!r} not in the state",
                                    key=where)
                return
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
            self._history = History(self._history_frames)
        self._history.push(state)
        humans = [v.id for v in state.vehicles if v.id != self.config.ego]
        estimates = self.theta_source(self._history, humans)
        warm = self._warm if self._warm is not None and self._warm.step == state.step - 1 else None
        out = plan_step(state, self.config.ego, self.road, self.planner, estimates, warm)
        self._warm = out.warm
        plan = out.plan
        s = plan.solver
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
        k = self.config.verify_every
        if k > 0 and out.result is not None and self.counters["plans"] % k == 0:
            self._start_verify(state, out)

    def _start_verify(self, state: WorldState, out) -> None:
        if self._verify_thread is not None and self._verify_thread.is_alive():
            return  # one check at a time; planning never waits for it
        if out.result.lq_game.n > self.config.verify_max_states:
            with self._lock:
                self.counters["verify_skipped"] += 1
            return
        self._verify_thread = threading.Thread(target=self._verify, args=(state, out), daemon=True)
        self._verify_thread.start()

    def _verify(self, state: WorldState, out) -> None:
        from riskgame.solvers.ibr import iterated_best_response, nash_gap
        from riskgame.solvers.riccati import solve_riccati

        t0 = time.perf_counter()
        try:
            # gains do not depend on x0_cov; a small one makes every gain identifiable by IBR
            game = out.result.lq_game.with_(x0_cov=1e-2 * np.eye(out.result.lq_game.n))
            ric = solve_riccati(game)
            # each player's IPOPT best response to the others, started at the Riccati answer: it
            # moves only if the Riccati strategies are not a feedback Nash equilibrium
            ibr = iterated_best_response(game, init=ric.strategy)
            gap = nash_gap(game, ric.strategy)
        except (ArithmeticError, ValueError, RuntimeError) as exc:
            with self._lock:
                self.counters["verify_failed"] += 1
            _LOG.warning("step %d: cross-check failed: %s", state.step, exc)
            return
        pos = [c for k in range(len(out.spec.ids)) for c in (4 * k, 4 * k + 1)]
        traj = float(np.max(np.abs(ric.x_mean[:, pos] - ibr.x_mean[:, pos])))
        report = VerifyReport(world=state.world, ego=self.config.ego, step=state.step,
                              max_abs_gain_diff=float(np.max(np.abs(ric.strategy.P - ibr.strategy.P))),
                              max_abs_traj_diff_m=traj, nash_gap=tuple(float(g) for g in gap),
                              ibr_iterations=int(ibr.iterations), ms=(time.perf_counter() - t0) * 1e3)
        put_json(self._verify_pub, None, encode_verify(report))
        with self._lock:
            self.counters["verified"] += 1

    # ------------------------------------------------------------------------------- status
    def status(self) -> dict:
        with self._lock:
            counters = dict(self.counters)
            ms = np.array(self._solve_ms) if self._solve_ms else np.zeros(1)
        counters["rejected"] = self.rejects.snapshot()
        counters["solve_ms_median"] = float(np.median(ms))
        counters["solve_ms_p99"] = float(np.percentile(ms, 99))
        cfg = asdict(self.config)
        cfg["planner"] = {"horizon": self.planner.horizon, "dt": self.planner.dt,
                          "max_humans": self.planner.max_humans, "radius_m": self.planner.radius_m,
                          "theta_ego": self.planner.theta_ego, "target_lane": self.planner.target_lane,
                          "shield": asdict(shield_settings(self.planner)[0])}
        return {"role": "planner", "world": self.config.world, "id": self.config.ego,
                "uptime_s": time.monotonic() - self._started, "config": cfg, "counters": counters}

    def close(self) -> None:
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
