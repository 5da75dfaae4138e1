"""The live cross-check (service/verify_worker.py): it checks exactly the game the planner solved,
its verdicts (ok, disagree on a non-equilibrium or a one-route breakdown, failed, skipped), and
the worker process (queue of one, time budget, cancel at close). The worker really runs in a
spawned process; a deliberately large game (32 states, a minute per check) keeps a check in flight
where a test needs one."""

from __future__ import annotations

import queue
import time

import numpy as np
import pytest

from riskgame.models.road import RoadModel
from riskgame.models.scene import VehicleState, WorldState
from riskgame.planner.core import PlannerConfig, plan_step
from riskgame.planner.estimates import FixedTheta
from riskgame.solvers.ibr import exact_risk_sequential, initial_cost_to_go
from riskgame.solvers.lq_game import BreakdownError, Strategy
from riskgame.solvers.random_games import random_game
from riskgame.solvers.riccati import solve_riccati
from riskgame.service.codec import decode_verify, encode_verify
from riskgame.service.verify_worker import VerifyJob, VerifySettings, VerifyWorker, check, cross_check, job_from_outcome

STATUSES = ("ok", "disagree", "failed", "skipped")
ROAD = RoadModel(lane_y=(-1.6, 1.6), lane_width=3.2, ramp_y=-4.8, ramp_end_x=600.0, speed_limit=25.0)
HIGHWAY = RoadModel(lane_y=(-4.8, -1.6, 1.6, 4.8), lane_width=3.2, ramp_y=None, ramp_end_x=None, speed_limit=25.0)


def planner_job(road: RoadModel, vehicles: tuple, theta: float, step: int = 1) -> VerifyJob:
    """The job the service would hand over for the plan of one scene (the ego first)."""
    state = WorldState("default", step, step * 0.1, 0.1, vehicles)
    humans = [v.id for v in vehicles[1:]]
    out = plan_step(state, "ego", road, PlannerConfig(theta_ego=theta), FixedTheta(theta)(None, humans), None)
    job = job_from_outcome("default", "ego", step, out)
    assert job is not None
    return job


def merge_job(theta: float = 0.5, step: int = 1) -> VerifyJob:
    """The planner's game of a merge scene: the ego on the ramp, one human 10 m ahead in lane 0."""
    return planner_job(ROAD, (VehicleState("ego", "ego", 400.0, -4.8, 25.0, 0.0),
                              VehicleState("h1", "human", 410.0, -1.6, 28.0, 0.0)), theta, step)


@pytest.fixture(scope="module")
def job() -> VerifyJob:
    return merge_job()


@pytest.fixture(scope="module")
def report(job):
    """The check of the merge job (both routes; the IPOPT route takes 5-20 s: done once)."""
    return check(job)


@pytest.fixture(scope="module")
def slow_job() -> VerifyJob:
    """A game large enough that its check takes a minute (N = 4, n = 32, full-rank noise, T = 30)."""
    game = random_game(np.random.default_rng(3), N=4, n=32, m=2, T=30, theta_range=(0.0, 0.2))
    ric = solve_riccati(game)
    return VerifyJob("default", "ego", 1, game, np.asarray(ric.strategy.P), game.theta, ())


