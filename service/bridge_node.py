"""The co-simulation bridge on a Zenoh network: SUMO states out, plans in.

Publishes one ``riskgame.state/1`` per step on ``riskgame/<world>/state``, subscribes to
``riskgame/<world>/plan/*``, hands each ego its latest valid plan, answers its status queryable
and holds its liveliness token.

* Lock-step: after publishing step k the bridge waits (up to ``plan_timeout_s``) for the plan
  answering step k from every ego whose planner is alive (its liveliness token); an ego with no
  live planner is not waited for, so a dead planner costs no time, only SUMO-driven fallback
  steps. Reproducible for a given seed when the planners are.
  ``lockstep_max_rate`` also keeps it from running faster than that multiple of real time.
* Real time: steps are paced by the wall clock (``dt`` per step) and the latest plan wins.
* The reference ego (``BridgeConfig(ego_driver="sumo")``): SUMO drives the egos, so lock-step
  waits for no plan (plans that arrive are counted by the co-simulation as ignored).

A malformed plan is dropped and counted by reason; a plan for an unknown ego, or from the
future, is refused by the co-simulation itself. The bridge never stops for bad input.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import asdict, dataclass

import zenoh

from riskgame.models.scene import Plan, WorldState
from riskgame.sumo_scenarios.bridge import CoSimulation

from . import keys
from .codec import decode_plan, encode_state
from .counters import RejectCounter
from .heap import freeze_heap
from .zenoh_session import LivelinessWatch, declare_decoding_subscriber, declare_json_publisher, put_json, \
    status_queryable

_LOG = logging.getLogger(__name__)


def publish_state(publisher: zenoh.Publisher, ws: WorldState) -> None:
    """Put one ``riskgame.state/1`` of ``ws`` on ``publisher`` (the bridge's per-step send)."""
    put_json(publisher, None, encode_state(ws))


@dataclass(frozen=True)
class PacingConfig:
    lockstep: bool = True  # wait for each step's plans (else: real time)
    plan_timeout_s: float = 2.0  # [s] lock-step wait for one step's plan
    first_plan_timeout_s: float = 30.0  # [s] the first plan may take longer (JIT warm-up)
    realtime_factor: float = 1.0  # real time: simulated seconds per wall second
    wait_for_planners_s: float = 0.0  # [s] before the first step, wait this long for every ego's planner
    lockstep_max_rate: float | None = None  # lock-step: at most this many simulated seconds per wall second


class BridgeNode:
    """Runs one ``CoSimulation`` on a Zenoh session. ``run(steps, stop)`` blocks."""

    def __init__(self, session: zenoh.Session, sim: CoSimulation, world: str, pacing: PacingConfig = PacingConfig()):
        keys.validate_chunk("world", world)
        self.sim, self.world, self.pacing = sim, world, pacing
        self.rejects = RejectCounter()
        self._cond = threading.Condition()
        self._latest: dict[str, Plan] = {}
        self._started = time.monotonic()
        self.counters = {"states_published": 0, "plans_received": 0, "plan_timeouts": 0, "late_plans": 0}
        self._latency_ms: list[float] = []
        self._published_at: dict[int, float] = {}
        self._egos = set(sim.scenario.ego_ids)
        self._state_pub = declare_json_publisher(session, keys.state_key(world))
        self._plan_sub = declare_decoding_subscriber(session, keys.plan_wildcard(world), decode_plan,
                                                     self._on_plan, self.rejects)
        self._planners = LivelinessWatch(session, keys.planner_alive_wildcard(world))
        self._status = status_queryable(session, keys.bridge_status_key(world), self.status)
        self._token = session.liveliness().declare_token(keys.bridge_alive_key(world))

    def _on_plan(self, plan: Plan, sample) -> None:
        ego = keys.ego_of_key(str(sample.key_expr))
        if plan.ego != ego:
            self.rejects.reject("wrong_ego", f"plan for {plan.ego!r} on the key of {ego!r}", key=str(sample.key_expr))
            return
        if ego not in self._egos:
            self.rejects.reject("unknown_ego", f"no ego {ego!r} in this co-simulation", key=str(sample.key_expr))
            return
        if plan.world != self.world:
            self.rejects.reject("wrong_world", f"plan for world {plan.world!r}", key=str(sample.key_expr))
            return
        with self._cond:
            prev = self._latest.get(ego)
            if prev is not None and plan.step < prev.step:
                self.counters["late_plans"] += 1
                return
            self._latest[ego] = plan
            self.counters["plans_received"] += 1
            sent = self._published_at.get(plan.step)
            if sent is not None:
                self._latency_ms.append((time.perf_counter() - sent) * 1e3)
                del self._latency_ms[:-10000]
            self._cond.notify_all()

    def _alive_egos(self, present: set[str]) -> set[str]:
        alive = {keys.ego_of_key(k) for k in self._planners.alive}
        return alive & present & self._egos

    def run(self, steps: int, stop: threading.Event | None = None, progress=None) -> None:
        """Step the simulation ``steps`` times (or until ``stop``)."""
        stop = stop or threading.Event()
        if self.pacing.wait_for_planners_s > 0:
            for ego in sorted(self._egos):
                if not self._planners.wait_alive(self.pacing.wait_for_planners_s, keys.planner_alive_key(self.world, ego)):
                    _LOG.warning("no planner for ego %s after %.0f s; starting without it", ego,
                                 self.pacing.wait_for_planners_s)
        freeze_heap()  # no full collection of the start-up's objects (SUMO, the network) mid-step
        dt = self.sim.dt
        t_wall0 = time.perf_counter()
        first = True
        for k in range(steps):
            if stop.is_set():
                break
            ws = self.sim.observe()
            t_step = self._published_at[ws.step] = time.perf_counter()
            self._published_at.pop(ws.step - 50, None)
            publish_state(self._state_pub, ws)
            self.counters["states_published"] += 1
            if self.pacing.lockstep:
                present = {v.id for v in ws.vehicles}
                waiting = self._alive_egos(present) if self.sim.ego_driver == "plan" else set()
                timeout = self.pacing.first_plan_timeout_s if first else self.pacing.plan_timeout_s
                if waiting:
                    first = False
                deadline = time.perf_counter() + timeout
                with self._cond:
                    while waiting:
                        have = {e for e in waiting if e in self._latest and self._latest[e].step >= ws.step}
                        waiting = waiting - have
                        if not waiting:
                            break
                        left = deadline - time.perf_counter()
                        if left <= 0 or stop.is_set():
                            self.counters["plan_timeouts"] += 1
                            _LOG.warning("step %d: no plan from %s within %.1f s", ws.step,
                                         ", ".join(sorted(waiting)), timeout)
                            break
                        self._cond.wait(min(left, 0.05))
                        waiting = waiting & self._alive_egos(present)  # a planner that dies is not waited for
                if self.pacing.lockstep_max_rate:  # a floor on the wall time of each step (e.g. to watch it)
                    delay = t_step + dt / self.pacing.lockstep_max_rate - time.perf_counter()
                    if delay > 0:
                        stop.wait(delay)
            else:
                target = t_wall0 + (k + 1) * dt / self.pacing.realtime_factor
                delay = target - time.perf_counter()
                if delay > 0:
                    stop.wait(delay)
            with self._cond:
                plans = dict(self._latest)
            self.sim.apply(plans)
            self.sim.step()
            if progress is not None:
                progress(1)

    def status(self) -> dict:
        c = self.sim.counters.to_dict()
        with self._cond:
            lat = sorted(self._latency_ms)
            c.update(self.counters)
        c["rejected"] = self.rejects.snapshot()
        if lat:
            c["plan_latency_ms_median"] = lat[len(lat) // 2]
            c["plan_latency_ms_p99"] = lat[min(len(lat) - 1, int(0.99 * len(lat)))]
        return {"role": "bridge", "world": self.world, "id": "bridge", "uptime_s": time.monotonic() - self._started,
                "config": {"scenario": self.sim.scenario.name, "seed": self.sim.scenario.seed, **asdict(self.pacing)},
                "counters": c}

    def close(self) -> None:
        for ent in (self._token, self._status, self._plan_sub, self._state_pub):
            try:
                ent.undeclare()
            except zenoh.ZError:
                pass
        self._planners.close()
        self.rejects.flush()

    def __enter__(self) -> BridgeNode:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
