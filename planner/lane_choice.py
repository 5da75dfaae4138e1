"""Lane choice on a multi-lane road: the ego picks its target lane by solving the game once per
candidate lane and taking the one with the lowest risk-sensitive ego criterion.

``plan_step`` with ``target_lane=None`` keeps the ego in its current lane: it can slow down behind
a slower human but never overtake, so its driving (and its CMetric) hardly depends on its theta.
:class:`LaneChooser` adds the one decision a highway driver makes besides its speed.

Rule
----
At a decision step the candidates are the ego's current lane ``k = road.nearest_lane(y)`` and its
neighbours ``k - 1``, ``k + 1`` that exist. For each candidate ``c`` the planning core solves the
game with ``target_lane = c`` (same humans, same thetas, same settings; each candidate warm-started
from its own previous solve) and scores it by the ego's criterion

    J_ego(c) ~= Psi_ego(X, U) + [ J_lq - Psi_lq(X_lq, U_lq) ]

* ``Psi_ego(X, U)``: the ego's exact (non-quadratized) cost along the equilibrium's mean path
  (``models.costs.state_cost`` plus effort) **without its lane-centre term**: speed, lateral
  speed, road edges, proximity to the humans, and effort. The lane-centre term is how the game
  steers the ego to candidate ``c``; measured against ``c`` itself it would charge every lane
  change ``w_lane * (3.2 m)^2`` per step for as long as the manoeuvre lasts (about 300 over the
  3 s horizon, more than any speed gain within it), so it is not a preference between lanes and
  is left out of the comparison. The manoeuvre still pays its lateral speed and acceleration.
* ``J_lq``: the ego's exact entropic criterion ``(1/theta) log E exp(theta Psi)`` of the last LQ
  approximation at its feedback Nash equilibrium (``solve_riccati``: the log-det and noise terms
  included), and ``Psi_lq(X_lq, U_lq)`` the same quadratic cost along that equilibrium's mean path
  without noise. Their difference is the *risk premium* of the candidate: the part of the criterion
  due to the noise W as the ego's theta weighs it (positive and growing with theta > 0, shrinking
  or negative for theta < 0). The LQ approximation drops the constants of the Gauss-Newton
  model; the difference cancels them, which is why the premium is added to the exact path cost
  rather than comparing ``J_lq`` across candidates.

What theta does here follows from the entropic criterion, not from a rule about lanes: near
another vehicle the proximity cost is steep, so the noise makes the ego's cost uncertain there.
A risk-averse ego (theta > 0) pays for that uncertainty and moves away from close vehicles
(e.g. out from behind a leader into a free lane); a risk-seeking ego (theta < 0) discounts it
and stays close (it keeps following). Large positive thetas break down (``solvers.ileq`` shrinks
them: at the default noise, theta = 5 runs as 1.25 to 2.5).

The cheapest candidate wins; a tie keeps the current lane. Once a lane change is chosen the ego is
committed to it (only that target is solved) until it is within ``arrive_tol_m`` of the target
lane's centre: re-deciding halfway would make the ego weave on noise in the costs. Decisions are
taken every ``decide_every`` steps (1 = every step) while not committed.

A candidate whose solve falls back (braking profile) costs ``inf``; if every candidate does, the
fallback of the current lane is returned.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from riskgame.models.costs import Path, state_cost
from riskgame.models.road import RoadModel
from riskgame.models.scene import HumanEstimate, WorldState
from riskgame.solvers.lq_game import LQGame
from riskgame.solvers.riccati import solve_riccati

from .core import PlannerConfig, PlanOutcome, WarmStart, plan_step, warm_start_for

__all__ = ["LaneChooser", "LaneDecision", "ego_criterion", "lq_path_cost"]


def lq_path_cost(lq: LQGame, X: np.ndarray, U: np.ndarray, player: int = 0) -> float:
    """Deterministic quadratic cost ``Psi^i`` of the LQ game along (X [T+1, n], U [T, M])."""
    Q, l, R = lq.Q[player], lq.l[player], lq.R[player]
    T = U.shape[0]
    states = 0.5 * np.einsum("ti,tij,tj->", X, Q, X) + np.einsum("ti,ti->", l, X)
    effort = 0.5 * np.einsum("ta,tab,tb->", U, R[:T], U)
    return float(states + effort)


def ego_criterion(outcome: PlanOutcome) -> tuple[float, float]:
    """``(J_ego, risk premium)`` of a solved plan (module docstring); ``(inf, nan)`` for a fallback."""
    res, spec = outcome.result, outcome.spec
    if res is None or spec is None or outcome.plan.solver.fallback:
        return math.inf, math.nan
    game = spec.game
    cost = game.costs[0].without(Path)  # the lane-centre term steers; it is not compared
    effort = 0.5 * np.einsum("ta,ab,tb->", res.U, game.R[0], res.U)
    path = float(state_cost(cost, res.X).sum() + effort)
    premium = 0.0
    if res.lq_game is not None:
        try:
            sol = solve_riccati(res.lq_game)
            premium = float(sol.risk_cost[0]) - lq_path_cost(res.lq_game, sol.x_mean, sol.u_mean, 0)
        except (ArithmeticError, ValueError, np.linalg.LinAlgError):
            premium = 0.0  # the LQ model cannot be evaluated: compare on the path cost alone
    if not math.isfinite(premium):
        premium = 0.0
    return path + premium, premium


@dataclass(frozen=True)
class LaneDecision:
    """What one step decided: the target lane, the lane the ego was nearest to, and, at a decision
    step, each candidate's ``J_ego`` (empty between decisions and while committed)."""

    step: int
    current: int
    target: int
    committed: bool
    costs: dict = field(default_factory=dict)  # lane -> J_ego


