"""The live Riccati-vs-CasADi cross-check of the planner service, in a process of its own.

Every k-th plan the planner hands the LQ game it solved to :class:`VerifyWorker`, which checks it
in a spawned process and publishes one ``riskgame.verify/1`` report per attempt:

* ``ok`` / ``disagree``: the figures (gain difference, Nash gap absolute and relative, risk
  agreement, time); ``disagree`` names what is beyond tolerance, or which route alone broke down;
* ``failed``: the check could not be carried out (IPOPT did not converge, the time budget ran out,
  the worker died, the service stopped mid-check), with the reason;
* ``skipped``: not attempted, with the reason (``busy``: a check runs and the queue of one holds
  the next; ``too large``: more states than the configured limit; no game: a fallback plan).

What is checked (:func:`check`)
-------------------------------
Exactly the game the planner solved: ``IleqResult.lq_game`` is the last LQ approximation the
Riccati core solved, with the thetas it was solved with (after any breakdown shrinking). The
check re-solves it by Riccati and first asserts the gains equal the planner's ``IleqResult.P``
(else the game is not the one solved: ``failed``). Then, by routes that share no code with the
Riccati recursion (:mod:`riskgame.solvers.ibr`):

1. the exact risk ``J^i`` of the Riccati strategies in the planner's game, unchanged
   (``x0_cov = 0``), by the sequential Gaussian integration of the fixed closed loop; a
   breakdown here, which the Riccati route did not report, is a real finding: ``disagree``;
2. each player's IPOPT best response to the others' Riccati strategies, started at its own
   Riccati strategy (one Jacobi sweep of iterated best response): the Nash gap
   ``J^i(Riccati) - J^i(best response)`` and the gain difference.

Identification. With a known initial state (``x0_cov = 0``) ``P^i_0`` acts only on ``x0`` and
is not determined by the criterion, and with the rank-2-per-car acceleration noise ``P^i_1`` is
determined only on the range of ``W_0``; IPOPT then returns one of many equally good gains. The
feedback Nash gains and every best response do not depend on the initial-state distribution
(dynamic programming: the optimal feedback from step t on is the same for every distribution of
``x_t`` with finite risk), so the best responses are computed in the same game with
``x0_cov = s I``, which makes every gain identified (``x_t`` then has full-rank covariance for
all t) and changes no gain, no theta and no cost term. The initial-state term of the criterion
is finite iff ``I - theta_i s Z^i_0`` is positive definite, ``Z^i_0`` the initial cost-to-go of
the Riccati strategies (:func:`riskgame.solvers.ibr.initial_cost_to_go`); ``s`` is chosen as

    s = min(s_max, rho / max_i (max(theta_i, 0) lam_max(Z^i_0)))     (rho = 1e-2),

so that term stays a factor 1/rho inside its breakdown bound. (The former check used
``s = 1e-2`` whatever ``Z_0``: with the proximity cost ``theta Z_0`` is often above 100 and the
initial-state term -- not the planner's game -- broke down, ``step -1``.) The Nash gap is reported
in that game; it is zero at a feedback Nash equilibrium for every ``s``.

IPOPT's tolerance. At an exact equilibrium the gradient of player i's best-response NLP is
roundoff, about ``1e-16 |J^i|`` times the conditioning: 2.5e-12 in a merge game with
``|J| ~ 3e4``, above the solver's default ``tol = 1e-12``, so IPOPT spent five Hessian
evaluations (0.5 s each at n = 8) moving gains by roundoff before it stopped at its acceptable
level. The check uses ``tol = 1e-11`` (``ipopt_tol``): an exact Riccati answer passes IPOPT's
optimality test at once, and a strategy that is not a best response to this precision makes
IPOPT move (tested: a gain changed by 1e-3 at one step is reported as a disagreement). The gains
that only the identification covariance determines (``P^i_0``) are tested less sharply: a
gradient below ``tol`` leaves room for errors up to about ``tol / (s lam_min(R^ii + B'ZB))``
in them (a limitation of the small ``s`` the breakdown bound allows).

Verdict: ``ok`` when ``max |P_riccati - P_ipopt| <= gain_tol`` (1e-6), every
``gap_i / (1 + |J^i|) <= gap_rtol`` (1e-8) and the two risk evaluations agree to ``risk_rtol``;
``disagree`` otherwise.

The process
-----------
IPOPT holds the GIL for whole solves and crashed the interpreter at teardown when it ran in a
daemon thread, so the check runs in a ``multiprocessing`` *spawn* child (SIGINT ignored: the
parent decides when it stops; its niceness is a setting). The parent never blocks the planning
thread: :meth:`VerifyWorker.submit` only puts the job in a queue of one (full: ``skipped
(busy)``); a dispatcher thread hands it to the child while none runs, waits for the answer within
``budget_s`` and publishes. On :meth:`VerifyWorker.close` (SIGTERM/SIGINT of ``riskgame serve``)
a check in flight is cancelled by terminating the child (its report says
``failed: cancelled``), an idle child is asked to exit, and the wait for either is bounded.

Cost (2 cores shared with other jobs, T = 30): the best-response NLP is built once per shape
and process -- n = 8: 2-7 s, n = 12: 15-40 s and 1.5 GB, n = 16: ~180 s -- which the worker
does while idle for the shapes in ``prebuild``; a warm check then takes 0.1-0.5 s (n = 8,
2 players) and 2.0-2.6 s (n = 12, 3 players). A lock-step run plans 20 steps of a two-player
merge game in 0.2-0.5 s, faster than one check: attempts that come while a check runs and
another waits are skipped (busy), by design.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from riskgame.solvers.lq_game import LQGame

from .codec import VERIFY_STATUSES, VerifyReport

_LOG = logging.getLogger(__name__)


@dataclass(frozen=True)
class VerifySettings:
    """Settings of the live cross-check."""

    max_states: int = 12  # games with more states are skipped (IPOPT's NLP: n = 12, T = 30 holds ~1.5 GB)
    budget_s: float = 120.0  # [s] a check running longer is cancelled and reported failed
    gain_tol: float = 1e-6  # ok needs max |P_riccati - P_ipopt| <= this (P in 1/s2 and 1/s)
    gap_rtol: float = 1e-8  # ok needs every Nash gap <= this * (1 + |J^i|)
    risk_rtol: float = 1e-9  # ok needs |J^i Riccati - J^i exact| <= this * (1 + |J^i|)
    ipopt_tol: float = 1e-11  # IPOPT's tol (overall NLP error, absolute): see the module docstring
    x0_rho: float = 1e-2  # identification covariance s I: theta_i s lam_max(Z^i_0) <= rho
    x0_cov_max: float = 1e-2  # [m2, (m/s)2] largest s (risk-neutral or risk-seeking players)
    stop_timeout_s: float = 3.0  # [s] at shutdown, wait this long for the worker process to end
    prebuild: tuple[tuple[int, int, int], ...] = ()  # (n, m_i, T) best-response NLPs to build while idle
    nice: int = 0  # added to the worker process's niceness (> 0 yields the CPU to planning on a
    #                one-core machine; on a loaded machine it starves the check: 10 took minutes)

    def __post_init__(self):
        if self.max_states < 1 or not self.budget_s > 0 or not 0 < self.x0_rho < 1:
            raise ValueError("verify settings: max_states >= 1, budget_s > 0, 0 < x0_rho < 1")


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


def identification_scale(theta: np.ndarray, Z0: np.ndarray, rho: float, s_max: float) -> float:
    """``s`` of the identification covariance ``s I`` (module docstring): [m2, (m/s)2].

    theta [N]; Z0 [N, n, n] the players' initial cost-to-go. ``theta_i s lam_max(Z^i_0) <= rho``
    for every risk-averse player; ``s_max`` when no player can break down in that term.
    """
    lam = np.array([np.linalg.eigvalsh(0.5 * (z + z.T)).max() for z in Z0])
    worst = float(np.max(np.maximum(theta, 0.0) * np.maximum(lam, 0.0), initial=0.0))
    return s_max if worst <= rho / s_max else rho / worst


def check(job: VerifyJob, settings: VerifySettings = VerifySettings()) -> VerifyReport:
    """Cross-check one solved game (module docstring); never raises for numerical trouble."""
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
    return cross_check(game, ric.strategy, ric.risk_cost, job.positions, settings, t0=t0, **base)


def cross_check(game: LQGame, strategy, J_riccati: np.ndarray, positions: tuple[int, ...],
                settings: VerifySettings = VerifySettings(), *, t0: float | None = None, **base) -> VerifyReport:
    """Steps 1-2 of the module docstring for any strategy profile claimed to be the feedback Nash
    equilibrium of ``game`` with risks ``J_riccati`` [N] (:func:`check` passes the Riccati
    solution). ``base``: world, ego, step, players, states of the report."""
    from riskgame.solvers import ibr
    from riskgame.solvers.lq_game import BreakdownError

    t0 = time.perf_counter() if t0 is None else t0
    base = {"world": "default", "ego": "ego", "step": 0, "players": game.N, "states": game.n, **base}

    def bare(status, reason):
        return VerifyReport(max_abs_gain_diff=None, max_abs_traj_diff_m=None, nash_gap=(), ibr_iterations=None,
                            ms=(time.perf_counter() - t0) * 1e3, status=status, reason=_one_line(reason), **base)

    try:  # route 1: exact risk of the Riccati strategies in the planner's own game
        J_exact = ibr.exact_risk_sequential(game, strategy)
    except BreakdownError as exc:
        return bare("disagree", f"breakdown only in the CasADi route (the Riccati route solved it): {exc}")
    risk_rel = float(np.max(np.abs(J_riccati - J_exact) / (1.0 + np.abs(J_exact))))
    try:  # route 2: best responses, every gain identified by x0_cov = s I (module docstring)
        s = identification_scale(game.theta, ibr.initial_cost_to_go(game, strategy),
                                 settings.x0_rho, settings.x0_cov_max)
        gv = game.with_(x0_cov=game.x0_cov + s * np.eye(game.n))
        J = ibr.exact_risk_sequential(gv, strategy)
        opts = {"tol": settings.ipopt_tol}
        brs = [ibr.BestResponseSolver(gv, i, opts)(strategy) for i in range(game.N)]
    except BreakdownError as exc:
        return bare("disagree", f"breakdown only in the CasADi route (best responses): {exc}")
    except (ArithmeticError, ValueError, RuntimeError, np.linalg.LinAlgError) as exc:
        return bare("failed", f"best responses: {type(exc).__name__}: {exc}")
    bad = [f"player {b.player}: IPOPT {b.status}" for b in brs if not b.success]
    if bad:
        return bare("failed", "; ".join(bad))
    dP = da = 0.0
    profile = strategy
    for b in brs:
        P_i, a_i = strategy.player(game, b.player)
        dP = max(dP, float(np.abs(b.P - P_i).max()))
        da = max(da, float(np.abs(b.alpha - a_i).max()))
        profile = b.apply(game, profile)
    gap = tuple(float(J[b.player] - b.risk) for b in brs)
    gap_rel = tuple(g / (1.0 + abs(float(J[i]))) for i, g in enumerate(gap))
    x_ric, _ = ibr.mean_path(game, strategy)
    x_br, _ = ibr.mean_path(game, profile)
    cols = list(positions)
    traj = float(np.max(np.abs(x_ric[:, cols] - x_br[:, cols]), initial=0.0))
    beyond = []
    if not dP <= settings.gain_tol:
        beyond.append(f"gain difference {dP:.3g} > {settings.gain_tol:g}")
    if not max(gap_rel, default=0.0) <= settings.gap_rtol:
        beyond.append(f"Nash gap {max(gap_rel):.3g} relative > {settings.gap_rtol:g}")
    if not risk_rel <= settings.risk_rtol:
        beyond.append(f"risk of the Riccati strategies differs by {risk_rel:.3g} relative > {settings.risk_rtol:g}")
    return VerifyReport(max_abs_gain_diff=dP, max_abs_traj_diff_m=traj, nash_gap=gap, ibr_iterations=1,
                        ms=(time.perf_counter() - t0) * 1e3, status="disagree" if beyond else "ok",
                        reason="; ".join(beyond) or None,
                        nash_gap_rel=gap_rel, max_abs_offset_diff=da, risk_diff_rel=risk_rel,
                        x0_cov_scale=s, ipopt_iterations=tuple(int(b.iterations) for b in brs), **base)


# --------------------------------------------------------------------------------- the process
def _build(n: int, m: int, T: int, ipopt_tol: float) -> None:
    """Build (and cache in this process) the best-response NLP of one shape, as :func:`check`
    will use it: a player with ``m`` of ``n + ...`` controls, ``n`` states, horizon ``T``."""
    from riskgame.solvers import ibr

    t0 = time.perf_counter()
    game = LQGame(A=np.tile(np.eye(n), (T, 1, 1)), B=np.tile(np.eye(n, m), (T, 1, 1)), W=np.zeros((T, n, n)),
                  Q=np.zeros((1, T + 1, n, n)), l=np.zeros((1, T + 1, n)), R=np.tile(np.eye(m), (1, T, 1, 1)),
                  theta=np.zeros(1), x0=np.zeros(n), x0_cov=np.eye(n), m=(m,))
    ibr.BestResponseSolver(game, 0, {"tol": ipopt_tol})
    _LOG.info("best-response NLP n=%d m=%d T=%d built in %.1f s", n, m, T, time.perf_counter() - t0)


def _worker_main(conn, nice: int, prebuild: tuple = (), ipopt_tol: float = 1e-11) -> None:
    """The child: answer each (job, settings) with a report until told to stop (``None``) or the
    parent is gone. SIGINT is the parent's to handle (a Ctrl-C reaches the whole process group)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if nice > 0:
        try:
            os.nice(nice)
        except OSError:
            pass
    from riskgame.solvers.riccati import warm_up

    warm_up()  # load the kernels and import CasADi before the first job
    todo = list(prebuild)
    while True:
        try:
            while todo and not conn.poll(0):  # idle: build the next NLP a job will need
                _build(*todo.pop(0), ipopt_tol)
            msg = conn.recv()
        except (EOFError, OSError):
            return
        if msg is None:
            return
        job, settings = msg
        try:
            report = check(job, settings)
        except Exception as exc:  # noqa: BLE001 -- any failure of one check is that attempt's report
            report = VerifyReport(job.world, job.ego, job.step, None, None, (), None, 0.0, status="failed",
                                  reason=_one_line(f"{type(exc).__name__}: {exc}"), players=job.game.N,
                                  states=job.game.n)
        try:
            conn.send(report)
        except (BrokenPipeError, OSError):
            return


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
        self._stopping = False
        self._counts = {s: 0 for s in VERIFY_STATUSES}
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
        """Attempts per status (ok, disagree, failed, skipped)."""
        with self._lock:
            return dict(self._counts)

    def latest(self) -> VerifyReport | None:
        with self._lock:
            return self._latest

    def _publish(self, report: VerifyReport) -> None:
        with self._lock:
            self._counts[report.status] += 1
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
        proc = self._ctx.Process(target=_worker_main, args=(child, self.settings.nice, self.settings.prebuild, self.settings.ipopt_tol),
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
        while True:
            with self._lock:
                while self._waiting is None and not self._stopping:
                    self._lock.wait()
                if self._stopping:
                    return
                job, self._running, self._waiting = self._waiting, self._waiting, None
            report = self._run(job)
            with self._lock:
                if report is None or self._stopping:
                    return  # stopping: close() reports the job as cancelled
            self._publish(report)
            with self._lock:
                self._running = None

    def _run(self, job: VerifyJob) -> VerifyReport | None:
        """One job in the child; ``None`` if the service stopped meanwhile (close() reports it)."""
        t0 = time.perf_counter()

        def failed(reason):
            return VerifyReport(job.world, job.ego, job.step, None, None, (), None, (time.perf_counter() - t0) * 1e3,
                                status="failed", reason=reason, players=job.game.N, states=job.game.n)

        if self._proc is None or not self._proc.is_alive():
            self._end_process(cancel=True)
            self._start_process()
        try:
            self._conn.send((job, self.settings))
        except (BrokenPipeError, OSError) as exc:
            self._end_process(cancel=True)
            return failed(f"worker process unreachable: {exc}")
        while True:
            with self._lock:
                if self._stopping:
                    return None
            if time.perf_counter() - t0 > self.settings.budget_s:
                self._end_process(cancel=True)
                return failed(f"time budget of {self.settings.budget_s:g} s exceeded (check cancelled)")
            try:
                if self._conn.poll(0.05):
                    return self._conn.recv()
            except (EOFError, OSError):
                if self._proc is not None:
                    self._proc.join(1.0)
                code = self._proc.exitcode if self._proc is not None else None
                self._end_process(cancel=True)
                return failed(f"worker process died (exit code {code})")

    # -------------------------------------------------------------------------------- close
    def close(self) -> None:
        """Stop: cancel a check in flight (reported ``failed: cancelled``), end the process, all
        within a bound of a few ``stop_timeout_s``."""
        with self._lock:
            if self._stopping:
                return
            self._stopping = True
            self._lock.notify_all()
        self._thread.join(self.settings.stop_timeout_s)
        with self._lock:
            in_flight, waiting = self._running, self._waiting  # running still set: the dispatcher gave up on it
            self._waiting = None
        self._end_process(cancel=in_flight is not None)
        if waiting is not None:
            self.skip(waiting.world, waiting.ego, waiting.step, "the service is stopping",
                      players=waiting.game.N, states=waiting.game.n)
        if in_flight is not None:
            self._publish(VerifyReport(in_flight.world, in_flight.ego, in_flight.step, None, None, (), None, 0.0,
                                       status="failed", reason="cancelled: the service is stopping",
                                       players=in_flight.game.N, states=in_flight.game.n))

    def __enter__(self) -> VerifyWorker:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
