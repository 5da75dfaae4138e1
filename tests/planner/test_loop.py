"""The planning loop (planner/loop.py) and its fault isolation: what one adapter step does, that a
poisoned frame can never enter the history, and that an estimator failing for a human falls back
to the neutral theta for that human only while the ego's plan is still computed."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

import pytest

from riskgame.models.cmetric import NOT_ENOUGH_CONTEXT

from riskgame.models.road import RoadModel
from riskgame.models.scene import HumanEstimate, VehicleState, WorldState
from riskgame.planner.cmetric_source import NOT_ENOUGH, CMetricTheta
from riskgame.planner.core import PlannerConfig, plan_step, warm_start_for
from riskgame.planner.estimates import ConfiguredTheta, FixedTheta, estimate_each, is_neutral_fallback, neutral
from riskgame.planner.history import History
from riskgame.planner.loop import PlannerLoop, StateRefused
from riskgame.solvers.ileq import IleqSettings

ROAD = RoadModel(lane_y=(-1.6, 1.6), lane_width=3.2, ramp_y=-4.8, ramp_end_x=600.0, speed_limit=25.0)
CFG = PlannerConfig(target_lane=0, ileq=IleqSettings(time_budget_s=3600.0))  # the iteration cap binds, not the load


def world(step, h2_y=1.6, ego=True, time=None):
    vs = [VehicleState("h1", "human", 410.0 + 2.8 * step, -1.6, 28.0, 0.0),
          VehicleState("h2", "human", 390.0 + 2.6 * step, h2_y, 26.0, 0.0)]
    if ego:
        vs.insert(0, VehicleState("ego", "ego", 400.0 + 2.5 * step, -4.8, 25.0, 0.0))
    return WorldState("default", step, step * 0.1 if time is None else time, 0.1, tuple(vs))


def _finite(plan) -> bool:
    return all(math.isfinite(v) for p in plan.trajectory for v in (p.t, p.x, p.y, p.speed, p.heading, p.accel))


def test_the_loop_is_history_thetas_warm_start_and_plan_step():
    """The loop's plans equal those of the steps written out by hand (history push, theta source,
    warm start from the plan answering step - 1, plan_step), step after step."""
    source = ConfiguredTheta({"h1": -1.0, "h2": 2.0})
    loop = PlannerLoop("ego", ROAD, CFG, source)
    history, warm = History(51), None
    for k in range(1, 6):
        ws = world(k)
        out = loop.step(ws)
        history.push(ws)
        ref = plan_step(ws, "ego", ROAD, CFG, source(history, ["h1", "h2"]),
                        warm if warm is not None and warm.step == k - 1 else None)
        warm = ref.warm
        assert out.plan.trajectory == ref.plan.trajectory and out.plan.humans == ref.plan.humans
        assert loop.warm.step == k and len(loop.history) == k
    assert loop.estimates["h1"].theta == -1.0 and loop.counters.steps == 5


def test_a_state_after_skipped_ones_starts_from_the_last_plan_shifted_on():
    """A real-time service skips the states it cannot plan in time: the state after the gap is
    planned from the last plan shifted by the steps skipped (``warm_start_for``), the same plan as
    written out by hand, in fewer iterations than from scratch."""
    source = ConfiguredTheta({"h1": -1.0, "h2": 2.0})
    loop = PlannerLoop("ego", ROAD, CFG, source)
    for k in (1, 2, 3):
        loop.step(world(k))
    warm = loop.warm
    out = loop.step(world(7))  # states 4-6 skipped
    history = History(51)
    for k in (1, 2, 3, 7):
        history.push(world(k))
    shifted = warm_start_for(warm, 7)
    assert shifted is not None and shifted.step == 6
    ref = plan_step(world(7), "ego", ROAD, CFG, source(history, ["h1", "h2"]), shifted)
    cold = plan_step(world(7), "ego", ROAD, CFG, source(history, ["h1", "h2"]), None)
    assert out.plan.trajectory == ref.plan.trajectory
    assert out.plan.solver.iterations < cold.plan.solver.iterations


def test_a_state_not_newer_than_the_last_starts_a_new_run():
    loop = PlannerLoop("ego", ROAD, CFG)
    for k in (10, 11, 12):
        loop.step(world(k))
    assert len(loop.history) == 3 and loop.warm.step == 12
    loop.step(world(3))
    assert len(loop.history) == 1 and loop.history.last_step == 3 and loop.counters.new_runs == 1


def test_a_state_without_the_ego_is_refused_and_changes_nothing():
    loop = PlannerLoop("ego", ROAD, CFG)
    loop.step(world(1))
    with pytest.raises(StateRefused) as info:
        loop.step(world(2, ego=False))
    assert info.value.reason == "ego_absent" and "'ego' not in the world yet" in str(info.value)
    assert len(loop.history) == 1 and loop.warm.step == 1


@pytest.mark.parametrize("poison", [
    {"h2_y": 1e308}, {"h2_y": -1e308}, {"h2_y": 5e3}, {"time": 1e300}, {"time": 0.0},
])
def test_a_poisoned_state_is_refused_and_cannot_enter_the_history(poison):
    """Issue 18: one state with a human at y = 1e308 went into the history and made every later
    valid state fail (cKDTree overflow) for the 5 s window. Now it is refused with its reason and
    the history never holds it: the later valid states plan with CMetric estimates as before."""
    source = CMetricTheta.default()
    source.every_steps = 1  # rescore at every step: the poisoned frame would be met at once
    loop = PlannerLoop("ego", ROAD, CFG, source)
    for k in range(1, 31):
        loop.step(world(k))
    with pytest.raises(StateRefused) as info:
        loop.step(world(31, **poison))
    assert info.value.reason == "implausible"
    ys = [v.y for s in loop.history._frames for v in s.vehicles]
    assert len(loop.history) == 30 and max(map(abs, ys)) < 10.0
    for k in range(32, 62):
        out = loop.step(world(k))
        assert not out.plan.solver.fallback and _finite(out.plan)
    # scored again (a two-car scene may be "not enough context" for a class, but never a failure)
    est = loop.estimates["h1"]
    assert est.cmetric is not None and (not is_neutral_fallback(est) or est.cls == NOT_ENOUGH_CONTEXT), est


class Raising:
    def __call__(self, history, human_ids):
        raise FloatingPointError("overflow in a reader")


class BadFor:
    """Good estimates, but ``bad`` (a non-finite theta, or not an estimate at all) for one human."""

    def __init__(self, human, bad):
        self.human, self.bad = human, bad

    def __call__(self, history, human_ids):
        out = {h: HumanEstimate(cmetric=3.0, theta=-1.0, cls="aggressive", window_s=5.0) for h in human_ids}
        out[self.human] = self.bad
        return out


def test_a_raising_theta_source_gives_every_human_the_neutral_theta_and_the_plan_is_computed():
    loop = PlannerLoop("ego", ROAD, CFG, Raising())
    out = loop.step(world(1))
    assert not out.plan.solver.fallback and _finite(out.plan)
    for h in ("h1", "h2"):
        e = out.plan.humans[h]
        assert e.theta == 0.0 and e.cls == "neutral (theta source failed: FloatingPointError: overflow in a reader)"
    assert loop.counters.estimate_failures == 2


@pytest.mark.parametrize("bad", [
    HumanEstimate(cmetric=3.0, theta=math.nan, cls="aggressive"),
    HumanEstimate(cmetric=math.inf, theta=1.0, cls="aggressive"),
    "not an estimate",
])
def test_a_bad_estimate_affects_that_human_only(bad):
    loop = PlannerLoop("ego", ROAD, CFG, BadFor("h2", bad))
    out = loop.step(world(1))
    assert not out.plan.solver.fallback and _finite(out.plan)
    h1, h2 = out.plan.humans["h1"], out.plan.humans["h2"]
    assert h1.cmetric == 3.0 and h1.cls == "aggressive"
    assert h2.theta == 0.0 and h2.cls.startswith("neutral (bad estimate: ") and is_neutral_fallback(h2)
    assert loop.counters.estimate_failures == 1


def test_estimate_each_drops_ids_not_asked_for_and_keeps_missing_ones_out():
    got, failed = estimate_each(lambda h, ids: {"h1": HumanEstimate(None, 1.0, "conservative"),
                                               "zz": HumanEstimate(None, 1.0, "conservative")},
                                History(3), ["h1", "h2"])
    assert set(got) == {"h1"} and failed == 0
    got, failed = estimate_each(lambda h, ids: [1, 2], History(3), ["h1"])
    assert failed == 1 and got["h1"].cls.startswith("neutral (theta source failed: TypeError")


def test_neutral_is_one_bounded_line():
    e = neutral("a\nb " + "x" * 1000)
    assert "\n" not in e.cls and len(e.cls) <= 220 and e.theta == 0.0 and e.cmetric is None
    assert not is_neutral_fallback(FixedTheta(0.0)(History(2), ["h"])["h"])  # a configured theta 0
    assert is_neutral_fallback(HumanEstimate(None, 0.0, NOT_ENOUGH))


@pytest.mark.parametrize("bad", [1e308, math.nan, math.inf, -1e9])
def test_cmetric_isolates_a_vehicle_with_broken_rows_in_its_window(bad):
    """Even if a broken frame got into a history (here pushed by hand, past the loop), CMetric
    leaves that vehicle out, gives it the neutral theta with the reason, and scores the others:
    with y = 1e308 the proximity graph used to raise an overflow for every human."""
    history = History(51)
    for k in range(51):
        history.push(world(k, h2_y=bad if k == 30 else 1.6))
    clean = History(51)
    for k in range(51):
        clean.push(WorldState("default", k, k * 0.1, 0.1, tuple(v for v in world(k).vehicles if v.id != "h2")))
    got = CMetricTheta.default()(history, ["h1", "h2"])
    ref = CMetricTheta.default()(clean, ["h1"])
    assert got["h1"] == ref["h1"] and got["h1"].cmetric is not None
    assert got["h2"].theta == 0.0 and got["h2"].cls == "neutral (non-finite or implausible values in its window)"


def test_a_cmetric_failure_gives_the_neutral_theta_with_its_reason_and_the_plan_is_computed():
    class BrokenMap:  # a risk map whose evaluation fails for one human's score
        def __init__(self, real, zeta_of_h1):
            self.real, self.zeta = real, zeta_of_h1

        def theta(self, zeta):
            if zeta == self.zeta:
                raise ValueError("zeta outside the map's table")
            return self.real.theta(zeta)

        def classify(self, zeta):
            return self.real.classify(zeta)

        @property
        def cmetric_definition(self):
            return self.real.cmetric_definition

    probe = CMetricTheta.default()
    probe.params = dataclasses.replace(probe.params, min_confidence=0.0)
    loop = PlannerLoop("ego", ROAD, CFG, probe)
    for k in range(1, 52):
        loop.step(world(k))
    zeta_h1 = loop.estimates["h1"].cmetric
    assert zeta_h1 is not None and loop.estimates["h2"].cmetric != zeta_h1
    # the confidence gate off: this two-lane scene is thin context, and the map must be asked
    params = dataclasses.replace(probe.params, min_confidence=0.0)
    loop = PlannerLoop("ego", ROAD, CFG, CMetricTheta(BrokenMap(probe.risk_map, zeta_h1), params=params))
    for k in range(1, 52):
        out = loop.step(world(k))
    assert not out.plan.solver.fallback and _finite(out.plan)
    assert out.plan.humans["h1"].cls == "neutral (estimate failed: ValueError: zeta outside the map's table)"
    assert out.plan.humans["h2"].cmetric is not None


def test_the_history_never_spans_more_steps_than_its_window():
    """A step far ahead (a hostile or lost stretch) drops the frames it leaves behind, so the dense
    CMetric window (frames x vehicles) cannot grow with the gap."""
    h = History(51)
    for k in range(1, 11):
        h.push(world(k))
    h.push(world(40))
    assert len(h) == 11
    h.push(world(10**12, time=1e11))
    assert len(h) == 1 and h.last_step == 10**12
    steps = h.long_arrays()["step"]
    assert np.ptp(steps) == 0


def test_a_new_run_forgets_the_scores_of_the_last_one():
    """SUMO reuses ids across runs: after a reset the CMetric source must not hand the old run's
    h1 score to the new run's h1 until its next rescoring."""
    source = CMetricTheta.default()
    loop = PlannerLoop("ego", ROAD, CFG, source)
    for k in range(1, 52):
        loop.step(world(k))
    assert loop.estimates["h1"].cmetric is not None
    loop.reset()
    loop.step(world(55))  # a new run whose first planned step is close after the old one's last
    assert loop.estimates["h1"].cls == NOT_ENOUGH