def test_the_planner_game_is_checked_as_it_is(job, report):
    """The planner's game with x0_cov = 0 and the thetas used: ok by both routes, with figures
    inside the tolerances. (The former check added x0_cov = 1e-2 I to the game, which broke this
    game's initial-state term down, step -1: the saddle route adds nothing to the game, the IPOPT
    route adds its identification covariance far inside that bound.)"""
    game = job.game
    assert not np.any(game.x0_cov) and np.array_equal(game.theta, job.theta)
    with pytest.raises(BreakdownError) as err:
        solve_riccati(game.with_(x0_cov=1e-2 * np.eye(game.n)))
    assert err.value.step == -1
    rep = report
    assert rep.status == "ok", rep.reason
    assert rep.players == 2 and rep.states == 8 and rep.ibr_iterations == 1
    saddle, ipopt = rep.route("saddle"), rep.route("ipopt")
    assert [r.name for r in rep.routes] == ["saddle", "ipopt"] and saddle.status == ipopt.status == "ok"
    assert saddle.max_abs_gain_diff <= 1e-9 and saddle.max_abs_offset_diff <= 1e-8
    assert max(map(abs, saddle.nash_gap_rel)) <= 1e-12
    # IPOPT from zero gains: measured 2e-9 .. 5e-9 on this game (tol 1e-12, acceptable 1e-9)
    assert ipopt.max_abs_gain_diff <= 1e-7 and max(map(abs, ipopt.nash_gap_rel)) <= 1e-12
    # never started at the Riccati gains: every best response took IPOPT iterations of its own
    assert len(ipopt.ipopt_iterations) == 2 and min(ipopt.ipopt_iterations) >= 5
    s_star = 1.0 / max(float(t) * np.linalg.eigvalsh(z).max()
                       for t, z in zip(game.theta, initial_cost_to_go(game, solve_riccati(game).strategy)))
    assert 0 < ipopt.x0_cov_scale <= 0.1 * s_star * (1 + 1e-12)  # far inside the x0 term's bound
    # the report's own figures are the worst of the two routes
    assert rep.max_abs_gain_diff == max(saddle.max_abs_gain_diff, ipopt.max_abs_gain_diff)
    assert rep.max_abs_traj_diff_m <= 1e-6 and rep.risk_diff_rel <= 1e-9
    assert rep.ipopt_iterations == ipopt.ipopt_iterations and rep.x0_cov_scale == ipopt.x0_cov_scale
    assert decode_verify(encode_verify(rep)) == rep


def test_the_highway_game_of_16_states_is_checked():
    """The issue's 'always skipped: too large' game: the ego and 3 humans on the 4-lane highway."""
    job = planner_job(HIGHWAY, (VehicleState("ego", "ego", 400.0, -1.6, 24.0, 0.0),
                                VehicleState("h0", "human", 388.0, -1.6, 26.0, 0.0),
                                VehicleState("h1", "human", 405.0, 1.6, 25.0, 0.0),
                                VehicleState("h2", "human", 415.0, -4.8, 22.0, 0.0)), 0.5)
    rep = check(job)
    assert rep.status == "ok", rep.reason
    assert (rep.players, rep.states) == (4, 16) and rep.max_abs_gain_diff <= 1e-9
    assert max(map(abs, rep.nash_gap_rel)) <= 1e-12 and rep.risk_diff_rel <= 1e-9
    # above the IPOPT route's size limit (8): that route says so, the saddle route checks
    ipopt = rep.route("ipopt")
    assert ipopt.status == "skipped" and ipopt.reason == "too large: 16 states > 8" and ipopt.max_abs_gain_diff is None
    assert rep.route("saddle").status == "ok" and rep.x0_cov_scale is None and rep.ipopt_iterations == ()


def test_a_strategy_that_is_not_an_equilibrium_disagrees(job):
    """The negative case: one player's gain at one step moved by 1e-3; its risks are the true
    ones, so only the best responses can tell. Both routes tell, each on its own."""
    ric = solve_riccati(job.game)
    P = ric.strategy.P.copy()
    P[10, 2, 0] += 1e-3  # player h1, longitudinal control, on the ego's x
    bad = Strategy(P, ric.strategy.alpha)
    rep = cross_check(job.game, bad, exact_risk_sequential(job.game, bad), job.positions)
    assert rep.status == "disagree"
    assert "gain difference" in rep.reason and "Nash gap" in rep.reason
    assert rep.max_abs_gain_diff > 1e-6 and max(rep.nash_gap_rel) > 1e-8 and rep.nash_gap[1] > 0
    # a best response never does worse than the strategy it replaces (the ego's changes too: one
    # of its opponents' gains moved)
    assert min(rep.nash_gap_rel) >= -1e-12
    for route in rep.routes:
        assert route.status == "disagree" and "gain difference" in route.reason, route
        assert route.max_abs_gain_diff > 1e-6 and route.nash_gap_rel[1] > 1e-8
    assert "saddle: gain difference" in rep.reason and "ipopt: gain difference" in rep.reason


def test_a_breakdown_only_one_route_reports_is_published_as_a_disagreement(job):
    """The Riccati route claims finite risks; the exact evaluation breaks down: a real finding."""
    game = job.game.with_theta([1e3, 1e3])
    ric = solve_riccati(job.game)
    rep = cross_check(game, ric.strategy, ric.risk_cost, job.positions)
    assert rep.status == "disagree" and "breakdown only in the independent route" in rep.reason
    assert rep.max_abs_gain_diff is None and rep.nash_gap == ()


