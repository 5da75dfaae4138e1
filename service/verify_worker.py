"""The live cross-check of the planner service's Riccati solutions, in a process of its own.

Every k-th plan the planner hands the LQ game it solved to :class:`VerifyWorker`, which checks it
in a spawned process and publishes one ``riskgame.verify/1`` report per attempt:

* ``ok`` / ``disagree``: the figures (gain difference, Nash gap absolute and relative, risk
  agreement, time), overall and per route (``routes``: ``saddle``, ``ipopt``); ``disagree``
  names the route and what is beyond tolerance, or which route alone broke down;
* ``failed``: the check could not be carried out (a best response is not unique, IPOPT did not
  converge, the time budget ran out, the worker died, the service stopped mid-check), with the
  reason;
* ``skipped``: not attempted, with the reason (``busy``: a check runs and the queue of one holds
  the next; ``too large``: more states than the configured limit; no game: a fallback plan).

What is checked (:func:`check`)
-------------------------------
Exactly the game the planner solved: ``IleqResult.lq_game`` is the last LQ approximation the
Riccati core solved, with the thetas it was solved with (after any breakdown shrinking). The
check re-solves it by Riccati and first asserts the gains equal the planner's ``IleqResult.P``
(else the game is not the one solved: ``failed``). Then, by routes that share no code with the
Riccati recursion:

1. the exact risk ``J^i`` of the Riccati strategies in the planner's game as it is
   (``x0_cov = 0``), by the sequential Gaussian integration of the fixed closed loop
   (:func:`riskgame.solvers.ibr.exact_risk_sequential`); a breakdown here, which the Riccati
   route did not report, is a real finding: ``disagree``;
2. route ``saddle``: each player's best response to the others' Riccati strategies by
   risk-sensitive certainty equivalence (:mod:`riskgame.solvers.saddle`): for every step t, the
   stationary point of the player's whole-horizon stress (its cost minus the noise penalty
   ``|v|^2 / (2 theta)``) over its own remaining controls and the noise sequence, one linear
   solve per step; the affine map ``x_t -> u_t`` of that point is the best-response feedback
   ``-P_t x_t - alpha_t``. Then the gain difference, and the Nash gap ``J^i(Riccati) -
   J^i(player i deviates to its best response)``, both risks by 1.'s exact integration; a best
   response whose risk breaks down, or whose stress has the wrong inertia (not a minimum in the
   player's controls and a maximum in the noise), while the Riccati route solved the game, is a
   ``disagree``. No start point, no identification term: each step's gains solve a linear
   system built from the game data and the *others'* gains only, for every state.
3. route ``ipopt`` (the Riccati-vs-CasADi comparison): each player's best response to the
   others' Riccati strategies by CasADi/IPOPT (:class:`riskgame.solvers.ibr.BestResponseSolver`:
   the exact risk as an NLP in the player's gains, exact Hessian, tol 1e-12), **started at zero
   gains**, never at the player's own Riccati gains (ibr's start logic sees a profile whose
   player-i gains are zero: zero gains if their risk is finite, else its continuation in theta
   from 0), so IPOPT really solves (7-49 iterations per player on the planner's games), not
   just confirms KKT at the handed point. IPOPT compares gains only where the state has mass,
   so this route (alone) solves the game with an identification covariance ``x0_cov = s I``,
   ``s = min(ipopt_x0_cov, ipopt_x0_tilt / max_{theta_i > 0} theta_i lam_max(Z^i_0))`` (``Z^i_0``: the
   cost-to-go of the Riccati profile, :func:`identification_scale`), i.e. at most a tenth of
   the x0 term's breakdown bound (there is none for theta_i <= 0): the feedback best response does not depend on ``x0_cov`` (dynamic
   programming: it is optimal for every initial state), the risk criterion of the planner's
   game is not changed (the gaps are evaluated in the game as it is, ``x0_cov = 0``). Gain
   difference and Nash gap as in 2. IPOPT not converging is ``failed`` (no verdict), unless it
   found a response better than the Riccati strategy (``disagree``). Games above
   ``ipopt_max_states`` are checked by 2. alone; the ``ipopt`` route reports ``skipped (too
   large: n states > limit)``.

Verdict: a route is ``ok`` when ``max |P_riccati - P_br| <= gain_tol`` (1e-6) and every
``|gap_i| / (1 + |J^i|) <= gap_rtol`` (1e-8); the report is ``ok`` only when every route that
ran is ``ok`` and the two risk evaluations agree to ``risk_rtol``; ``disagree`` when a route
disagrees (the reason names it: ``ipopt: gain difference ...``), else ``failed`` when a route
failed. The report's top-level figures are the worst of the routes that produced figures (within
tolerance iff every route is). Both routes reach the same tolerances; no per-route tolerance.
Measured (planner games, T = 30): saddle gain differences 1e-15 .. 4e-13, relative gaps below
2e-15; IPOPT from zero gains 3e-11 .. 5e-9 in the gains, 1e-9 .. 1e-8 in the offsets, relative
gaps below 1e-15 (``benchmarks/verify_live.py``, ``benchmarks/results/verify_live*.json``).

The process
-----------
A check is CPU work that must never delay planning (and the former IPOPT check, run in a daemon
thread, held the GIL and crashed the interpreter at teardown), so it runs in a
``multiprocessing`` *spawn* child (SIGINT ignored: the parent decides when it stops; one BLAS
thread, so that it takes one core at most; its niceness is a setting). The parent never blocks
the planning thread: :meth:`VerifyWorker.submit` only puts the job in a queue of one (full:
``skipped (busy)``); a dispatcher thread hands it to the child while none runs, waits for the
answer within ``budget_s`` and publishes. On :meth:`VerifyWorker.close` (SIGTERM/SIGINT of
``riskgame serve``) a check in flight is cancelled by terminating the child (its report says
``failed: cancelled``, and names the route it was in: the child tells the parent as each route
starts; IPOPT is stopped mid-solve the same way), an idle child is asked to exit, and the wait
for either is bounded.

The IPOPT lane. The IPOPT route takes seconds where the saddle route takes milliseconds, so it
runs in a thread of its own in the child (CasADi releases the GIL while IPOPT runs: the
child's main thread measured at most 55 ms late): the child answers the check with the saddle
route's report and a mark that the IPOPT route follows; the parent holds that report, takes the
next attempts meanwhile (checked by the saddle route; their IPOPT route ``skipped (busy: the
IPOPT route checks step k)``) and publishes the held report, verdict taken again with the IPOPT
route, when it ends. So every attempt is checked by the saddle route and the IPOPT route checks
as many as its speed allows; a report with an IPOPT route can come after later attempts' reports
(each names its step). Stopping, the held report is published with its saddle figures and the
IPOPT route ``failed: cancelled``; an IPOPT route beyond ``budget_s`` restarts the child. While
both lanes run, the child can use two cores (the saddle checks are short).

Cost (T = 30, one BLAS thread in the worker, 2 cores shared with other jobs; live runs): the
saddle route of the highway game, 4 players and 16 states, takes 0.16-0.4 s median (0.23-0.64 s
max, by the machine's load); 2 players and 8 states 0.04-0.11 s; 8 players and 32 states 2.0 s
median, 2.7 s max. The IPOPT route builds its NLP once per shape ``(n, m_i, T)`` and process (the
worker keeps it): n = 8 about 2-4 s, n = 12 about 14 s (and 1.5 GB); then n = 8 (ego and one
human) 2-5 s per player, a whole 2-player check 4-7 s (up to 18 s on a loaded machine); n = 12 (3
players) 15-21 s per player, about 55 s a check. Hence ``ipopt_max_states`` = 8 by default. Live
(``benchmarks/results/verify_live*.json``, a loaded machine, ``--verify-every 20`` in real
time): the IPOPT route checked 2-player games in 6.6-10 s median (17-19 s max), 16-19 % of the
2-player attempts (the saddle route all of them), every one ``ok``; 12 states did not fit (the
default budget cancelled it; with 400 s the ego's best response hit IPOPT's 40 s limit). A
check that comes while one runs and another waits is skipped (busy), by design.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from riskgame.solvers.lq_game import LQGame

from .codec import VERIFY_STATUSES, VerifyReport, VerifyRoute

_LOG = logging.getLogger(__name__)

#: the independent routes of the check, in the order they run
ROUTES = ("saddle", "ipopt")


@dataclass(frozen=True)
class VerifySettings:
    """Settings of the live cross-check."""

    max_states: int = 32  # games with more states are skipped (cost grows ~ n^4; live: n = 16 0.2 s, n = 32 2-3 s)
    budget_s: float = 120.0  # [s] a check running longer is cancelled and reported failed
    gain_tol: float = 1e-6  # ok needs max |P_riccati - P_br| <= this (P in 1/s2 and 1/s)
    gap_rtol: float = 1e-8  # ok needs every Nash gap <= this * (1 + |J^i|)
    risk_rtol: float = 1e-9  # ok needs |J^i Riccati - J^i exact| <= this * (1 + |J^i|)
    ipopt_max_states: int = 8  # the IPOPT route runs on games up to this many states (larger: skipped, too large;
    #                            measured: n = 8 about 4 s per check, n = 12 about 70 s with its first build)
    ipopt_budget_s: float | None = None  # [s] the IPOPT route starts no further best response after this long
    #                                      (None: 3/4 of budget_s, so that it ends before the check is cancelled)
    ipopt_solve_s: float = 40.0  # [s] IPOPT's max_wall_time for one best response
    ipopt_x0_cov: float = 10.0  # [m2, (m/s)2] identification covariance s I of the IPOPT route, at most this
    #                            (large against the mean state's spread over the horizon: 1e-2 left 9e-7
    #                            in the gains of a highway game with 19 1/s gains, 10 left 1.2e-9)
    ipopt_x0_tilt: float = 0.1  # s is cut so that |theta_i| s lam_max(Z^i_0) <= this (breakdown at 1)
    stop_timeout_s: float = 3.0  # [s] at shutdown, wait this long for the worker process to end
    nice: int = 0  # added to the worker process's niceness (> 0 yields the CPU to planning on a
    #                one-core machine; on a loaded machine it starves the check)

    def __post_init__(self):
        if self.max_states < 1 or not self.budget_s > 0 or self.ipopt_max_states < 0 \
                or (self.ipopt_budget_s is not None and not self.ipopt_budget_s > 0) \
                or not self.ipopt_solve_s > 0 or not self.ipopt_x0_cov > 0 or not 0 < self.ipopt_x0_tilt < 1:
            raise ValueError("verify settings: max_states >= 1, budget_s > 0, ipopt_max_states >= 0, ipopt_budget_s > 0, "
                             "ipopt_solve_s > 0, ipopt_x0_cov > 0, 0 < ipopt_x0_tilt < 1")


@dataclass(frozen=True)
class VerifyJob:
    """One plan's game to check.

    game: the LQ game the planner solved (``IleqResult.lq_game``); P [T, M, n]: the planner's
    gains (``IleqResult.P``); theta [N]: the thetas it used; positions: state columns of the
    players' x/y positions (for the trajectory difference).
    """

    world: str
    ego: str
    step: int
    game: LQGame
    P: np.ndarray
    theta: np.ndarray
    positions: tuple[int, ...]


def job_from_outcome(world: str, ego: str, step: int, outcome) -> VerifyJob | None:
    """The job for a ``planner.core.PlanOutcome``; ``None`` if no game was solved (a fallback)."""
    res = outcome.result
    if res is None or res.lq_game is None or outcome.plan.solver.fallback:
        return None
    from riskgame.models.dynamics import NX, PX, PY

    pos = tuple(NX * k + c for k in range(res.lq_game.N) for c in (PX, PY))
    return VerifyJob(world, ego, step, res.lq_game, np.asarray(res.P), np.asarray(res.theta), pos)


def _one_line(text: object, limit: int = 300) -> str:
    s = " ".join(str(text).split())
    return s if len(s) <= limit else s[:limit - 3] + "..."


def check(job: VerifyJob, settings: VerifySettings = VerifySettings(),
          on_route: Callable[[str], None] | None = None, ipopt=None) -> VerifyReport:
    """Cross-check one solved game (module docstring); never raises for numerical trouble.
    ``on_route(name)`` is called as each route starts (the worker tells the service); ``ipopt``:
    see :func:`cross_check`."""
    from riskgame.solvers.lq_game import BreakdownError, NonUniqueEquilibriumError
    from riskgame.solvers.riccati import solve_riccati

    t0 = time.perf_counter()
    game = job.game
    base = dict(world=job.world, ego=job.ego, step=job.step, players=game.N, states=game.n)

    def bare(status, reason):
        return VerifyReport(max_abs_gain_diff=None, max_abs_traj_diff_m=None, nash_gap=(), ibr_iterations=None,
                            ms=(time.perf_counter() - t0) * 1e3, status=status, reason=_one_line(reason), **base)

    if not np.array_equal(game.theta, job.theta):
        return bare("failed", f"the game's thetas {game.theta.tolist()} are not the ones used {job.theta.tolist()}")
    try:
        ric = solve_riccati(game)
    except (BreakdownError, NonUniqueEquilibriumError) as exc:
        return bare("failed", f"re-solving the planner's game: {exc}")
    scale = max(1.0, float(np.abs(job.P).max(initial=0.0)))
    if job.P.shape != ric.strategy.P.shape or np.abs(ric.strategy.P - job.P).max() > 1e-12 * scale:
        return bare("failed", "the game is not the one the planner solved (its Riccati gains differ from the plan's)")
    return cross_check(game, ric.strategy, ric.risk_cost, job.positions, settings, t0=t0, on_route=on_route,
                       ipopt=ipopt, **base)


def _verdict(dP: float, gap_rel: tuple[float, ...], settings: VerifySettings) -> list[str]:
    """What is beyond tolerance in one route's figures (empty: within)."""
    beyond = []
    if not dP <= settings.gain_tol:
        beyond.append(f"gain difference {dP:.3g} > {settings.gain_tol:g}")
    if not max((abs(g) for g in gap_rel), default=0.0) <= settings.gap_rtol:
        beyond.append(f"Nash gap {max(gap_rel, key=abs):.3g} relative, beyond {settings.gap_rtol:g}")
    return beyond


