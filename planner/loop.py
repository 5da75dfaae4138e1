"""The planning loop of one ego, the same for every adapter: the Zenoh service
(``service.planner_node``), the closed-loop experiments (``experiments.closed_loop``) and the
calibration (``experiments.calibration``).

``loop.step(state) -> PlanOutcome`` per world state, in step order:

1. the state's plausibility (``planner.plausibility``, bounds from the road): an implausible state
   raises :class:`StateRefused` (reason ``implausible``) and changes nothing, so a poisoned frame
   never enters the history;
2. the ego must be in the state (else :class:`StateRefused`, reason ``ego_absent``; check with
   :meth:`PlannerLoop.has_ego` first);
3. a state not newer than the last one starts a new run (history and warm start reset, as
   :meth:`PlannerLoop.reset` does; adapters that know of a new run otherwise call it);
4. the state joins the history (the CMetric window of ``history_s``);
5. the theta source estimates every human, isolated (``planner.estimates.estimate_each``): a
   failure gives the humans concerned the neutral theta with its reason, never an exception;
6. ``plan_step`` (or a lane chooser, ``planner.lane_choice.LaneChooser``, which keeps its own
   warm starts), warm-started from the previous plan: as it is if that answered ``step - 1``,
   shifted on by the states skipped if it is older (``core.warm_start_for``; a real-time adapter
   skips the states it cannot plan in time), none if it is more than 20 steps old.

``loop.finish()`` after the plan is out (published) does the warm start's bookkeeping that the
next plan needs but this one did not: a refresh of the risk bound that is due
(``planner.core.refresh_bounds``). Adapters that answer states as they come call it once the plan
is sent, so that work is off the state -> plan path; without it the next ``step`` does it first
(the same plans either way).

Not thread-safe: one loop per ego, stepped from one thread. Transport concerns (states out of
order on a network, a state superseded before it is planned) stay with the adapter.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from riskgame.models.road import RoadModel
from riskgame.models.scene import HumanEstimate, WorldState

from .core import PlannerConfig, PlanOutcome, WarmStart, plan_step, refresh_bounds, warm_start_for
from .estimates import FixedTheta, ThetaSource, estimate_each
from .history import History
from .plausibility import StateLimits, state_problem

Chooser = Callable[[WorldState, dict[str, HumanEstimate]], PlanOutcome]


class StateRefused(ValueError):
    """A state the loop does not plan for; ``reason`` is ``"implausible"`` or ``"ego_absent"``,
    ``detail`` one line."""

    def __init__(self, reason: str, detail: str):
        super().__init__(f"{reason}: {detail}")
        self.reason, self.detail = reason, detail


@dataclass
class LoopCounters:
    """What the loop did since it was made (reset keeps them)."""

    steps: int = 0  # states planned for
    new_runs: int = 0  # resets (by a step not newer than the last, or by reset())
    estimate_failures: int = 0  # human estimates replaced by the neutral theta for a failure


def history_frames(history_s: float, dt: float) -> int:
    """Frames of a ``history_s`` [s] window at step ``dt`` [s] (both ends kept, at least 2)."""
    return max(2, int(round(history_s / dt)) + 1)


class PlannerLoop:
    """One ego's planning loop (module docstring).

    Parameters
    ----------
    ego_id : the ego's vehicle id.
    road : the planner's road model (also the plausibility extent, unless ``limits`` is given).
    config : the planner's settings.
    theta_source : where each human's theta comes from (default: theta 0 for everyone).
    history_s : [s] of history kept (the CMetric window).
    limits : plausibility bounds; None: ``StateLimits.for_road(road)``.
    chooser : plans instead of ``plan_step`` (a ``LaneChooser``); it keeps its own warm starts.
    """

    def __init__(self, ego_id: str, road: RoadModel, config: PlannerConfig = PlannerConfig(),
                 theta_source: ThetaSource = FixedTheta(), *, history_s: float = 5.0,
                 limits: StateLimits | None = None, chooser: Chooser | None = None):
        if not history_s > 0:
            raise ValueError(f"history_s must be positive, got {history_s!r}")
        self.ego_id, self.road, self.config, self.theta_source = ego_id, road, config, theta_source
        self.limits = StateLimits.for_road(road) if limits is None else limits
        self.chooser = chooser
        self.history = History(history_frames(history_s, config.dt))
        self.warm: WarmStart | None = None
        self.estimates: dict[str, HumanEstimate] = {}  # of the last planned state
        self.counters = LoopCounters()

    def check(self, state: WorldState) -> str | None:
        """Why ``state`` is implausible (one line), None if it is not."""
        return state_problem(state, self.limits)

    def has_ego(self, state: WorldState) -> bool:
        return any(v.id == self.ego_id for v in state.vehicles)

    def reset(self) -> None:
        """A new run: forget the history, the warm start, the last estimates and what the theta
        source remembers (its ``reset()``, if it has one)."""
        self.history.clear()
        forget = getattr(self.theta_source, "reset", None)
        if callable(forget):
            forget()
        self.warm = None
        self.estimates = {}
        self.counters.new_runs += 1

    def finish(self) -> None:
        """After the plan is out: compute the warm start's due bound refresh (module docstring)."""
        if self.warm is not None and self.warm.refresh is not None:
            try:
                self.warm = refresh_bounds(self.warm, self.config.risk_scale)
            except (ArithmeticError, ValueError, np.linalg.LinAlgError):  # keep the bounds carried
                self.warm = replace(self.warm, refresh=None)

    def step(self, state: WorldState) -> PlanOutcome:
        """Plan for ``state``; raises :class:`StateRefused` for an implausible state or one without
        the ego (nothing changes then). Numerical trouble never raises: ``plan_step`` falls back."""
        problem = self.check(state)
        if problem is not None:
            raise StateRefused("implausible", problem)
        if not self.has_ego(state):
            raise StateRefused("ego_absent", f"step {state.step}: ego {self.ego_id!r} not in the world yet")
        last = self.history.last_step
        if last is not None and state.step <= last:
            self.reset()
        self.history.push(state)
        humans = [v.id for v in state.vehicles if v.id != self.ego_id]
        estimates, failed = estimate_each(self.theta_source, self.history, humans)
        self.counters.estimate_failures += failed
        if self.chooser is not None:
            out = self.chooser(state, estimates)
        else:
            out = plan_step(state, self.ego_id, self.road, self.config, estimates,
                            warm_start_for(self.warm, state.step))
        self.warm = out.warm
        self.estimates = estimates
        self.counters.steps += 1
        return out