def test_a_game_other_than_the_solved_one_is_refused(job):
    P = job.P.copy()
    P[0, 0, 0] += 1e-6
    rep = check(VerifyJob(job.world, job.ego, job.step, job.game, P, job.theta, job.positions))
    assert rep.status == "failed" and "not the one the planner solved" in rep.reason
    rep = check(VerifyJob(job.world, job.ego, job.step, job.game, job.P, job.theta / 2, job.positions))
    assert rep.status == "failed" and "thetas" in rep.reason


# ------------------------------------------------------------------------------ the worker process
def _collect():
    got: queue.Queue = queue.Queue()
    return got, lambda rep: got.put(decode_verify(encode_verify(rep)))  # what a subscriber would decode


def test_the_worker_publishes_every_attempt_and_keeps_a_queue_of_one(slow_job):
    """While one check runs, one more waits; a third attempt is skipped (busy) at once; a game
    above the size limit is skipped (too large); at close the running one is cancelled and the
    waiting one skipped: every attempt gets its report."""
    got, publish = _collect()
    worker = VerifyWorker(VerifySettings(max_states=40), publish)
    job = slow_job

    def attempt(step):
        return VerifyJob("default", "ego", step, job.game, job.P, job.theta, job.positions)

    t0 = time.perf_counter()
    worker.submit(attempt(1))
    while worker._running is None:  # the dispatcher has handed it to the child
        time.sleep(0.01)
    worker.submit(attempt(2))
    worker.submit(attempt(3))
    assert time.perf_counter() - t0 < 2.0  # never waits for the check
    skipped = got.get(timeout=5)
    assert (skipped.step, skipped.status) == (3, "skipped") and skipped.reason.startswith("busy")
    assert skipped.max_abs_gain_diff is None and (skipped.players, skipped.states) == (4, 32)
    worker.close()
    rest = {}
    for _ in range(2):
        rep = got.get(timeout=5)
        rest[rep.step] = rep
    assert rest[1].status == "failed" and rest[1].reason.startswith("cancelled")
    assert rest[2].status == "skipped" and rest[2].reason == "the service is stopping"
    counts = worker.counts()
    assert {k: counts[k] for k in STATUSES} == {"ok": 0, "disagree": 0, "failed": 1, "skipped": 2}
    # no route ran: each counts the attempts with their own status
    assert all(counts[f"{r}_{k}"] == counts[k] for r in ("saddle", "ipopt") for k in STATUSES)
    with VerifyWorker(VerifySettings(max_states=16), publish) as small:
        small.submit(attempt(4))
        rep = got.get(timeout=5)
        assert rep.status == "skipped" and rep.reason.startswith("too large: 32 states > 16")
        assert small.counts()["skipped"] == 1


def test_the_worker_process_checks_a_game_and_takes_the_next_one(job):
    """The check really runs in the child, both routes; the IPOPT route runs in the child's own
    thread, so the next attempt is checked at once (saddle; its IPOPT route skipped, busy) and
    published before the first, whose report waits for IPOPT; then the IPOPT lane takes the next
    one (the ego alone, 4 states). Per-route counts."""
    got, publish = _collect()
    alone = planner_job(ROAD, (VehicleState("ego", "ego", 400.0, -4.8, 25.0, 0.0),), 0.5, 3)
    with VerifyWorker(VerifySettings(), publish) as worker:
        worker.submit(VerifyJob("default", "ego", 1, job.game, job.P, job.theta, job.positions))
        t_end = time.perf_counter() + 120
        while worker._pending is None:  # step 1's saddle route is done, its IPOPT route runs
            assert time.perf_counter() < t_end and got.empty()
            time.sleep(0.01)
        worker.submit(VerifyJob("default", "ego", 2, job.game, job.P, job.theta, job.positions))
        first, second = got.get(timeout=120), got.get(timeout=120)
        assert (first.step, first.status) == (2, "ok"), first.reason
        ipopt = first.route("ipopt")
        assert ipopt.status == "skipped" and ipopt.reason == "busy: the IPOPT route checks step 1"
        assert first.route("saddle").status == "ok" and first.max_abs_gain_diff <= 1e-9
        assert (second.step, second.status) == (1, "ok"), second.reason
        assert [(r.name, r.status) for r in second.routes] == [("saddle", "ok"), ("ipopt", "ok")]
        assert second.max_abs_gain_diff <= 1e-6 and max(second.nash_gap_rel) <= 1e-8
        assert len(second.ipopt_iterations) == 2 and second.ms >= second.route("ipopt").ms
        worker.submit(VerifyJob("default", "ego", 3, alone.game, alone.P, alone.theta, alone.positions))
        third = got.get(timeout=120)
        assert (third.step, third.status) == (3, "ok") and third.route("ipopt").status == "ok", third.reason
        counts = worker.counts()
        assert {k: counts[k] for k in STATUSES} == {"ok": 3, "disagree": 0, "failed": 0, "skipped": 0}
        assert (counts["saddle_ok"], counts["ipopt_ok"], counts["ipopt_skipped"]) == (3, 2, 1)


