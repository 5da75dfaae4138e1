"""Iterative LEQ game (iLEQGames, Wang et al. IROS 2020, Alg. 1; iLQGames at theta = 0,
Fridovich-Keil et al. ICRA 2020).

The game has linear dynamics ``x_{t+1} = A x_t + B u_t + w_t`` (``models.dynamics``), and
non-quadratic state costs (``models.costs.PlayerCost``) plus quadratic control effort. Each
iteration:

1. quadratize every player's cost about the current nominal path (X, U) (Gauss–Newton, absolute
   coordinates, so the LQ approximation is a plain ``LQGame`` of ``contracts/lq_game.md``);
2. solve that LEQ game with the Riccati core -> ``u = -P x - a``;
3. roll forward ``u_t = U_t - P_t (x_t - X_t) - eps d_t`` with ``d_t = a_t + P_t X_t + U_t``
   (the strategy's offset written in deviations), halving eps until the new path stays inside a
   trust region around the old one;
4. stop when the path moves less than ``tol`` (with ``IleqSettings.focus`` = k: the paths of the
   players in k's interaction component, ``interacting``; the others' do not enter k's strategy).

An iteration whose approximation is the LQ game just solved (bit-identical Q, the same thetas,
l equal up to rounding: every active cost term affine between the two paths, e.g. tracking and
lane terms with no proximity or penalty active) after that game's full step (eps = 1) needs no
Riccati pass: the accepted path is the clamped rollout of that game's equilibrium strategy
``u = -P x - a`` from x0 (with eps = 1 the rollout's ``U - P (x - X) - d`` is exactly that), and
the same strategy rolls out to the same path, so the step is zero and the iteration has
converged (``IleqSettings.reuse_same_model``; the plan differs from computing that pass by the
rounding of l only).

Bounds (``ControlBounds``): where the game carries them, every rollout (the initial guess and each
forward pass) clamps the controls, so every iterate, and the plan, is inside them by construction:
``u_t`` to the rate band ``[u_{t-1} - rate, u_{t-1} + rate]`` (u_{-1} the agents' current
controls), then to the box ``[lo, hi]``, then to what keeps the velocity it drives inside
``[v_lo, v_hi]`` at t+1 (in this order, so the later clamp wins: a stop ends the braking at once,
and a current control outside the box is brought into it at once). The projection is the
clamped forward pass of projected iLQR/DDP; the LQ step itself stays a plain LQ game.

On a neurotic breakdown of player i the loop halves theta_i (Wang et al.) and retries; after
``max_theta_halvings`` it sets theta_i = 0. The result says which players were shrunk. A caller
whose thetas are relative to the game's breakdown bound (``planner/risk_scale.py``) passes
``rebound``: on a breakdown the thetas are first mapped again onto the bound of the LQ game that
broke down (at most ``max_rebounds`` times per solve; the bound of a scene moves with the path
the iteration visits), and halving is what remains when that does not hold.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from riskgame.models.costs import PlayerCost, quadratize
from riskgame.models.vehicle import RELEASE_MARGIN, release_decel

from . import _kernels
from .lq_game import BreakdownError, LQGame, NonUniqueEquilibriumError, psd_factor
from .riccati import riccati_gains


@dataclass(frozen=True)
class IleqSettings:
    """Iteration controls of the iterative LEQ game."""

    max_iter: int = 25  # iterations (LQ solves)
    tol: float = 0.02  # [m or m/s] converged when the path moves less than this (max abs)
    trust: float = 4.0  # [m or m/s] largest accepted change of the path in one iteration
    max_halvings: int = 8  # step-size halvings per iteration
    time_budget_s: float = 0.5  # wall-clock budget; the best iterate so far is returned
    max_theta_halvings: int = 4  # breakdown: halve theta this often, then set it to 0
    theta_zero_below: float = 1e-3  # |theta| below this is treated as 0 after halving
    max_rebounds: int = 2  # breakdown with a ``rebound``: map the thetas again this often, then halve
    reuse_same_model: bool = True  # an approximation that is the LQ game just solved (``_same_model``)
    #   after its full step ends the iteration converged without another Riccati pass (its step is 0)
    focus: int | None = None  # set by the planner from converge_on_ego; None: ``tol`` on every path, k:
    #   on the paths of the players that player k's equilibrium depends on (``interacting``)


@dataclass(frozen=True)
class ControlBounds:
    """Per-step limits of the stacked control u [M] enforced in the rollout.

    lo, hi [M]: box; rate [M]: largest |u_t - u_{t-1}| (jerk bound times dt); u_prev [M]: the
    controls just before step 0; vel_row [M]: the state row of the velocity that control c drives
    (``x_{t+1}[row] = (A x_t)[row] + B[row, c] u_c``, B[row, c] > 0), -1 for none; v_lo, v_hi [M]:
    the bounds of that velocity. lon_of [M]: for a lateral control, its agent's longitudinal
    control (-1 for none); lat_row [M]: the lateral velocity row it drives; lat_ratio: the
    largest |v_y| / v_x (the heading bound).

    With ``release_dt`` finite, a longitudinal control whose velocity has v_lo = 0 brakes at most
    ``models.vehicle.release_decel(v, release_dt, rate_max / release_dt)``, so the car releases its
    brake before it stands within the (physical) rate bound (a stop would otherwise end the
    braking in one step).

    Across the path (each paired (a_x, a_y) with ``lon_of``/``lat_row`` of a moving car, after the
    heading bound): the acceleration normal to its direction of travel is kept in [lo, hi] of a_y.
    Along the path (the last step of the clamp):
    what a car's log shows is its speed |v| = sqrt(v_x^2 + v_y^2), whose change includes the
    lateral velocity's. So the speed over the step, a_s,t = (|v_{t+1}| - |v_t|) / dt, is kept in
    [lo, hi] of a_x, within ``rate`` of a_x of the previous step's a_s,t-1 = (|v_t| - |v_{t-1}|) / dt
    (v_{t-1} = v_t - dt u_{t-1}; before step 0 ``path_accel_prev`` where finite, the car's measured
    acceleration along its path), braking by at most ``release_decel(|v_t|)`` with ``release_dt``
    finite, at ``rate_max`` (the physical rate: the brake of an emergency stop is released within
    the car's jerk; a release at a comfort rate would cap its braking at about 2 sqrt(v)), and
    |v_{t+1}| <= v_hi of a_x; the velocity v_{t+1} the controls drive is scaled to the
    nearest speed in that band (its direction, and so the heading bound, kept), which may move a_x
    and a_y as components past their rate band or box: what bounds a car is its speed along the
    path. A band made empty by a previous acceleration outside the box gives way to the box, the
    rate band to the release.
    """

    lo: np.ndarray
    hi: np.ndarray
    rate: np.ndarray
    u_prev: np.ndarray
    vel_row: np.ndarray
    v_lo: np.ndarray
    v_hi: np.ndarray
    lon_of: np.ndarray | None = None
    lat_row: np.ndarray | None = None
    lat_ratio: float = math.inf
    release_dt: float = math.nan  # [s] finite: the brake release near standstill (below)
    path_accel_prev: np.ndarray | None = None  # [M] per a_x: the acceleration along the path just
    #   before step 0 [m/s2] (NaN or None: from u_prev and the velocity)
    rate_max: np.ndarray | None = None  # [M] >= rate: the physical rate bound, the brake release's
    #   along the path (None: rate)

    def __post_init__(self):
        M = np.size(self.lo)
        for name in ("lon_of", "lat_row"):
            if getattr(self, name) is None:
                object.__setattr__(self, name, np.full(M, -1))
        if self.path_accel_prev is None:
            object.__setattr__(self, "path_accel_prev", np.full(M, np.nan))
        if self.rate_max is None:
            object.__setattr__(self, "rate_max", np.array(self.rate, dtype=float))
        for name in ("lo", "hi", "rate", "u_prev", "vel_row", "v_lo", "v_hi", "lon_of", "lat_row", "path_accel_prev",
                     "rate_max"):
            a = np.array(getattr(self, name), dtype=np.int64 if name in ("vel_row", "lon_of", "lat_row")
                         else np.float64).ravel()
            a.setflags(write=False)
            object.__setattr__(self, name, a)
            if a.shape != self.lo.shape:
                raise ValueError(f"control bounds: {name} must have one entry per control")
        if np.any(self.lo > 0) or np.any(self.hi < 0) or np.any(self.rate <= 0) or np.any(self.v_lo > self.v_hi):
            raise ValueError("control bounds: need lo <= 0 <= hi, rate > 0 and v_lo <= v_hi")
        if not np.all(self.rate_max >= self.rate):
            raise ValueError("control bounds: need rate_max >= rate")
        if not self.lat_ratio > 0:
            raise ValueError("control bounds: lat_ratio must be > 0")
        object.__setattr__(self, "_rows", np.flatnonzero(self.vel_row >= 0))
        object.__setattr__(self, "_vrows", self.vel_row[self._rows])
        lat = np.flatnonzero((self.lon_of >= 0) & (self.lat_row >= 0)) if math.isfinite(self.lat_ratio) else np.array([], int)
        object.__setattr__(self, "_lat", lat)
        stop = self._rows[self.v_lo[self._rows] == 0.0] if math.isfinite(self.release_dt) else np.array([], int)
        object.__setattr__(self, "_stop", stop)
        object.__setattr__(self, "_kernel_args", (
            True, *(np.array(getattr(self, k)) for k in ("lo", "hi", "rate", "u_prev", "vel_row", "v_lo", "v_hi",
                                                         "lon_of", "lat_row", "path_accel_prev", "rate_max")),
            float(self.lat_ratio), float(self.release_dt), float(RELEASE_MARGIN),
            *(np.array(a, dtype=np.int64) for a in (self._rows, lat, stop))))  # writable copies: one
        #   compiled specialization of the kernel for every caller

    def clamp(self, u: np.ndarray, u_before: np.ndarray, Ax: np.ndarray, B: np.ndarray,
              path_before: np.ndarray | None = None) -> np.ndarray:
        """u [M] clamped given the previous control u_before [M] and A x_t [n]; path_before [M]:
        the previous step's acceleration along the path per a_x where finite (step 0:
        ``path_accel_prev``; None: from u_before)."""
        u = np.minimum(np.maximum(u, u_before - self.rate), u_before + self.rate)
        u = np.minimum(np.maximum(u, self.lo), self.hi)
        cs = self._stop
        if cs.size:
            r = self.vel_row[cs]
            u[cs] = np.maximum(u[cs], -release_decel(Ax[r], self.release_dt, self.rate_max[cs] / self.release_dt))
        c = self._rows
        if c.size:
            r = self._vrows
            b = B[r, c]
            u[c] = np.minimum(np.maximum(u[c], (self.v_lo[c] - Ax[r]) / b), (self.v_hi[c] - Ax[r]) / b)
        cy = self._lat
        if cy.size:  # |v_y| <= lat_ratio * max(v_x, 0) at the next step (after the v_x clamp above)
            cx, ry = self.lon_of[cy], self.lat_row[cy]
            rx = self.vel_row[cx]
            vx = Ax[rx] + B[rx, cx] * u[cx]
            vmax = self.lat_ratio * np.maximum(vx, 0.0)
            b = B[ry, cy]
            u[cy] = np.minimum(np.maximum(u[cy], (-vmax - Ax[ry]) / b), (vmax - Ax[ry]) / b)
            # across the path: the acceleration normal to the direction of travel within the box
            # of a_y (braking at a heading adds to a_y's part across: 4.4 m/s2 logged at a_y = 4)
            vx, vy = Ax[rx], Ax[ry]
            bx = B[rx, cx]
            speed = np.hypot(vx, vy)
            moving = speed > 1e-6
            nx = np.where(moving, -vy / np.where(moving, speed, 1.0), 0.0)
            ny = np.where(moving, vx / np.where(moving, speed, 1.0), 1.0)
            a_n = nx * u[cx] + ny * u[cy]
            over = np.where(moving, a_n - np.minimum(np.maximum(a_n, self.lo[cy]), self.hi[cy]), 0.0)
            u[cx] = u[cx] - over * nx
            u[cy] = u[cy] - over * ny
            # along the path (class docstring): |v_{t+1}| in the band, by scaling v_{t+1}
            a_before = (speed - np.hypot(vx - bx * u_before[cx], vy - b * u_before[cy])) / bx
            if path_before is not None:
                given = path_before[cx]
                a_before = np.where(np.isfinite(given), given, a_before)
            lo, hi, rate = self.lo[cx], self.hi[cx], self.rate[cx]
            a_lo = np.minimum(np.maximum(a_before - rate, lo), hi)
            a_hi = np.minimum(np.maximum(a_before + rate, lo), hi)
            if math.isfinite(self.release_dt):
                # the release at rate_max: a comfort rate could not release an emergency stop in
                # time, and a release at the comfort rate would cap the braking at about 2 sqrt(v)
                a_lo = np.maximum(a_lo, -release_decel(speed, self.release_dt, self.rate_max[cx] / self.release_dt))
                a_hi = np.maximum(a_hi, a_lo)
            s_hi = np.minimum(speed + bx * a_hi, self.v_hi[cx])
            s_lo = np.minimum(np.maximum(speed + bx * a_lo, 0.0), s_hi)
            vx1, vy1 = vx + bx * u[cx], vy + b * u[cy]
            s1 = np.hypot(vx1, vy1)
            target = np.minimum(np.maximum(s1, s_lo), s_hi)
            fix = target != s1
            if np.any(fix):
                # the direction of v_{t+1}; from standing still, the current one, else along x
                moving1, moving0 = s1 > 1e-9, speed > 1e-9
                dx = np.where(moving1, vx1, np.where(moving0, vx, 1.0))
                dy = np.where(moving1, vy1, np.where(moving0, vy, 0.0))
                norm = np.hypot(dx, dy)
                f = target / norm
                u[cx] = np.where(fix, (f * dx - vx) / bx, u[cx])
                u[cy] = np.where(fix, (f * dy - vy) / b, u[cy])
        return u


def _frozen(a) -> np.ndarray:
    """A read-only C-contiguous float64 copy of a."""
    b = np.array(a, dtype=np.float64, order="C")
    b.setflags(write=False)
    return b


#: factors (G [T, n, r], L0 [n, 0]) of a time-invariant W [n, n] over T steps with x0_cov = 0,
#: keyed by T and W's bytes (every plan of a scene with the same players has the same W: the
#: factorization is done once, ``lq_game.psd_factor``)
_FACTORS: dict[tuple, tuple] = {}


def _noise_factors(W: np.ndarray, T: int) -> tuple[np.ndarray, np.ndarray]:
    """(noise_factor, x0_factor) of the LQ approximations of a game with noise W [n, n] per step
    and a known initial state (``LQGame``'s own factorization, cached)."""
    W = np.ascontiguousarray(W, dtype=np.float64)
    key = (T, W.shape, W.tobytes())
    f = _FACTORS.get(key)
    if f is None:
        n = W.shape[0]
        f = tuple(_frozen(a) for a in (psd_factor(np.broadcast_to(W, (T, n, n))), psd_factor(np.zeros((n, n)))))
        if len(_FACTORS) >= 16:
            _FACTORS.pop(next(iter(_FACTORS), None), None)  # threads may race here: never a KeyError
        _FACTORS[key] = f
    return f


#: effort weights found valid, keyed by their bytes and player sizes (the constrained loop
#: rebuilds the same game once per outer iteration: check R once)
_EFFORT_OK: dict[tuple, bool] = {}


def _check_effort(R: np.ndarray, m: tuple[int, ...]) -> None:
    """Every R^ii [m_i, m_i] of R [N, M, M] symmetric positive definite (ValueError naming the player)."""
    key = (R.shape, m, R.tobytes())
    if key in _EFFORT_OK:
        return
    off = np.concatenate([[0], np.cumsum(m)])
    for i in range(R.shape[0]):
        Rii = R[i][off[i]:off[i + 1], off[i]:off[i + 1]]
        if not np.allclose(Rii, Rii.T) or np.min(np.linalg.eigvalsh(Rii)) <= 0:
            raise ValueError(f"R: R^ii is not symmetric positive definite (player {i})")
    if len(_EFFORT_OK) >= 64:
        _EFFORT_OK.pop(next(iter(_EFFORT_OK), None), None)
    _EFFORT_OK[key] = True


#: the path-independent part of the LQ approximations, keyed by T, m and the bytes of A, B, W, R
#: and R_push (``_template``): every plan of a scene with the same players shares it
_TEMPLATES: dict[tuple, LQGame] = {}


def _template(game: "NonlinearGame") -> LQGame:
    """An LQ game with the game's A [T, n, n], B [T, n, M], W [T, n, n] (factored), effort weights R
    [N, T, M, M] (``effort_weights``) and x0_cov = 0 validated once (cached), its Q, l, theta and
    x0 zeros to be replaced (``LQGame.with_``, which trusts the arrays it keeps)."""
    T, n, N = game.T, game.x0.size, len(game.costs)
    push = None if game.R_push is None else np.ascontiguousarray(game.R_push, dtype=np.float64).tobytes()
    key = (T, tuple(game.m), *(np.ascontiguousarray(a, dtype=np.float64).tobytes() for a in (game.A, game.B, game.W,
                                                                                           game.R)), push)
    lq = _TEMPLATES.get(key)
    if lq is None:
        A, B, W, R, x0_cov = (_frozen(a) for a in (
            np.broadcast_to(game.A, (T, n, n)), np.broadcast_to(game.B, (T,) + game.B.shape),
            np.broadcast_to(game.W, (T, n, n)), game.effort_weights(), np.zeros((n, n))))
        lq = LQGame(A=A, B=B, W=W, Q=np.zeros((N, T + 1, n, n)), l=np.zeros((N, T + 1, n)), R=R, theta=np.zeros(N),
                    x0=np.zeros(n), x0_cov=x0_cov, m=game.m,
                    check=False,  # Gauss-Newton Q are PSD by construction; R checked in NonlinearGame
                    factors=_noise_factors(game.W, T))
        if len(_TEMPLATES) >= 8:
            _TEMPLATES.pop(next(iter(_TEMPLATES), None), None)  # threads may race here: never a KeyError
        _TEMPLATES[key] = lq
    return lq


@dataclass(frozen=True)
class NonlinearGame:
    """A K-player game with linear dynamics and non-quadratic costs.

    A [n, n], B [n, M], W [n, n] (time-invariant); costs: one ``PlayerCost`` per player;
    R: [N, M, M] block-diagonal effort weights (block (j, j) of player i is R^ij); theta [N];
    x0 [n]; T steps of dt [s].
    """

    A: np.ndarray
    B: np.ndarray
    W: np.ndarray
    costs: tuple[PlayerCost, ...]
    R: np.ndarray
    theta: np.ndarray
    x0: np.ndarray
    m: tuple[int, ...]
    T: int
    dt: float
    names: tuple[str, ...] = ()
    bounds: ControlBounds | None = None  # control limits enforced in every rollout (None: none)
    R_push: np.ndarray | None = None  # [T, M] >= 0: extra effort weight on control c at step t,
    #   added to its owner's R^ii_t[c, c] (the constrained loop's push off active clamps)

    def __post_init__(self):
        if self.bounds is not None and self.bounds.lo.size != sum(self.m):
            raise ValueError("bounds: one entry per control")
        if self.R_push is not None and (np.shape(self.R_push) != (self.T, sum(self.m)) or np.any(self.R_push < 0)):
            raise ValueError("R_push: [T, M], non-negative")
        _check_effort(np.asarray(self.R, dtype=float), tuple(self.m))

    def lq_approximation(self, X: np.ndarray, theta: np.ndarray) -> LQGame:
        """The LQ game of the costs quadratized about X [T+1, n]."""
        N, T, n = len(self.costs), self.T, self.x0.size
        Q = np.empty((N, T + 1, n, n))
        l = np.empty((N, T + 1, n))
        for i, c in enumerate(self.costs):
            quadratize(c, X, out=(Q[i], l[i]))
        Q.setflags(write=False)  # handed over: the LQ game keeps them without a copy
        l.setflags(write=False)
        first = self.__dict__.get("_lq_first")
        if first is not None:  # the path-independent parts (and W's factor) from the first one
            return first.with_(Q=Q, l=l, theta=theta)
        lq = _template(self).with_(Q=Q, l=l, theta=theta, x0=_frozen(self.x0), names=self.names, dt=self.dt)
        self.__dict__["_lq_first"] = lq
        return lq

    def effort_weights(self) -> np.ndarray:
        """R [N, T, M, M]: the effort weights per step, with R_push on each owner's diagonal."""
        N, T = len(self.costs), self.T
        R = np.broadcast_to(self.R[:, None], (N, T) + self.R.shape[1:])
        if self.R_push is None or not np.any(self.R_push):
            return R
        R = R.copy()
        off = np.concatenate([[0], np.cumsum(self.m)])
        for i in range(N):
            c = np.arange(off[i], off[i + 1])
            R[i][:, c, c] += self.R_push[:, c]
        return R

    def rollout(self, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(X [T+1, n], U [T, M]) from x0 under U [T, M], clamped to the bounds (compiled:
        ``_kernels.clamped_rollout_kernel``; ``rollout_reference`` is the same in Python)."""
        return _clamped_rollout(self, None, np.array(U, dtype=float), None, None, 0.0)

    def rollout_reference(self, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``rollout`` step by step in Python with ``ControlBounds.clamp`` (the reference)."""
        X = np.empty((self.T + 1, self.x0.size))
        U = np.array(U, dtype=float)
        X[0] = self.x0
        for t in range(self.T):
            Ax = self.A @ X[t]
            if self.bounds is not None:
                U[t] = self.bounds.clamp(U[t], U[t - 1] if t else self.bounds.u_prev, Ax, self.B,
                                         None if t else self.bounds.path_accel_prev)
            X[t + 1] = Ax + self.B @ U[t]
        return X, U


@dataclass(frozen=True)
class IleqResult:
    """Outcome of the iterative LEQ game.

    X [T+1, n], U [T, M]: the final nominal (mean) path; P [T, M, n]: feedback gains of the last
    LQ approximation; theta [N]: the thetas actually used (after any breakdown shrinking);
    lq_game: the last LQ approximation the Riccati core solved, with the thetas it was solved
    with (P and the plan come from it; for cross-checks); only when no approximation could be
    solved, the approximation about the final path.
    """

    X: np.ndarray
    U: np.ndarray
    P: np.ndarray
    theta: np.ndarray
    converged: bool
    iterations: int
    solve_time_s: float
    shrunk: tuple[int, ...] = ()
    reason: str | None = None
    lq_game: LQGame | None = None
    history: tuple[float, ...] = field(default=(), repr=False)
    rebounds: int = 0  # breakdowns answered by mapping the thetas onto the bound again (``rebound``)


Rebound = Callable[[LQGame, int], "np.ndarray | None"]


def solve_ileq(game: NonlinearGame, U0: np.ndarray | None = None,
               settings: IleqSettings = IleqSettings(), rebound: Rebound | None = None) -> IleqResult:
    """Run the iterative LEQ game from the control guess U0 [T, M] (zeros when None).

    ``rebound(lq, i) -> theta [N] or None``: on a breakdown of player i, the thetas to go on with
    for the LQ game ``lq`` that broke down (its ``theta`` the ones that did; each new |theta_j| at
    most the old, same sign), None to halve theta_i (module docstring).
    Never raises for numerical trouble: a breakdown shrinks theta, a singular LQ game or a budget
    overrun stops with the best iterate so far and a ``reason``.
    """
    t_start = time.perf_counter()
    T, M = game.T, sum(game.m)
    if settings.focus is not None and not 0 <= settings.focus < len(game.m):
        raise ValueError(f"focus: player {settings.focus} of {len(game.m)}")
    X, U = game.rollout(np.zeros((T, M)) if U0 is None else U0)
    theta = np.array(game.theta, dtype=float)
    halvings = np.zeros(theta.size, dtype=int)
    shrunk: set[int] = set()
    P = np.zeros((T, M, game.x0.size))
    lq = solved = None  # the last approximation tried / the last one solved
    moves: list[float] = []
    converged, reason, it, rebounds = False, None, 0, 0
    full_step = False  # the last accepted step was the full one (eps = 1) of the LQ game ``solved``
    while it < settings.max_iter:
        if time.perf_counter() - t_start > settings.time_budget_s:
            reason = "time budget"
            break
        lq = game.lq_approximation(X, theta)
        if full_step and settings.reuse_same_model and _same_model(solved, lq):
            # the LQ game just solved, whose full step (eps = 1) gave X, U: the clamped rollout of
            # its equilibrium strategy from x0, so this iteration's step is zero (module docstring)
            it += 1
            moves.append(0.0)
            converged = True
            break
        groups = np.zeros(len(game.m), dtype=int) if settings.focus is None else components(lq)
        try:
            P, a = _gains(lq, groups)
        except BreakdownError as exc:
            new = rebound(lq, exc.player) if rebound is not None and rebounds < settings.max_rebounds else None
            if new is not None:
                new = np.asarray(new, dtype=float)
                if new.shape != theta.shape or not np.all(np.abs(new) <= np.abs(theta)) or np.any(new * theta < 0):
                    raise ValueError("rebound: thetas must keep their signs and not grow")
                rebounds += 1
                theta = new
                continue
            i = exc.player
            shrunk.add(i)
            halvings[i] += 1
            theta[i] = 0.0 if (halvings[i] > settings.max_theta_halvings
                               or abs(theta[i]) / 2 < settings.theta_zero_below) else theta[i] / 2
            continue
        except NonUniqueEquilibriumError as exc:
            reason = str(exc)
            break
        it += 1
        solved = lq
        d = a + np.einsum("tmn,tn->tm", P, X[:-1]) + U  # offset in deviation coordinates
        Xn, Un, dev, full_step, accepted = _line_search(game, X, U, P, d, groups, settings)
        if not accepted:
            reason = "step size control failed"
            break
        if settings.focus is not None:
            dev = dev[_state_groups(groups, X.shape[1]) == groups[settings.focus]]
        move = float(dev.max())
        X, U = Xn, Un
        moves.append(move)
        if move < settings.tol:
            converged = True
            break
    else:
        reason = reason or "iteration limit"
    if solved is None:  # nothing solved: the approximation about the final path
        solved = game.lq_approximation(X, theta)
    return IleqResult(X=X, U=U, P=P, theta=theta, converged=converged, iterations=it,
                      solve_time_s=time.perf_counter() - t_start, shrunk=tuple(sorted(shrunk)),
                      reason=None if converged else reason, lq_game=solved, history=tuple(moves),
                      rebounds=rebounds)


#: [1] rounding of l between two Gauss-Newton models of the same affine residuals about two paths
#: (``r(X) - J X`` at two X), relative to 1 + max |l|: at most 1.4e-14 absolute on the planner's
#: scenes (benchmarks/profile_plan.py)
SAME_MODEL_RTOL = 1e-12


def _same_model(a: LQGame | None, b: LQGame) -> bool:
    """True when the LQ game b is a up to rounding: the same thetas, bit-identical Q and l within
    ``SAME_MODEL_RTOL`` (1 + max |l|) (A, B, W, R are the game's own in both)."""
    if a is None or not np.array_equal(a.theta, b.theta):
        return False
    if float(np.max(np.abs(a.l - b.l))) > SAME_MODEL_RTOL * (1.0 + float(np.max(np.abs(a.l)))):
        return False
    return bool(np.array_equal(a.Q, b.Q))


_NO_BOUNDS = (False,) + tuple(np.zeros(1) for _ in range(4)) + (np.zeros(1, np.int64),) + tuple(
    np.zeros(1) for _ in range(2)) + (np.zeros(1, np.int64),) * 2 + (np.zeros(1),) * 2 + (1.0, 1.0, 1.0) + (
    np.zeros(0, np.int64),) * 3


def _clamped_rollout(game: NonlinearGame, X, U, P, d, eps: float) -> tuple[np.ndarray, np.ndarray]:
    """The compiled rollout (``_kernels.clamped_rollout_kernel``): with X None open loop under U,
    else the feedback pass of ``_rollout_feedback``."""
    A, B = _dense_dynamics(game)
    feedback = X is not None
    if not feedback:
        X, P, d = np.zeros((1, 1)), np.zeros((1, 1, 1)), np.zeros((1, 1))
    x0 = np.array(X[0] if feedback else game.x0, dtype=np.float64)
    args = game.bounds._kernel_args if game.bounds is not None else _NO_BOUNDS
    return _kernels.clamped_rollout_kernel(A, B, x0, X, U, P, d, float(eps), feedback, *args)


def _dense_dynamics(game: NonlinearGame) -> tuple[np.ndarray, np.ndarray]:
    """A, B as C-contiguous, writable float64 (the kernel's one compiled signature; the copies of a
    read-only A and B that own their data are kept on the game for its further rollouts)."""
    out = game.__dict__.get("_dense")
    if out is None:
        out = []
        for M in (game.A, game.B):
            if not (M.flags.c_contiguous and M.flags.writeable and M.dtype == np.float64):
                M = np.array(M, dtype=np.float64, order="C")
            out.append(M)
        out = (out[0], out[1])
        if all(not M.flags.writeable and M.flags.owndata for M in (game.A, game.B)):  # they cannot change
            game.__dict__["_dense"] = out
    return out


def warm_up_loop() -> None:
    """Load (or compile) the kernels of the iterative loop: the rollout in both of its uses and the
    cost kernels (``models._cost_kernels``) of every term kind (``riccati.warm_up`` calls it)."""
    from riskgame.models.constraints import Bound, Spacing
    from riskgame.models.costs import Hinge, Path, Penalty, Proximity, Tracking
    from riskgame.models.dynamics import joint_matrices

    n, T = 8, 2
    A, B = joint_matrices(2, 0.1)
    b = ControlBounds(lo=-np.ones(4), hi=np.ones(4), rate=np.ones(4), u_prev=np.zeros(4), vel_row=[2, -1, 6, -1],
                      v_lo=np.zeros(4), v_hi=np.ones(4), lon_of=[-1, 0, -1, 2], lat_row=[-1, 3, -1, 7],
                      lat_ratio=0.2, release_dt=0.1)
    cost = PlayerCost(n, (Tracking(n, 2, 1.0, 1.0), Path(n, 0, np.array([0.0, 1.0]), np.zeros(2), 1.0),
                          Hinge(n, 1, 1.0, 1.0, 1.0, 0, 1e9, 1.0), Proximity(n, 0, (4,), 1.0),
                          Penalty(Spacing(n, 0, (4,), (("k",),)), np.zeros((T + 1, 1)), 1.0),
                          Penalty(Spacing(n, 0, (4,), (("s",),), slack=np.zeros((T + 1, 1))), np.zeros((T + 1, 1)), 1.0),
                          Penalty(Bound(n, (2,), (1.0,), (1.0,), (("b",),)), np.zeros((T + 1, 1)), 1.0)))
    game = NonlinearGame(A=A, B=B, W=np.eye(n), costs=(cost, cost), R=np.tile(np.eye(4), (2, 1, 1)),
                         theta=np.zeros(2), x0=np.zeros(n), m=(2, 2), T=T, dt=0.1, bounds=b)
    X, U = game.rollout(np.zeros((T, 4)))
    _rollout_feedback(game, X, U, np.zeros((T, 4, n)), np.zeros((T, 4)), 1.0)
    game.lq_approximation(X, game.theta)


def components(lq: LQGame) -> np.ndarray:
    """[N] int: the interaction component of each player in ``lq`` (labels 0, 1, ...; the
    component of player 0 is 0).

    The state is read as one block of ``n / N`` states per player (the planner's agents). Players
    i and j are linked when, at some step, a player's quadratic cost couples their blocks (a
    nonzero block (i, j) of some Q^p_t), or A or W does, or player j's controls drive block i
    (B). A component is a connected set of that graph. No cost, dynamics or noise of its players
    involves another block, so the coupled Riccati recursion (cost-to-go, gain system, risk step)
    splits exactly into independent games, one per component: the rest of the game cannot move a
    component's strategies. A game without such blocks (n not a multiple of N) is one component.
    """
    N, n = len(lq.m), lq.n
    if n % N:
        return np.zeros(N, dtype=int)
    s = n // N

    def pattern(X, cols):  # [..., n, cols] -> [n, cols]: where some step has a nonzero (or a NaN)
        return (np.reshape(X, (-1, n * cols)) != 0.0).any(axis=0).reshape(n, cols)

    def blocks(X):  # [..., n, n] -> [N, N]: block (i, j) has a nonzero
        return pattern(X, n).reshape(N, s, N, s).any(axis=(1, 3))

    owner = np.repeat(np.arange(N), lq.m)  # the player of each control
    drives = pattern(lq.B, owner.size).reshape(N, s, owner.size).any(axis=1)  # [N, M]
    linked = blocks(lq.Q) | blocks(lq.A) | blocks(lq.W)
    for p in range(N):
        linked[:, p] |= drives[:, owner == p].any(axis=1)
    linked |= linked.T
    label = np.full(N, -1)
    for k in range(N):
        if label[k] >= 0:
            continue
        member = np.zeros(N, dtype=bool)
        member[k] = True
        while True:
            grown = member | linked[member].any(axis=0)
            if (grown == member).all():
                break
            member = grown
        label[member] = label.max() + 1
    return label


def interacting(lq: LQGame, k: int) -> np.ndarray:
    """[N] bool: the players whose paths player ``k``'s equilibrium strategy in ``lq`` depends on,
    its interaction component (``components``)."""
    c = components(lq)
    return c == c[k]


def _state_groups(groups: np.ndarray, n: int) -> np.ndarray:
    """[n] the group of each state: blocks of n / N states per player (all in group 0 for a single group)."""
    return np.repeat(groups, n // groups.size) if groups.any() else np.zeros(n, dtype=int)


def _gains(lq: LQGame, groups: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Step 2, the feedback gains (P [T, M, n], alpha [T, M]) of ``lq``, solved as one game per
    group of players (``groups`` [N] labels of independent components, ``components``): the coupled
    recursion splits exactly, so the sub-games' gains are the joint game's, to rounding, at
    sum_c n_c^3 instead of n^3 per step; the gains across groups are 0. A breakdown names the
    player of ``lq``. One group: ``riccati_gains`` of ``lq`` itself."""
    if not groups.any():
        return riccati_gains(lq)[:2]
    T, n, M = lq.T, lq.n, lq.M
    P, alpha = np.zeros((T, M, n)), np.zeros((T, M))
    rows, cols, off, s = _state_groups(groups, n), np.repeat(groups, lq.m), lq.offsets, n // groups.size
    w_const = lq.W.strides[0] == 0 or bool(_kernels.constant_in_time(lq.W))
    for g in range(int(groups.max()) + 1):
        players = np.flatnonzero(groups == g)
        first, last = int(players[0]), int(players[-1])
        if last - first == players.size - 1:  # consecutive players: their blocks are slices (views)
            who, r, u = slice(first, last + 1), slice(s * first, s * (last + 1)), slice(off[first], off[last + 1])
            rr, ru, uu, ur = (r, r), (r, u), (u, u), (u, r)
        else:  # gathers
            who, r, u = players, np.flatnonzero(rows == g), np.flatnonzero(cols == g)
            rr, ru, uu, ur = (r[:, None], r), (r[:, None], u), (u[:, None], u), (u[:, None], r)
        part = {"A": lq.A[:, rr[0], rr[1]], "B": lq.B[:, ru[0], ru[1]], "W": lq.W[:, rr[0], rr[1]],
                "Q": lq.Q[who][:, :, rr[0], rr[1]], "l": lq.l[who][:, :, r], "R": lq.R[who][:, :, uu[0], uu[1]],
                "theta": lq.theta[who], "x0": lq.x0[r], "x0_cov": lq.x0_cov[rr[0], rr[1]]}
        for a in part.values():
            a.setflags(write=False)  # parts of a validated game: trusted (only their shapes are checked)
        factors = _noise_factors(part["W"][0], T) if w_const and not np.any(part["x0_cov"]) else None
        sub = LQGame(**part, m=tuple(lq.m[k] for k in players), check=False, factors=factors,
                     trusted=frozenset(part))
        try:
            Pg, ag, _ = riccati_gains(sub)
        except BreakdownError as exc:
            raise BreakdownError(int(players[exc.player]), exc.step) from None
        P[:, ur[0], ur[1]] = Pg
        alpha[:, u] = ag
    return P, alpha


def _line_search(game: NonlinearGame, X: np.ndarray, U: np.ndarray, P: np.ndarray, d: np.ndarray,
                 groups: np.ndarray, settings: IleqSettings) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool, bool]:
    """Step 3: ``(Xn, Un, dev, full step, accepted)``, dev [n] the largest move of each state. Each group of players (``groups`` [N] labels:
    independent components, or one group) has its own step size eps, halved while that group's
    path would move by more than ``trust`` (or not finite), at most ``max_halvings`` times. The
    groups' dynamics are independent, so one group's step does not change another's path. One
    group is the single step size of Alg. 1 (eps d scaled by powers of 2: the same bits)."""
    per_control = np.repeat(groups, game.m)
    rows = _state_groups(groups, X.shape[1])
    eps = np.ones(int(groups.max()) + 1)
    for _ in range(settings.max_halvings + 1):
        Xn, Un = _rollout_feedback(game, X, U, P, d * eps[per_control][None, :], 1.0)
        dev = np.abs(Xn - X).max(axis=0)
        worst = np.zeros(eps.size)
        np.maximum.at(worst, rows, dev)  # NaN propagates: not accepted
        bad = ~(worst <= settings.trust)
        if not bad.any():
            return Xn, Un, dev, bool(np.all(eps == 1.0)), True
        eps[bad] *= 0.5
    return Xn, Un, dev, False, False


def _rollout_feedback(game: NonlinearGame, X: np.ndarray, U: np.ndarray, P: np.ndarray,
                      d: np.ndarray, eps: float) -> tuple[np.ndarray, np.ndarray]:
    """x_{t+1} = A x + B u with u_t = U_t - P_t (x_t - X_t) - eps d_t (clamped to the bounds),
    compiled (``_rollout_feedback_reference`` is the same in Python)."""
    return _clamped_rollout(game, np.ascontiguousarray(X), np.ascontiguousarray(U), np.ascontiguousarray(P),
                            np.ascontiguousarray(d), eps)


def _rollout_feedback_reference(game: NonlinearGame, X: np.ndarray, U: np.ndarray, P: np.ndarray,
                                d: np.ndarray, eps: float) -> tuple[np.ndarray, np.ndarray]:
    """``_rollout_feedback`` step by step in Python with ``ControlBounds.clamp``."""
    Xn = np.empty_like(X)
    Un = np.empty_like(U)
    Xn[0] = X[0]
    bounds = game.bounds
    for t in range(game.T):
        Un[t] = U[t] - P[t] @ (Xn[t] - X[t]) - eps * d[t]
        Ax = game.A @ Xn[t]
        if bounds is not None:
            Un[t] = bounds.clamp(Un[t], Un[t - 1] if t else bounds.u_prev, Ax, game.B,
                                 None if t else bounds.path_accel_prev)
        Xn[t + 1] = Ax + game.B @ Un[t]
    return Xn, Un
