"""The constrained game: an augmented-Lagrangian outer loop around the iterative LEQ solve
(ilqgames' ``AugmentedLagrangianSolver``; Nocedal & Wright 2006, Alg. 17.4 / eq. 17.65 for
inequalities).

Player i keeps its constraints ``g_c(x_t) <= 0`` (``models.constraints``; each object may hold
several, one multiplier row per key). Outer iteration k adds
to player i's cost, for each of its constraints, the Gauss–Newton term

    (mu_k / 2) max(0, g_c + lambda_c / mu_k)^2          (``models.costs.Penalty``)

and solves the resulting unconstrained game with ``solve_ileq`` (warm-started from the previous
outer iterate), so every inner LQ approximation is still a plain ``LQGame`` (the CasADi
cross-check applies to each). Then

    lambda_c <- min(lambda_max, max(0, lambda_c + mu_k g_c)),    mu_{k+1} = min(mu_max, growth mu_k)

per step, until the largest violation ``max(0, g)`` of the ``checked`` players is at most ``tol``
or ``max_outer`` is reached. Only the checked players' multipliers are updated; the others keep
theirs (the planner: the humans' stay 0, so their constraints act as the quadratic penalty).

Control bounds are enforced exactly by the clamped rollout (``solvers.ileq.ControlBounds``); the
LQ contract has no linear control term, so where a clamp was active (a control on its box, or
rising in magnitude at the rate bound) each further outer iteration grows that control's own effort weight,
``rho_tc <- min(rho_max, max(rho0, growth rho_tc))`` (``R_push``): a quadratic push towards 0,
which lies inside every box, so the LQ step itself stops asking for what the clamp cuts off.
Multipliers are keyed by the constraint's ``key`` (agent ids), so a caller can warm-start them
across replans (shifted by one step).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from riskgame.models.costs import Penalty

from .ileq import IleqResult, IleqSettings, NonlinearGame, Rebound, solve_ileq


@dataclass(frozen=True)
class ALSettings:
    """Outer-loop controls of the augmented-Lagrangian solve."""

    mu0: float = 20.0  # initial penalty [1/m^2 of violation, in cost units]
    growth: float = 4.0  # mu grows by this factor per outer iteration
    mu_max: float = 2000.0  # penalty cap (keeps the LQ approximations well conditioned)
    lambda_max: float = 1e4  # multiplier cap
    max_outer: int = 4  # outer iterations (each an iterative LEQ solve)
    inner_max_iter: int = 10  # LQ solves per outer iteration (at most ileq.max_iter); replans continue
    #   from the warm start, so the iteration goes on across steps (real-time iteration, Diehl et al. 2005)
    tol: float = 0.3  # [m or m/s] largest accepted constraint violation (of a 10-70 m spacing)
    warm_max_outer: int = 2  # the same two limits when the solve starts from the previous plan's
    warm_inner_max_iter: int = 4  #   solution and multipliers: the iteration goes on across replans
    #   (real-time iteration, Diehl, Bock & Schloeder 2005), so each replan does a few steps only
    push0: float = 2.0  # first extra effort weight on a control where a bound clamp was active
    push_max: float = 200.0  # its cap


@dataclass(frozen=True)
class ConstrainedResult:
    """The last inner result plus the constraint state.

    multipliers: key -> lambda [T+1] after the last update; violation: largest max(0, g) along the
    returned path [m or m/s]; worst: the key of the most violated constraint (None if none);
    outer: outer iterations run; mu: the last penalty.
    """

    inner: IleqResult
    multipliers: dict = field(default_factory=dict)
    violation: float = 0.0  # of the checked players
    worst: tuple | None = None
    outer: int = 0
    mu: float = 0.0
    iterations: int = 0  # inner LQ solves over all outer iterations
    solve_time_s: float = 0.0

    @property
    def feasible(self) -> bool:
        return self.violation <= 0.0


def _violations(constraints, X: np.ndarray, checked) -> tuple[dict, float, tuple | None]:
    """(constraint position (i, j) -> g [T+1, K], the largest violation, its key) of the checked
    players' constraints along X (None: all players'); the others' are not evaluated (they neither
    stop the loop nor are updated)."""
    gs, worst, worst_key = {}, 0.0, None
    for i, cons in enumerate(constraints):
        if checked is not None and i not in checked:
            continue
        for j, c in enumerate(cons):
            g, _ = c.evaluate(X)
            gs[i, j] = g
            for key, v in zip(c.keys, np.max(g, axis=0).tolist()):
                if v > worst:
                    worst, worst_key = v, key
    return gs, worst, worst_key


def _clip(L: np.ndarray, hi: float) -> np.ndarray:
    """L clipped to [0, hi] (``np.clip``'s values, a fraction of its call overhead)."""
    return np.minimum(np.maximum(L, 0.0), hi)


def _clamped(game: NonlinearGame, U: np.ndarray) -> np.ndarray:
    """[T, M] True where a control sits on its box or rises in magnitude at the rate bound."""
    b = game.bounds
    if b is None:
        return np.zeros(U.shape, dtype=bool)
    prev = np.vstack([b.u_prev[None], U[:-1]])
    tight = 1e-9
    at_box = (U <= b.lo + tight) | (U >= b.hi - tight)
    rising = (np.abs(U) > np.abs(prev)) & (np.abs(U - prev) >= b.rate - tight)
    return at_box | rising


def solve_constrained(game: NonlinearGame, constraints: tuple[tuple, ...], U0: np.ndarray | None = None,
                      multipliers: dict | None = None, settings: ALSettings = ALSettings(),
                      ileq: IleqSettings = IleqSettings(), checked: tuple[int, ...] | None = None,
                      rebound: Rebound | None = None) -> ConstrainedResult:
    """Solve ``game`` with player i keeping ``constraints[i]`` (a tuple of constraints, keys
    unique). ``multipliers``: key -> lambda [T+1] to start from (missing keys: 0). ``checked``:
    the players whose violation decides when the outer loop stops (and is reported) and whose
    multipliers are updated (None: all). The wall-clock budget ``ileq.time_budget_s``
    covers all outer iterations. ``rebound``: as in ``solve_ileq``; each outer iteration goes on
    with the thetas the last one ended with, and the result's ``inner.shrunk`` and
    ``inner.rebounds`` cover all of them. Never raises for numerical trouble (as ``solve_ileq``)."""
    if len(constraints) != len(game.costs):
        raise ValueError("constraints: one tuple per player")
    t0 = time.perf_counter()
    T1 = game.T + 1
    lam = {}  # constraint position (i, j) -> lambda [T+1, K], one column per key
    seen: set = set()
    for i, cons in enumerate(constraints):
        for j, c in enumerate(cons):
            L = np.zeros((T1, len(c.keys)))
            for k, key in enumerate(c.keys):
                if key in seen:
                    raise ValueError(f"constraints: duplicate key {key!r}")
                seen.add(key)
                l0 = None if multipliers is None else multipliers.get(key)
                if l0 is not None and np.shape(l0) == (T1,):
                    L[:, k] = l0
            lam[i, j] = _clip(L, settings.lambda_max)
    mu = settings.mu0
    push = np.zeros((game.T, sum(game.m)))
    U = U0
    res = None
    iters, outer, rebounds = 0, 0, 0
    shrunk: set[int] = set()
    theta = np.asarray(game.theta, dtype=float)
    violation, worst = 0.0, None
    while outer < settings.max_outer:
        costs = tuple(cost.plus(*(Penalty(c, lam[i, j], mu) for j, c in enumerate(cons)))
                      for i, (cost, cons) in enumerate(zip(game.costs, constraints)))
        left = ileq.time_budget_s - (time.perf_counter() - t0)
        if res is not None and left <= 0:
            break
        cap = min(ileq.max_iter, settings.inner_max_iter)
        res = solve_ileq(replace(game, costs=costs, theta=theta, R_push=push if np.any(push) else None), U,
                         replace(ileq, time_budget_s=max(left, 0.0), max_iter=cap,
                                 max_rebounds=max(0, ileq.max_rebounds - rebounds)), rebound)
        outer += 1
        iters += res.iterations
        theta, rebounds = res.theta, rebounds + res.rebounds
        shrunk.update(res.shrunk)
        U = res.U
        gs, violation, worst = _violations(constraints, res.X, checked)
        for ij, g in gs.items():  # lambda <- max(0, lambda + mu g), the checked players' only
            lam[ij] = _clip(lam[ij] + mu * g, settings.lambda_max)
        if violation <= settings.tol or res.reason not in (None, "iteration limit"):
            break
        clamped = _clamped(game, res.U)
        mu = min(mu * settings.growth, settings.mu_max)
        push = np.where(clamped, np.clip(np.maximum(push * settings.growth, settings.push0), 0, settings.push_max), push)
    if res is not None:
        res = replace(res, shrunk=tuple(sorted(shrunk)), rebounds=rebounds)
    by_key = {}
    for (i, j), L in lam.items():
        rows = L.T.copy()  # one contiguous lambda [T+1] per key
        by_key.update(zip(constraints[i][j].keys, rows))
    return ConstrainedResult(inner=res, multipliers=by_key, violation=violation, worst=worst, outer=outer, mu=mu,
                             iterations=iters, solve_time_s=time.perf_counter() - t0)
