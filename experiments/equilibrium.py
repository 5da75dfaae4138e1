"""The merge in the paper's setting: two agents that both follow the feedback Nash equilibrium of
one risk-sensitive game, with the game's noise sampled (Chandra et al. 2022, claims 3-5; Wang et
al. 2020, Sec. VI).

The scene is a symmetric zipper merge (``ZipperMerge``): two approach lanes side by side (centres
at y = -c for agent 1, +c for agent 2) converge over a taper into one lane (y = 0) at the merge
point ``x_m``. Both agents start at the same speed, which both want to keep, ``x_m`` before the
merge point give or take half the ``offset`` (agent 2 ``offset`` ahead of agent 1): mirroring the
scene (y -> -y) swaps the two agents exactly, the geometry forces neither to yield, so who
passes the merge point first and how close they come are decided by the game (and the offset).

Each agent's cost is the same structure (``planner.game_builder.GameWeights``, the planner's
own weights): its speed, lateral speed 0, the centre line of its lane into the merged lane, the
road edges, proximity to the other (an ellipse along the road), effort. The noise is each agent's
unmodelled acceleration ``a ~ N(0, diag(s_x^2, s_y^2))`` (``models.dynamics.velocity_noise``):
what the other cannot predict about it, the same for both (the planner's figure for a human,
``PlannerConfig.human_accel_std``). Each player's risk term acts on the whole noise: a risk-averse
player weighs the other's unpredictability (and its own) in its cost-to-go.

theta is on the scene's scale (``planner.risk_scale``): the bound theta*_i of the risk-neutral
equilibrium's LQ game (``scene_bound``), and ``theta_game_i = (theta_i / 5) rho theta*_i``. The
equilibrium is the iterative LEQ solution (``solvers.ileq``) from the risk-neutral one; a theta
shrunk there for breakdown is reported (``shrunk``).

Both agents then follow their feedback strategy ``u_t = U_t - P_t (x_t - X_t)`` (nominal path X,
U and gains P of the equilibrium; no replanning: the strategy is the equilibrium's feedback law)
while the sampled noise acts:

    x_{t+1} = A x_t + B (u_t + a_t)

In claims 3-4 both play one game (both thetas known to both). In claim 5 agent 1 plays the
equilibrium of the game in which agent 2's theta is its belief (0: Wang et al.'s neutral
baseline, or the truth) and expects that game's minimum distance; agent 2 plays the equilibrium of
the true game.

Pure and deterministic: a function of its arguments and seed; no files, no clocks.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, replace

import numpy as np

from riskgame.models.costs import Hinge, Path, PlayerCost, Proximity, Tracking
from riskgame.models.dynamics import NU, NX, PX, PY, VX, VY, joint_matrices, velocity_noise
from riskgame.models.spacing import box_distance
from riskgame.planner.game_builder import GameWeights
from riskgame.planner.risk_scale import RiskScale, direction, game_theta, neutral_margin, scene_bound
from riskgame.solvers.ileq import IleqResult, IleqSettings, NonlinearGame, solve_ileq


@dataclass(frozen=True)
class ZipperMerge:
    """The symmetric merge and its noise (units in the comments)."""

    lane_offset_m: float = 1.6  # [m] |y| of each approach lane's centre (two 3.2 m lanes side by side)
    merged_half_width_m: float = 1.6  # [m] half width of the merged lane (centre y = 0)
    merge_x_m: float = 60.0  # [m] the merge point, ahead of the pair's centre (agent 1 starts at -offset/2,
    #                          agent 2 at +offset/2)
    taper_m: float = 40.0  # [m] the approach lanes converge over this length before the merge point
    speed: float = 20.0  # [m/s] both agents' start speed and the speed each wants
    offset_m: float = 0.0  # [m] agent 2's start ahead of agent 1 (negative: behind)
    horizon_s: float = 8.0  # [s] the game's horizon and the simulated time
    dt: float = 0.1  # [s]
    length: float = 5.0  # [m] both cars
    width: float = 1.8  # [m]
    accel_std: float = 1.0  # [m/s2] each agent's unmodelled longitudinal acceleration (the noise)
    lat_accel_std: float = 0.2  # [m/s2] its unmodelled lateral acceleration

    @property
    def steps(self) -> int:
        return int(round(self.horizon_s / self.dt))


@dataclass(frozen=True)
class Equilibrium:
    """One solved game: nominal path X [T+1, 8], U [T, 4], gains P [T, 4, 8]; the game thetas
    played [2] (after any shrink), the bounds theta* [2], the players shrunk for breakdown."""

    X: np.ndarray
    U: np.ndarray
    P: np.ndarray
    theta_game: np.ndarray
    bound: np.ndarray
    shrunk: tuple[int, ...]
    converged: bool
    result: IleqResult | None = None  # the solve it came from (its last LQ game: ``criteria``)
    selected: str = "start"  # how it was chosen: "start" (the solve's own), "payoff" (``select_equilibrium``)


@dataclass(frozen=True)
class MergeOutcome:
    """What one sampled run of the merge did."""

    min_box_distance_m: float  # smallest box-to-box distance over the run
    agent1_yields: bool  # agent 2 passed the merge point first
    contact: bool  # the boxes overlapped at some step
    expected_min_box_distance_m: float  # along agent 1's equilibrium (its game's nominal path)
    expected_agent1_yields: bool  # in agent 1's equilibrium
    theta_game_1: float  # the game thetas agent 1's equilibrium was solved with
    theta_game_2: float
    bound_1: float  # theta* of the scene per player
    bound_2: float
    shrunk: int  # players whose theta was shrunk for breakdown (both equilibria)
    converged: bool  # both equilibria converged
    max_abs_accel: float  # [m/s2] largest |control| applied (the equilibrium's demand)
    agent1_share: float  # agent 1's share of the separation gained over the run (``separation_share``)
    steps: int
    selected: str = "start"  # how agent 2's (the true game's) equilibrium was chosen (``Equilibrium.selected``)


def merge_game(setup: ZipperMerge, weights: GameWeights = GameWeights()) -> NonlinearGame:
    """The two-player game of the zipper merge, thetas 0 (set them with ``replace``)."""
    n = 2 * NX
    A, B = joint_matrices(2, setup.dt)
    W = velocity_noise(2, setup.dt, setup.accel_std, setup.lat_accel_std)
    h = 0.5 * setup.offset_m  # the pair is centred on x = 0: mirroring the scene swaps the agents exactly
    x0 = np.array([-h, -setup.lane_offset_m, setup.speed, 0.0, h, setup.lane_offset_m, setup.speed, 0.0])
    xm, taper = setup.merge_x_m, setup.taper_m
    half = 0.5 * setup.width
    costs = []
    for k, side in enumerate((-1.0, 1.0)):
        o = NX * k
        lane = side * setup.lane_offset_m
        path_x = np.array([xm - taper, xm])
        path_y = np.array([lane, 0.0])
        outer = lane + side * setup.merged_half_width_m  # the approach lane's outer edge
        terms = [Tracking(n, o + VX, setup.speed, weights.speed),
                 Tracking(n, o + VY, 0.0, weights.lateral_speed),
                 Path(n, o + PX, path_x, path_y, weights.lane),
                 # the outer edge: the approach lane's until the merge point, then the merged lane's
                 Hinge(n, o + PY, side, side * (abs(outer) - half), side * (setup.merged_half_width_m - half),
                       o + PX, xm, weights.edge),
                 Proximity(n, o + PX, (NX * (1 - k) + PX,), weights.proximity, weights.prox_Lx, weights.prox_Ly)]
        costs.append(PlayerCost(n, tuple(terms)))
    R = np.zeros((2, 2 * NU, 2 * NU))
    for k in range(2):
        R[k, NU * k, NU * k] = 2.0 * weights.accel
        R[k, NU * k + 1, NU * k + 1] = 2.0 * weights.lat_accel
    return NonlinearGame(A=A, B=B, W=W, costs=tuple(costs), R=R, theta=np.zeros(2), x0=x0, m=(NU, NU),
                         T=setup.steps, dt=setup.dt, names=("agent1", "agent2"))


SETTINGS = IleqSettings(max_iter=60, tol=0.01, time_budget_s=math.inf)  # iteration limits only


BOUND_ROUNDS = 4  # re-solves with the bound lowered to the played game's (see solve_equilibrium)


def solve_equilibrium(game: NonlinearGame, theta_user: tuple[float, float], scale: RiskScale = RiskScale(),
                      settings: IleqSettings = SETTINGS, neutral: IleqResult | None = None) -> tuple[Equilibrium, IleqResult]:
    """The feedback equilibrium with the users' thetas [2] mapped onto the scene's bound, and the
    risk-neutral solution it started from (pass ``neutral`` to reuse it).

    The bound theta*_i is ``worst_case_bound`` of the risk-neutral equilibrium's LQ game: the same
    in every cell of the grid (a property of the scene, not of the thetas played), so -5 is as
    strongly risk-seeking as +5 is averse. A risk-sensitive equilibrium moves the path, and the LQ
    game about the moved path can break down below that bound: the solver then halves the theta.
    Then the bound is lowered to that of the game actually played (``worst_case_bound`` of the
    last LQ game solved) and the game re-solved from the neutral solution, at most
    ``BOUND_ROUNDS`` times, as the planner carries the solved game's bound (``planner.core``). A
    shrink left after that is reported."""
    if neutral is None:
        neutral = solve_ileq(replace(game, theta=np.zeros(2)), None, settings)
    user = np.asarray(theta_user, float)
    bound = worst_case_bound(neutral.lq_game, scale)
    res = neutral
    for _ in range(BOUND_ROUNDS):
        theta = game_theta(user, bound, scale)
        if not np.any(theta):
            break
        res = solve_ileq(replace(game, theta=theta), neutral.U, settings)
        if not res.shrunk:
            break
        bound = np.minimum(bound, worst_case_bound(res.lq_game, scale))
    return Equilibrium(X=res.X, U=res.U, P=res.P, theta_game=np.array(res.theta), bound=bound,
                       shrunk=tuple(res.shrunk), converged=bool(res.converged and neutral.converged),
                       result=res), neutral


def worst_case_bound(lq, scale: RiskScale) -> np.ndarray:
    """theta*_i [N]: the largest fraction of player i's neutral margin b0_i at which it does not
    break down whatever the others play at the ends of their range, averse or seeking
    (``scene_bound`` along every sign pattern with player i averse; the minimum over them).

    ``scene_bound`` alone tests all players averse together; in the merge a risk-seeking opponent
    breaks an averse player down earlier (about 0.26 against 0.44 at offset -6 m), so that bound
    played at rho = 0.7 still broke down whenever the other was risk-seeking."""
    N = lq.N
    out = np.full(N, np.inf)
    b0 = neutral_margin(lq)  # shared by every pattern
    for signs in itertools.product((1.0, -1.0), repeat=N):
        ends = direction(np.array(signs) * scale.user_max, scale)  # the ends of the range
        b = scene_bound(lq, scale, ends, margin=b0)
        for i in range(N):
            if signs[i] > 0:  # only an averse player can break down: the pattern bounds it
                out[i] = min(out[i], b[i])
    return out


def _min_distance(X: np.ndarray, setup: ZipperMerge) -> float:
    d = box_distance(X[:, PX], X[:, PY], setup.length, setup.width,
                     X[:, NX + PX], X[:, NX + PY], setup.length, setup.width)
    return float(np.min(d))


def _passes_first(X: np.ndarray, setup: ZipperMerge) -> int:
    """0 or 1: the agent that reaches the merge point first (the one ahead at the end if neither
    or only one reaches it; ties to agent 1)."""
    t = []
    for k in range(2):
        x = X[:, NX * k + PX]
        hit = np.nonzero(x >= setup.merge_x_m)[0]
        if hit.size == 0:
            t.append(math.inf)
        elif hit[0] == 0:
            t.append(0.0)
        else:
            i = hit[0]  # linear interpolation of the crossing within the step
            t.append(i - 1 + (setup.merge_x_m - x[i - 1]) / (x[i] - x[i - 1]))
    if math.isinf(t[0]) and math.isinf(t[1]):
        return int(X[-1, NX + PX] > X[-1, PX])
    return int(t[1] < t[0])


def separation_share(X: np.ndarray, setup: ZipperMerge) -> float:
    """Agent 1's share of the separation along the road gained over the run: each agent's
    displacement against driving on at its start speed, signed so that opening the gap counts
    positive (the one behind falling back, the one ahead pulling away); NaN when the two together
    opened less than 0.1 m. 1: agent 1 made all the room, 0: agent 2 did."""
    drift = X[-1, [PX, NX + PX]] - (X[0, [PX, NX + PX]] + X[0, [VX, NX + VX]] * setup.steps * setup.dt)
    ahead2 = 1.0 if X[-1, NX + PX] >= X[-1, PX] else -1.0
    e1, e2 = -ahead2 * drift[0], ahead2 * drift[1]
    return float(e1 / (e1 + e2)) if e1 + e2 > 0.1 else math.nan


def sample_run(plays: tuple[Equilibrium, Equilibrium], game: NonlinearGame, setup: ZipperMerge,
               rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """One run with the noise sampled: agent k follows the feedback strategy of ``plays[k]``.
    Returns X [T+1, 8] and the applied controls U [T, 4]."""
    T = setup.steps
    X = np.empty((T + 1, 2 * NX))
    U = np.empty((T, 2 * NU))
    X[0] = game.x0
    noise = rng.normal(0.0, 1.0, (T, 2 * NU)) * np.tile([setup.accel_std, setup.lat_accel_std], 2)
    for t in range(T):
        for k, eq in enumerate(plays):
            c = slice(NU * k, NU * k + NU)
            U[t, c] = eq.U[t, c] - eq.P[t, c] @ (X[t] - eq.X[t])
        X[t + 1] = game.A @ X[t] + game.B @ (U[t] + noise[t])
    return X, U


def simulate_merge(theta_1: float, theta_2: float, seed: int, setup: ZipperMerge = ZipperMerge(),
                   belief_2: float | None = None, samples: int = 1,
                   scale: RiskScale = RiskScale(), selection: str = "start") -> list[MergeOutcome]:
    """``samples`` sampled runs of the merge for one offset: agent 1 (theta_1) plays the
    equilibrium of the game in which agent 2's theta is ``belief_2`` (default: the truth
    ``theta_2``), agent 2 that of the true game. Noise seeded by ``seed``. ``selection``: "start"
    (the equilibrium the solve from the risk-neutral path reaches) or "payoff"
    (``select_equilibrium``, for every equilibrium solved)."""
    if selection not in SELECTIONS:
        raise ValueError(f"selection must be one of {SELECTIONS}, got {selection!r}")
    game = merge_game(setup)
    true_eq, neutral = solve_equilibrium(game, (theta_1, theta_2), scale)
    belief_eq = true_eq if belief_2 is None or belief_2 == theta_2 else \
        solve_equilibrium(game, (theta_1, belief_2), scale, neutral=neutral)[0]
    if selection == "payoff":
        picked = select_equilibrium(game, setup, true_eq)
        belief_eq = picked if belief_eq is true_eq else select_equilibrium(game, setup, belief_eq)
        true_eq = picked
    expected = _min_distance(belief_eq.X, setup)
    expected_yield = _passes_first(belief_eq.X, setup) == 1
    rng = np.random.default_rng(seed)
    shrunk = len(set(true_eq.shrunk)) + (len(set(belief_eq.shrunk)) if belief_eq is not true_eq else 0)
    out = []
    for _ in range(samples):
        X, U = sample_run((belief_eq, true_eq), game, setup, rng)
        d = _min_distance(X, setup)
        out.append(MergeOutcome(
            min_box_distance_m=d, agent1_yields=_passes_first(X, setup) == 1, contact=d <= 0.0,
            expected_min_box_distance_m=expected, expected_agent1_yields=expected_yield,
            theta_game_1=float(belief_eq.theta_game[0]), theta_game_2=float(belief_eq.theta_game[1]),
            bound_1=float(true_eq.bound[0]), bound_2=float(true_eq.bound[1]), shrunk=shrunk,
            converged=true_eq.converged and belief_eq.converged,
            max_abs_accel=float(np.max(np.abs(U))), agent1_share=separation_share(X, setup), steps=setup.steps,
            selected=true_eq.selected))
    return out


# --------------------------------------------------------------------------------------------
# equilibrium selection: the two orders of the merge (an analysis beside the experiment)

ORDER_GUESS_ACCEL = 1.0  # [m/s2] the start guess of an order: the first agent speeds up, the other brakes
ORDER_GUESS_S = 2.0  # [s] for this long, then both coast


@dataclass(frozen=True)
class OrderEquilibrium:
    """The equilibrium the solver reaches from a start guess in which agent ``guess_first`` (0 or
    1) goes first: who actually passes first, whether it converged unshrunk, and each player's
    risk-sensitive criterion [2] (``criteria``)."""

    guess_first: int
    passes_first: int
    converged: bool
    criteria: tuple[float, float]


def order_guess(setup: ZipperMerge, first: int) -> np.ndarray:
    """U [T, 4]: agent ``first`` speeds up by ``ORDER_GUESS_ACCEL`` for ``ORDER_GUESS_S``, the
    other brakes by as much (longitudinal controls only)."""
    U = np.zeros((setup.steps, 2 * NU))
    k = int(round(ORDER_GUESS_S / setup.dt))
    U[:k, NU * first] = ORDER_GUESS_ACCEL
    U[:k, NU * (1 - first)] = -ORDER_GUESS_ACCEL
    return U


def criteria(game: NonlinearGame, res: IleqResult) -> tuple[float, float]:
    """Each player's risk-sensitive criterion of a solved game (as ``planner.lane_choice.
    ego_criterion`` scores the ego, for both players, with every cost term): the cost of the
    nominal path (states and effort) plus the risk premium of the LQ approximation at its feedback
    equilibrium (the exact entropic criterion, ``solvers.riccati``, less the same quadratic cost
    without noise). NaN where the LQ approximation cannot be evaluated."""
    from riskgame.models.costs import state_cost
    from riskgame.planner.lane_choice import lq_path_cost
    from riskgame.solvers.riccati import solve_riccati

    out = []
    sol = None
    if res.lq_game is not None:
        try:
            sol = solve_riccati(res.lq_game)
        except (ArithmeticError, ValueError, np.linalg.LinAlgError):
            sol = None
    for k in range(2):
        path = float(state_cost(game.costs[k], res.X).sum() + 0.5 * np.einsum("ta,ab,tb->", res.U, game.R[k], res.U))
        if sol is None:
            out.append(math.nan)
            continue
        out.append(path + float(sol.risk_cost[k]) - lq_path_cost(res.lq_game, sol.x_mean, sol.u_mean, k))
    return out[0], out[1]


SELECTIONS = ("start", "payoff")


def select_equilibrium(game: NonlinearGame, setup: ZipperMerge, eq: Equilibrium,
                       settings: IleqSettings = SETTINGS) -> Equilibrium:
    """Equilibrium selection by payoff dominance (Harsanyi and Selten 1988) between the merge's two
    orders: the game at ``eq``'s thetas is also solved from a start in which agent 1, and one in
    which agent 2, goes first (``order_guess``). When both orders are equilibria (converged, no
    theta shrunk) and in one of them *both* players' risk-sensitive criteria (``criteria``) are
    lower than in the other, that one is returned (``selected = "payoff"``; the one ``eq`` passes
    in, if it is of that order); otherwise ``eq`` unchanged: with no dominant order nothing in the
    game itself picks one, and the solve's own start decides as before."""
    if eq.result is None or not eq.converged or eq.shrunk:
        return eq
    by_order: dict[int, tuple[Equilibrium, tuple[float, float]]] = {_passes_first(eq.X, setup): (eq, criteria(game, eq.result))}
    for first in (0, 1):
        res = solve_ileq(replace(game, theta=np.asarray(eq.theta_game, float)), order_guess(setup, first), settings)
        if not res.converged or res.shrunk:
            continue
        order = _passes_first(res.X, setup)
        if order not in by_order:
            by_order[order] = (Equilibrium(X=res.X, U=res.U, P=res.P, theta_game=np.array(res.theta),
                                           bound=eq.bound, shrunk=(), converged=True, result=res), criteria(game, res))
    if len(by_order) < 2:
        return eq
    (e0, c0), (e1, c1) = by_order[0], by_order[1]
    a, b = np.array(c0), np.array(c1)
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        return eq
    winner = e0 if np.all(a < b) else e1 if np.all(b < a) else None
    return eq if winner is None else replace(winner, selected="payoff")


def order_equilibria(game: NonlinearGame, setup: ZipperMerge, theta_game: np.ndarray,
                     settings: IleqSettings = SETTINGS) -> tuple[OrderEquilibrium, OrderEquilibrium]:
    """The equilibria of the game at ``theta_game`` [2] (the thetas the experiment played) reached
    from a start in which agent 1, and one in which agent 2, goes first."""
    out = []
    for first in (0, 1):
        res = solve_ileq(replace(game, theta=np.asarray(theta_game, float)), order_guess(setup, first), settings)
        out.append(OrderEquilibrium(guess_first=first, passes_first=_passes_first(res.X, setup),
                                    converged=bool(res.converged and not res.shrunk), criteria=criteria(game, res)))
    return out[0], out[1]