def _saddle_route(game: LQGame, strategy, J: np.ndarray, settings: VerifySettings):
    """Route ``saddle`` (module docstring, 2.): its :class:`VerifyRoute` and the profile of every
    player's best response (``None`` without figures)."""
    from riskgame.solvers import ibr, saddle
    from riskgame.solvers.lq_game import BreakdownError

    t0 = time.perf_counter()

    def bare(status, reason):
        return VerifyRoute("saddle", status, _one_line(reason), ms=(time.perf_counter() - t0) * 1e3), None

    try:
        brs = saddle.best_responses(game, strategy)
    except saddle.SingularStressError as exc:
        return bare("failed", f"best responses: {exc}")
    except (ArithmeticError, ValueError, np.linalg.LinAlgError) as exc:
        return bare("failed", f"best responses: {type(exc).__name__}: {exc}")
    not_saddle = [b.player for b in brs if not b.saddle]
    if not_saddle:
        return bare("disagree", f"players {not_saddle}: the stationary point of the stress is not a best response "
                                "(wrong inertia): the best-response problem is ill-posed, the Riccati route solved it")
    dP = da = 0.0
    profile, gap = strategy, []
    for b in brs:
        P_i, a_i = strategy.player(game, b.player)
        dP = max(dP, float(np.abs(b.P - P_i).max()))
        da = max(da, float(np.abs(b.alpha - a_i).max()))
        profile = b.apply(game, profile)
        try:
            J_dev = ibr.exact_risk_player(game, b.apply(game, strategy), b.player)
        except BreakdownError as exc:
            return bare("disagree", f"breakdown only in the independent route (player {b.player}'s best "
                                    f"response): {exc}")
        gap.append(float(J[b.player] - J_dev))
    gap_rel = tuple(g / (1.0 + abs(float(J[i]))) for i, g in enumerate(gap))
    beyond = _verdict(dP, gap_rel, settings)
    return VerifyRoute("saddle", "disagree" if beyond else "ok", "; ".join(beyond) or None, max_abs_gain_diff=dP,
                       max_abs_offset_diff=da, nash_gap=tuple(gap), nash_gap_rel=gap_rel,
                       ms=(time.perf_counter() - t0) * 1e3), profile