class LaneChooser:
    """A stateful planner for one ego: ``chooser(state, estimates) -> PlanOutcome``.

    ``config.target_lane`` is ignored (the chooser sets it per candidate). ``last`` is the last
    step's :class:`LaneDecision`; ``lane_changes`` counts the chosen changes.

    ``decision_horizon`` (steps; None: the planning horizon) is the horizon of the candidate games
    of a decision. A lane change takes about as long as the planner's 3 s horizon, so within it a
    change rarely pays off (its lateral speed and effort are paid, the speed it gains is not yet
    seen): with ``decision_horizon=None`` the ego seldom leaves its lane (it may when closing on a
    leader it would have to brake for). With a longer
    decision horizon (e.g. 60 steps, 6 s) the candidates are compared over it and the executed plan
    is then solved for the chosen lane at the planning horizon (one more solve per decision).
    """

    def __init__(self, ego_id: str, road: RoadModel, config: PlannerConfig, *, decide_every: int = 1,
                 arrive_tol_m: float = 0.5, decision_horizon: int | None = None):
        if decide_every < 1:
            raise ValueError("decide_every must be at least 1")
        if decision_horizon is not None and decision_horizon < 2:
            raise ValueError("decision_horizon must be at least 2 steps")
        if not arrive_tol_m > 0:
            raise ValueError("arrive_tol_m must be positive")
        self.ego_id, self.road, self.config = ego_id, road, config
        self.decide_every, self.arrive_tol_m = int(decide_every), float(arrive_tol_m)
        self.decision_horizon = int(decision_horizon) if decision_horizon is not None else None
        self._warm: dict[tuple[int, int], WarmStart] = {}  # (lane, horizon) -> warm start
        self._target: int | None = None  # committed lane change target
        self._last_decision_step: int | None = None
        self._current_target: int | None = None
        self.last: LaneDecision | None = None
        self.lane_changes = 0

    def _solve(self, state: WorldState, lane: int, estimates, horizon: int | None = None) -> PlanOutcome:
        horizon = self.config.horizon if horizon is None else horizon
        key = (lane, horizon)
        warm = warm_start_for(self._warm.get(key), state.step)
        cfg = replace(self.config, target_lane=lane, horizon=horizon)
        out = plan_step(state, self.ego_id, self.road, cfg, estimates, warm)
        if out.warm is not None:
            self._warm[key] = out.warm
        else:
            self._warm.pop(key, None)
        return out

    def _driven(self, out: PlanOutcome) -> PlanOutcome:
        """``out`` is the plan the car drives: every candidate's warm start of this step carries
        its executed controls as ``applied`` (the next plans' u_{-1} and the shield's lateral
        start), not its own first controls, which were never driven."""
        applied = out.warm.applied if out.warm is not None else {}
        for key, w in self._warm.items():
            if w is not out.warm and w.step == out.plan.step:
                self._warm[key] = replace(w, applied=applied)
        return out

    def __call__(self, state: WorldState, estimates: dict[str, HumanEstimate]) -> PlanOutcome:
        return self._driven(self._choose(state, estimates))

    def _choose(self, state: WorldState, estimates: dict[str, HumanEstimate]) -> PlanOutcome:
        ego = state.by_id()[self.ego_id]
        current = self.road.nearest_lane(ego.y)
        if current < 0:  # on a ramp: no choice here
            current = 0
        if self._target is not None and abs(ego.y - self.road.lane_y[self._target]) <= self.arrive_tol_m:
            self._target = None  # arrived
        if self._target is not None:
            out = self._solve(state, self._target, estimates)
            self.last = LaneDecision(state.step, current, self._target, True)
            return out
        due = (self._last_decision_step is None or state.step - self._last_decision_step >= self.decide_every
               or state.step < self._last_decision_step)
        if not due and self._current_target is not None:
            out = self._solve(state, self._current_target, estimates)
            self.last = LaneDecision(state.step, current, self._current_target, False)
            return out
        self._last_decision_step = state.step
        candidates = [current] + [c for c in (current - 1, current + 1) if 0 <= c < len(self.road.lane_y)]
        outcomes = {c: self._solve(state, c, estimates, self.decision_horizon) for c in candidates}
        costs = {c: ego_criterion(o)[0] for c, o in outcomes.items()}
        best = current
        for c in candidates[1:]:
            if costs[c] < costs[best]:
                best = c
        if best != current:
            self._target = best
            self.lane_changes += 1
        self._current_target = best
        self.last = LaneDecision(state.step, current, best, best != current, costs)
        if self.decision_horizon is not None and self.decision_horizon != self.config.horizon:
            return self._solve(state, best, estimates)  # the plan itself: the planning horizon
        return outcomes[best]