def test_close_mid_ipopt_publishes_the_other_routes_and_the_cancelled_one(job):
    """Closing while the IPOPT route runs: the child is terminated (within the bound) and the
    attempt is published with its saddle figures and the IPOPT route ``failed: cancelled``."""
    got, publish = _collect()
    worker = VerifyWorker(VerifySettings(stop_timeout_s=2.0), publish)
    worker.submit(VerifyJob("default", "ego", 1, job.game, job.P, job.theta, job.positions))
    t_end = time.perf_counter() + 120
    while worker._pending is None:
        assert time.perf_counter() < t_end
        time.sleep(0.01)
    proc = worker._proc
    t0 = time.perf_counter()
    worker.close()
    assert time.perf_counter() - t0 < 3 * 2.0 and not proc.is_alive()
    rep = got.get(timeout=1)
    assert rep.status == "failed" and rep.reason == "ipopt: cancelled: the service is stopping (during the ipopt route)"
    assert rep.route("saddle").status == "ok" and rep.route("ipopt").status == "failed"
    assert rep.max_abs_gain_diff <= 1e-9  # the saddle route's figures


def test_a_check_beyond_its_time_budget_is_cancelled_and_reported(slow_job):
    got, publish = _collect()
    with VerifyWorker(VerifySettings(max_states=40, budget_s=0.3, stop_timeout_s=2.0), publish) as worker:
        worker.submit(slow_job)
        rep = got.get(timeout=30)
        assert rep.status == "failed" and "time budget of 0.3 s exceeded" in rep.reason
        assert worker.counts()["failed"] == 1


def test_close_mid_check_cancels_it_within_a_bound(slow_job):
    got, publish = _collect()
    job = slow_job
    worker = VerifyWorker(VerifySettings(max_states=40, stop_timeout_s=2.0), publish)
    worker.submit(job)
    time.sleep(0.5)
    proc = worker._proc
    t0 = time.perf_counter()
    worker.close()
    assert time.perf_counter() - t0 < 3 * 2.0
    rep = got.get(timeout=1)
    assert rep.status == "failed" and rep.reason.startswith("cancelled")
    assert not proc.is_alive()
    worker.submit(job)  # after close: skipped, never queued
    assert got.get(timeout=1).reason == "the service is stopping"


def test_the_initial_cost_to_go_gives_the_breakdown_bound_of_the_initial_state_term(job):
    """ibr.initial_cost_to_go against the dense Gaussian integral (eq. (2) of solvers/ibr.py):
    with x0_cov = s I the criterion is finite just below s* = 1 / max_i theta_i lam_max(Z^i_0)
    and breaks down in the x0_cov block just above it."""
    from riskgame.solvers.ibr import exact_risk_stacked

    game = job.game
    ric = solve_riccati(game)
    Z0 = initial_cost_to_go(game, ric.strategy)
    s_star = 1.0 / max(float(t) * np.linalg.eigvalsh(z).max() for t, z in zip(game.theta, Z0))
    assert np.all(np.isfinite(exact_risk_stacked(game.with_(x0_cov=0.99 * s_star * np.eye(game.n)), ric.strategy)))
    with pytest.raises(BreakdownError, match="x0_cov"):
        exact_risk_stacked(game.with_(x0_cov=1.01 * s_star * np.eye(game.n)), ric.strategy)