def identification_scale(game: LQGame, strategy, settings: VerifySettings) -> float:
    """``s`` of the IPOPT route's identification covariance ``x0_cov = s I`` [m2, (m/s)2]:
    ``settings.ipopt_x0_cov``, reduced so that ``theta_i s lam_max(Z^i_0) <= ipopt_x0_tilt``
    for every player with ``theta_i > 0`` (``Z^i_0``: the cost-to-go of the Riccati profile; the
    x0 term breaks down at 1, and never for ``theta_i <= 0``), i.e. far inside the bound. The
    feedback gains do not depend on it."""
    from riskgame.solvers import ibr

    Z0 = ibr.initial_cost_to_go(game, strategy)
    tilt = max(max(float(game.theta[i]), 0.0) * float(np.linalg.eigvalsh(Z0[i]).max()) for i in range(game.N))
    s = settings.ipopt_x0_cov
    return s if tilt * s <= settings.ipopt_x0_tilt else settings.ipopt_x0_tilt / tilt


def _ipopt_route(game: LQGame, strategy, J: np.ndarray, settings: VerifySettings):
    """Route ``ipopt`` (module docstring, 3.): its :class:`VerifyRoute` and the profile of every
    player's best response (``None`` without figures)."""
    from riskgame.solvers import ibr
    from riskgame.solvers.lq_game import BreakdownError

    t0 = time.perf_counter()
    if game.n > settings.ipopt_max_states:
        return VerifyRoute("ipopt", "skipped", f"too large: {game.n} states > {settings.ipopt_max_states}",
                           ms=0.0), None
    s = identification_scale(game, strategy, settings)
    g_id = game.with_(x0_cov=s * np.eye(game.n))
    options = {"max_wall_time": settings.ipopt_solve_s}
    dP = da = 0.0
    profile, gap, iters, problems = strategy, [], [], []

    def route(status, reason, figures=True):
        gap_rel = tuple(g / (1.0 + abs(float(J[i]))) for i, g in enumerate(gap))
        more = dict(max_abs_gain_diff=dP, max_abs_offset_diff=da, nash_gap=tuple(gap), nash_gap_rel=gap_rel) \
            if figures else {}
        return VerifyRoute("ipopt", status, _one_line(reason) if reason else None, ms=(time.perf_counter() - t0) * 1e3,
                           ipopt_iterations=tuple(iters), x0_cov_scale=s, **more)

    budget = 0.75 * settings.budget_s if settings.ipopt_budget_s is None else settings.ipopt_budget_s
    for i in range(game.N):
        if time.perf_counter() - t0 > budget:
            return route("failed", f"time budget of {budget:g} s exceeded after {i} of {game.N} players",
                         figures=False), None
        P_i, a_i = strategy.player(game, i)
        start = strategy.replace_player(game, i, np.zeros_like(P_i), np.zeros_like(a_i))  # not the Riccati gains
        try:
            br = ibr.BestResponseSolver(g_id, i, options)(start)
        except BreakdownError as exc:
            return route("failed", f"player {i}: no start with finite risk from zero gains ({exc})",
                         figures=False), None
        iters.append(int(br.iterations))
        if not br.success:
            problems.append(f"player {i}: IPOPT {br.status}")
        dP = max(dP, float(np.abs(br.P - P_i).max()))
        da = max(da, float(np.abs(br.alpha - a_i).max()))
        profile = br.apply(game, profile)
        try:
            J_dev = ibr.exact_risk_player(game, br.apply(game, strategy), i)
        except BreakdownError as exc:
            return route("disagree", f"breakdown only in the independent route (player {i}'s IPOPT best "
                                     f"response): {exc}", figures=False), None
        gap.append(float(J[i] - J_dev))
    gap_rel = tuple(g / (1.0 + abs(float(J[i]))) for i, g in enumerate(gap))
    beyond = _verdict(dP, gap_rel, settings)
    if problems:  # not converged: only a better response than the Riccati strategy is a finding
        better = [i for i, g in enumerate(gap_rel) if g > settings.gap_rtol]
        if better:
            return route("disagree", f"players {better} do better than their Riccati strategy by deviating "
                                     f"(relative gap up to {max(gap_rel):.3g}); " + "; ".join(problems)), profile
        return route("failed", "; ".join(problems)), profile
    return route("disagree" if beyond else "ok", "; ".join(beyond)), profile


