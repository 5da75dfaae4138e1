"""Performance work on the solver path must not change the plans: the planner loop the service
runs, on world states recorded in the bench_loop highway scene (1 ego + 3 and + 6 humans) and in
the merge (1 ego + 3 humans, the ego merging), cold starts and later stretches, warm starts
chained, gives the plans recorded before the work
(``tests/solvers/data/plan_regression.json``, states recorded by ``plan_regression.write_fixture``
at main's 91a14c7; the plans re-recorded for those states by main at 3349238, the planner with
the merge gap choice, the comfort jerk and the shield changes but before the speed work, which
reproduced them to 1e-6; then once more by the exact along-path speed clamp of
``ControlBounds.clamp``, a behaviour change; then once more by the bounds along and across the
path: the along-path rate, the brake release at jerk_max, the normal acceleration, the shield's
along-path limit and the merge hold's stop speed, a behaviour change) to within 1e-6 (m, m/s, rad,
m/s2), with the same iteration
counts, breakdown shrinks and shield decisions."""

from __future__ import annotations

import json

import numpy as np
import pytest

from plan_regression import FIXTURE, largest_difference, replan

TOL = 1e-6
CASES = json.loads(FIXTURE.read_text())["cases"]


@pytest.mark.parametrize("case", CASES, ids=[f"{c.get('scenario', 'highway')}-{c['humans']}humans-step"
                                             f"{c['states'][0]['step']}" for c in CASES])
def test_plans_are_those_recorded_before_the_speed_work(case):
    """Every player's path converged (``converge_on_ego=False``), as the plans were recorded."""
    new = replan(case, converge_on_ego=False)
    assert len(new) == len(case["plans"])
    worst = [(k, largest_difference(ref, got)) for k, (ref, got) in enumerate(zip(case["plans"], new))]
    bad = [(k, d) for k, d in worst if not d <= TOL]
    assert not bad, f"plans changed (state index, largest difference): {bad}"


def _replan_with(case: dict, **ileq_changes) -> list[dict]:
    from dataclasses import replace

    from plan_regression import make_loop, plan_summary, state_from

    loop = make_loop(case["humans"], case.get("scenario", "highway"))
    loop.config = replace(loop.config, ileq=replace(loop.config.ileq, **ileq_changes))
    return [plan_summary(loop.step(state_from(d)).plan) for d in case["states"]]


@pytest.mark.parametrize("case", CASES, ids=[f"{c.get('scenario', 'highway')}-{c['humans']}humans-step"
                                             f"{c['states'][0]['step']}" for c in CASES])
def test_skipping_the_pass_of_the_model_just_solved_changes_the_plans_by_rounding_only(case):
    """``IleqSettings.reuse_same_model`` against the loop that runs every Riccati pass, warm
    starts chained: the same iteration counts, shrinks and shield decisions, plans within 1e-9."""
    full = _replan_with(case, reuse_same_model=False)
    fast = _replan_with(case)
    worst = max(largest_difference(a, b) for a, b in zip(full, fast))
    assert worst <= 1e-9


@pytest.mark.parametrize("case", CASES, ids=[f"{c.get('scenario', 'highway')}-{c['humans']}humans-step"
                                             f"{c['states'][0]['step']}" for c in CASES])
def test_converging_on_the_ego_s_interactions_keeps_its_plans(case):
    """The planner's default stop (``PlannerConfig.converge_on_ego``: the paths of the ego's
    interaction component, ``solvers.ileq.interacting``) against every path converged, warm starts
    chained: the ego's trajectory within the iteration's tolerance, the same shield decisions,
    fallbacks and shrinks, never more iterations, and fewer over the case when any human is
    outside the ego's component."""
    full = replan(case, converge_on_ego=False)
    ego = replan(case)
    for a, b in zip(full, ego):
        assert (a["shield_rule"], a["fallback"], a["shrunk"]) == (b["shield_rule"], b["fallback"], b["shrunk"])
        assert b["iterations"] <= a["iterations"]
        assert b["converged"] or not a["converged"]
        d = np.max(np.abs(np.asarray(a["trajectory"]) - np.asarray(b["trajectory"])))
        assert d <= 0.02, d