def _traj_diff(game: LQGame, strategy, profile, positions: tuple[int, ...]) -> float:
    """[m] max |mean position under ``strategy`` - under ``profile``| over the ``positions`` columns."""
    from riskgame.solvers import ibr

    cols = list(positions)
    x_ric, _ = ibr.mean_path(game, strategy)
    return float(np.max(np.abs(x_ric[:, cols] - ibr.mean_path(game, profile)[0][:, cols]), initial=0.0))


#: what a route gives the verdict: its report, and the trajectory difference of its profile [m]
RouteResult = tuple[VerifyRoute, "float | None"]


def assemble(base: dict, results: list[RouteResult], risk_rel: float, settings: VerifySettings,
             ms: float) -> VerifyReport:
    """The report of the routes' results (module docstring, Verdict): ``disagree`` if a route
    disagrees or the risks differ, else ``failed`` if a route failed, else ``ok``; its figures
    are the worst of the routes with figures. ``base``: world, ego, step, players, states."""
    routes = tuple(r for r, _ in results)
    beyond = [f"{r.name}: {r.reason}" for r in routes if r.status == "disagree"]
    if not risk_rel <= settings.risk_rtol:
        beyond.append(f"risk of the Riccati strategies differs by {risk_rel:.3g} relative > {settings.risk_rtol:g}")
    failed = [f"{r.name}: {r.reason}" for r in routes if r.status == "failed"]
    status = "disagree" if beyond else "failed" if failed else "ok"
    reason = _one_line("; ".join(beyond + failed)) or None
    ran = [(r, traj) for r, traj in results if r.max_abs_gain_diff is not None]
    ipopt = next((r for r in routes if r.name == "ipopt"), None)
    more = {} if ipopt is None else {"x0_cov_scale": ipopt.x0_cov_scale, "ipopt_iterations": ipopt.ipopt_iterations}
    if not ran:
        return VerifyReport(max_abs_gain_diff=None, max_abs_traj_diff_m=None, nash_gap=(), ibr_iterations=None, ms=ms,
                            status=status, reason=reason, risk_diff_rel=risk_rel, routes=routes, **more, **base)
    n_players = len(ran[0][0].nash_gap)
    return VerifyReport(
        max_abs_gain_diff=max(r.max_abs_gain_diff for r, _ in ran), max_abs_traj_diff_m=max(t for _, t in ran),
        nash_gap=tuple(max((r.nash_gap[i] for r, _ in ran), key=abs) for i in range(n_players)),
        ibr_iterations=1, ms=ms, status=status, reason=reason,
        nash_gap_rel=tuple(max((r.nash_gap_rel[i] for r, _ in ran), key=abs) for i in range(n_players)),
        max_abs_offset_diff=max(r.max_abs_offset_diff for r, _ in ran), risk_diff_rel=risk_rel, routes=routes,
        **more, **base)


def with_route(report: VerifyReport, result: RouteResult, settings: VerifySettings) -> VerifyReport:
    """``report`` (of the routes run so far) with one more route's result, the verdict taken again."""
    done = [(r, report.max_abs_traj_diff_m if r.max_abs_gain_diff is not None else None) for r in report.routes]
    base = dict(world=report.world, ego=report.ego, step=report.step, players=report.players, states=report.states)
    ms = report.ms + (result[0].ms or 0.0)
    return assemble(base, done + [result], report.risk_diff_rel, settings, ms)


def cross_check(game: LQGame, strategy, J_riccati: np.ndarray, positions: tuple[int, ...],
                settings: VerifySettings = VerifySettings(), *, t0: float | None = None,
                on_route: Callable[[str], None] | None = None,
                ipopt: str | Callable[[Callable[[], RouteResult]], None] | None = None, **base) -> VerifyReport:
    """Steps 1-3 of the module docstring for any strategy profile claimed to be the feedback Nash
    equilibrium of ``game`` with risks ``J_riccati`` [N] (:func:`check` passes the Riccati
    solution). ``base``: world, ego, step, players, states of the report; ``on_route(name)``:
    called as each route starts.

    ``ipopt``: ``None`` runs the IPOPT route here; a text skips it with that reason (``busy:
    ...``); a callable is handed the route as a function (returning its :data:`RouteResult`) to
    run later -- the report then holds the saddle route alone, and :func:`with_route` completes it.
    """
    from riskgame.solvers import ibr
    from riskgame.solvers.lq_game import BreakdownError

    t0 = time.perf_counter() if t0 is None else t0
    base = {"world": "default", "ego": "ego", "step": 0, "players": game.N, "states": game.n, **base}
    try:  # 1: exact risk of the Riccati strategies in the planner's own game
        J = ibr.exact_risk_sequential(game, strategy)
    except BreakdownError as exc:
        return VerifyReport(max_abs_gain_diff=None, max_abs_traj_diff_m=None, nash_gap=(), ibr_iterations=None,
                            ms=(time.perf_counter() - t0) * 1e3, status="disagree",
                            reason=_one_line(f"breakdown only in the independent route (the Riccati route solved "
                                             f"it): {exc}"), **base)
    risk_rel = float(np.max(np.abs(J_riccati - J) / (1.0 + np.abs(J))))

    def run(name, route_fn, announce=True):
        def go() -> RouteResult:
            if on_route is not None and announce:
                on_route(name)
            route, profile = route_fn(game, strategy, J, settings)
            return route, None if profile is None else _traj_diff(game, strategy, profile, positions)
        return go

    results = [run("saddle", _saddle_route)()]
    ipopt_run = run("ipopt", _ipopt_route)
    if ipopt is None or game.n > settings.ipopt_max_states:  # too large: the route says so itself, now
        results.append(ipopt_run())
    elif isinstance(ipopt, str):
        results.append((VerifyRoute("ipopt", "skipped", _one_line(ipopt), ms=0.0), None))
    else:
        ipopt(run("ipopt", _ipopt_route, announce=False))  # runs elsewhere: its caller knows when
    return assemble(base, results, risk_rel, settings, (time.perf_counter() - t0) * 1e3)


# --------------------------------------------------------------------------------- the process
def _worker_main(conn, nice: int) -> None:
    """The child: answer each (job, settings) with a report until told to stop (``None``) or the
    parent is gone. SIGINT is the parent's to handle (a Ctrl-C reaches the whole process group).
    One BLAS thread: the check takes one core at most (measured on the loaded 2-core machine: a
    16-state check 0.35-0.45 s with one thread, 2-34 s with OpenBLAS's default pool)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if nice > 0:
        try:
            os.nice(nice)
        except OSError:
            pass
    import scipy.linalg  # noqa: F401 -- loads scipy's own BLAS, which the limit must see
    from threadpoolctl import threadpool_limits

    from riskgame.solvers import ibr, saddle  # noqa: F401 -- imported (CasADi too) before the first job
    from riskgame.solvers.riccati import warm_up

    threadpool_limits(1)  # applies to the BLAS libraries loaded by now (numpy's and scipy's)
    warm_up()  # load the kernels before the first job
    send_lock = threading.Lock()

    def send(msg) -> bool:
        try:
            with send_lock:  # two threads answer: the checks' and the IPOPT route's
                conn.send(msg)
            return True
        except (BrokenPipeError, OSError):
            return False

    lanes: list[threading.Thread] = []

    def ipopt_lane(job: VerifyJob, run) -> None:
        """The IPOPT route of ``job``, in a thread of its own: the next checks need not wait."""
        def body():
            try:
                result = run()
            except Exception as exc:  # noqa: BLE001 -- any failure of the route is its report
                result = (VerifyRoute("ipopt", "failed", _one_line(f"{type(exc).__name__}: {exc}")), None)
            send(("ipopt", (job.world, job.ego, job.step), result))
        lanes[:] = [t for t in lanes if t.is_alive()]
        lanes.append(threading.Thread(target=body, name="riskgame-verify-ipopt", daemon=True))
        lanes[-1].start()

    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return
        if msg is None:  # asked to exit (the parent has no IPOPT route in flight): let a thread end
            for t in lanes:
                t.join(1.0)
            return
        job, settings, ipopt = msg  # ipopt: "lane" (run it in its thread) or the reason it is skipped
        deferred = []
        try:
            # unpickled arrays are writable, which numba types apart from the planner's read-only
            # ones: the Riccati kernels would be compiled anew in this process (55 s measured on a
            # loaded machine). LQGame makes its arrays read-only again.
            job = replace(job, game=job.game.with_())
            report = check(job, settings, on_route=lambda name: send(("route", name)),
                           ipopt=deferred.append if ipopt == "lane" else ipopt)
        except Exception as exc:  # noqa: BLE001 -- any failure of one check is that attempt's report
            deferred.clear()
            report = VerifyReport(job.world, job.ego, job.step, None, None, (), None, 0.0, status="failed",
                                  reason=_one_line(f"{type(exc).__name__}: {exc}"), players=job.game.N,
                                  states=job.game.n)
        if not send(("report", report, bool(deferred))):
            return
        for run in deferred:
            ipopt_lane(job, run)


class VerifyWorker:
    """Runs :func:`check` in a spawned process, one job at a time, and publishes every attempt.

    ``publish(report)`` is called from the worker's dispatcher thread (and from :meth:`submit`
    for skips) for every attempt. Use :meth:`close` (or the context manager) to stop.
    """

    def __init__(self, settings: VerifySettings, publish: Callable[[VerifyReport], None]):
        self.settings = settings
        self._publish_cb = publish
        self._ctx = multiprocessing.get_context("spawn")
        self._lock = threading.Condition()
        self._waiting: VerifyJob | None = None  # the queue of one
        self._running: VerifyJob | None = None  # in flight in the child
        self._route: str | None = None  # the route the child said it runs (for a cancelled check's report)
        self._t_run = 0.0  # [s] perf_counter when the running job was handed over
        # the IPOPT route in flight in the child's IPOPT thread: (job, its report so far, start)
        self._pending: tuple[VerifyJob, VerifyReport, float] | None = None
        self._stopping = False
        self._counts = {s: 0 for s in VERIFY_STATUSES} | {f"{r}_{s}": 0 for r in ROUTES for s in VERIFY_STATUSES}
        self._latest: VerifyReport | None = None
        self._proc = None
        self._conn = None
        self._start_process()  # in the background: imports take a moment, the first job waits for them
        self._thread = threading.Thread(target=self._dispatch, name="verify-dispatch", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------------------- intake
    def submit(self, job: VerifyJob) -> None:
        """Queue ``job`` if the worker is idle, else publish it as ``skipped (busy)``. Never blocks
        on the check."""
        if job.game.n > self.settings.max_states:
            self.skip(job.world, job.ego, job.step, f"too large: {job.game.n} states > {self.settings.max_states}",
                      players=job.game.N, states=job.game.n)
            return
        with self._lock:
            stopping, busy = self._stopping, self._waiting is not None
            if not (stopping or busy):
                self._waiting = job
                self._lock.notify_all()
        if stopping or busy:
            why = "the service is stopping" if stopping else "busy: a check runs and another waits"
            self.skip(job.world, job.ego, job.step, why, players=job.game.N, states=job.game.n)

    def skip(self, world: str, ego: str, step: int, reason: str, players: int = 0, states: int = 0) -> None:
        """Publish an attempt that was not carried out."""
        self._publish(VerifyReport(world, ego, step, None, None, (), None, 0.0, status="skipped",
                                   reason=_one_line(reason), players=players, states=states))

    def counts(self) -> dict:
        """Attempts per status (``ok``, ``disagree``, ``failed``, ``skipped``) and per route and
        status (``saddle_ok``, ..., ``ipopt_skipped``): what each attempt ended with for that
        route; an attempt that ended before the routes ran (skipped, failed, a breakdown of the
        Riccati profile's exact risk) counts with its own status for every route."""
        with self._lock:
            return dict(self._counts)

    def latest(self) -> VerifyReport | None:
        with self._lock:
            return self._latest

    def _publish(self, report: VerifyReport) -> None:
        with self._lock:
            self._counts[report.status] += 1
            by_route = {r.name: r.status for r in report.routes}
            for name in ROUTES:
                self._counts[f"{name}_{by_route.get(name, report.status)}"] += 1
            self._latest = report
        log = _LOG.info if report.status in ("ok", "skipped") else _LOG.warning
        log("step %d: cross-check %s%s", report.step, report.status, f" ({report.reason})" if report.reason else "")
        try:
            self._publish_cb(report)
        except Exception:  # noqa: BLE001 -- a transport error must not end the worker
            _LOG.exception("step %d: publishing the cross-check failed", report.step)

    # ------------------------------------------------------------------------------ process
    def _start_process(self) -> None:
        parent, child = self._ctx.Pipe(duplex=True)
        proc = self._ctx.Process(target=_worker_main, args=(child, self.settings.nice),
                                 name="riskgame-verify", daemon=True)
        proc.start()
        child.close()
        self._proc, self._conn = proc, parent

    def _end_process(self, cancel: bool) -> None:
        """Stop the child: ``cancel`` terminates it (a check in flight), else it is asked to exit.
        Waits at most ``stop_timeout_s`` before killing it."""
        proc, conn = self._proc, self._conn
        self._proc = self._conn = None
        if proc is None:
            return
        if not cancel and proc.is_alive():
            try:
                conn.send(None)
            except (BrokenPipeError, OSError):
                pass
        else:
            proc.terminate()
        proc.join(self.settings.stop_timeout_s)
        if proc.is_alive():
            proc.kill()
            proc.join(self.settings.stop_timeout_s)
        conn.close()

    def _dispatch(self) -> None:
        """Hand the waiting job to the child while none runs there, and take the child's answers:
        a check's report (published, or held while its IPOPT route runs in the child's IPOPT
        thread), that route's result (completing the held report), progress."""
        while True:
            job = None
            with self._lock:
                while not self._stopping and self._waiting is None and self._running is None \
                        and self._pending is None:
                    self._lock.wait()
                if self._stopping:
                    return  # close() reports what is in flight
                if self._running is None and self._waiting is not None:
                    job, self._running, self._waiting = self._waiting, self._waiting, None
                    self._t_run, self._route = time.perf_counter(), None
                    ipopt = "lane" if self._pending is None else \
                        f"busy: the IPOPT route checks step {self._pending[0].step}"
            if job is not None:
                self._send(job, ipopt)
            self._pump()

    def _send(self, job: VerifyJob, ipopt: str) -> None:
        if self._proc is None or not self._proc.is_alive():  # not started yet, or gone while idle
            with self._lock:
                pending, self._pending = self._pending, None
            code = None if self._proc is None else self._proc.exitcode
            self._end_process(cancel=True)
            if pending is not None:
                self._publish(with_route(pending[1], (VerifyRoute(
                    "ipopt", "failed", f"worker process died (exit code {code})"), None), self.settings))
            self._start_process()
        try:
            self._conn.send((job, self.settings, ipopt))
        except (BrokenPipeError, OSError) as exc:
            self._lose(f"worker process unreachable: {exc}", f"worker process unreachable: {exc}")

    def _pump(self) -> None:
        """Wait up to 50 ms for a message of the child and handle it; enforce the time budget."""
        if self._conn is None:
            time.sleep(0.05)
            return
        try:
            msg = self._conn.recv() if self._conn.poll(0.05) else None
        except (EOFError, OSError):
            if self._proc is not None:
                self._proc.join(1.0)
            code = self._proc.exitcode if self._proc is not None else None
            self._lose(f"worker process died (exit code {code})", f"worker process died (exit code {code})")
            return
        if msg is not None:
            self._handle(msg)
        now, budget = time.perf_counter(), self.settings.budget_s
        with self._lock:
            running, route, pending = self._running, self._route, self._pending
            over_run = running is not None and now - self._t_run > budget
            over_pending = pending is not None and now - pending[2] > budget
        if over_run:
            during = f" during the {route} route" if route else ""
            self._lose(f"time budget of {budget:g} s exceeded (check cancelled{during})",
                       f"cancelled: the worker restarted (the check of step {running.step} exceeded its time budget)")
        elif over_pending:
            self._lose(f"cancelled: the worker restarted (the IPOPT route of step {pending[0].step} exceeded the "
                       "time budget)", f"time budget of {budget:g} s exceeded (cancelled)")

    def _handle(self, msg) -> None:
        kind = msg[0]
        if kind == "route":  # progress of the check in the child's main thread
            with self._lock:
                self._route = msg[1]
        elif kind == "report":
            _, report, deferred = msg
            with self._lock:
                job, self._running, self._route = self._running, None, None
                if deferred:  # its IPOPT route runs in the child's IPOPT thread: hold the report
                    self._pending = (job, report, time.perf_counter())
            if not deferred:
                self._publish(report)
        elif kind == "ipopt":
            _, key, result = msg
            with self._lock:
                pending, self._pending = self._pending, None
            if pending is not None and (pending[0].world, pending[0].ego, pending[0].step) == key:
                self._publish(with_route(pending[1], result, self.settings))

    def _lose(self, why_running: str, why_pending: str) -> None:
        """The child is gone or must go: end it, and report the check in flight and the IPOPT
        route in flight as failed with these reasons."""
        self._end_process(cancel=True)
        with self._lock:
            running, pending, t_run = self._running, self._pending, self._t_run
            self._running = self._pending = self._route = None
        if running is not None:
            self._publish(self._failed(running, why_running, t_run))
        if pending is not None:
            self._publish(with_route(pending[1], (VerifyRoute("ipopt", "failed", _one_line(why_pending)), None),
                                     self.settings))

    def _failed(self, job: VerifyJob, reason: str, t0: float | None = None) -> VerifyReport:
        ms = 0.0 if t0 is None else (time.perf_counter() - t0) * 1e3
        return VerifyReport(job.world, job.ego, job.step, None, None, (), None, ms, status="failed",
                            reason=_one_line(reason), players=job.game.N, states=job.game.n)

    # -------------------------------------------------------------------------------- close
    def close(self) -> None:
        """Stop: cancel a check in flight and an IPOPT route in flight (reported ``failed:
        cancelled``), end the process, all within a bound of a few ``stop_timeout_s``."""
        with self._lock:
            if self._stopping:
                return
            self._stopping = True
            self._lock.notify_all()
        self._thread.join(self.settings.stop_timeout_s)
        with self._lock:
            in_flight, waiting, pending = self._running, self._waiting, self._pending
            route = self._route
            self._waiting = self._running = self._pending = None
        self._end_process(cancel=in_flight is not None or pending is not None)
        if waiting is not None:
            self.skip(waiting.world, waiting.ego, waiting.step, "the service is stopping",
                      players=waiting.game.N, states=waiting.game.n)
        if in_flight is not None:
            self._publish(self._failed(in_flight, "cancelled: the service is stopping"
                                       + (f" (during the {route} route)" if route else "")))
        if pending is not None:  # the check's other routes are done: publish them with this one cancelled
            cancelled = VerifyRoute("ipopt", "failed", "cancelled: the service is stopping (during the ipopt route)")
            self._publish(with_route(pending[1], (cancelled, None), self.settings))

    def __enter__(self) -> VerifyWorker:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
