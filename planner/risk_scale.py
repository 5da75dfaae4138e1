"""theta on a scale that means the same in every scene.

The effect of a risk parameter grows with ``theta / theta*``, theta* the scene's breakdown bound:
the largest theta with ``I - theta G'Z G`` positive definite at every step (Wang et al. 2020,
Sec. IV: the "neurotic breakdown" of the risk-sensitive recursion; ``solvers.riccati.RiccatiPass``).
A raw theta of +2 is mild in one scene and breaks the recursion down in another. The user's theta
(the paper's range [-5, 5], from CMetric and the risk map, or given) is therefore mapped onto the
game relative to that bound (``mode = "bound"``), for theta_user_i >= 0 as

    theta_game_i = (min(theta_user_i, 5) / 5) * rho * theta*_i

so +5 is strongly risk-averse but inside the bound (``rho < 1``) in every scene. The
risk-seeking side (``seeking = "premium"``, the default) is made as strong as the averse side by
what theta does to the criterion: for one noise mode of the cost, Psi = lambda w^2 / 2 with
w ~ N(0, 1), the entropic criterion is (1/theta) log E exp(theta Psi) = -log(1 - kappa) / (2 theta)
with kappa = theta lambda, i.e. the risk-neutral premium lambda / 2 times

    f(kappa) = -log(1 - kappa) / kappa      (f(0) = 1; increasing; -> inf at kappa = 1, -> 0 as kappa -> -inf)

On the scene's tightest mode (kappa = theta_game / theta*), +theta multiplies the premium by
m = f(rho theta / 5) and -theta divides it by the same m:

    theta_user >= 0:  kappa = rho theta_user / 5
    theta_user <  0:  kappa = -x,  f(-x) = log(1 + x) / x = 1 / f(rho |theta_user| / 5)

At rho = 0.7, +5 multiplies the premium by 1.72 and -5 plays at kappa = -1.72 (against -0.70 for
a mirror image, which reduced the premium only by a factor 1.32). ``seeking = "mirror"`` keeps
the mirror image, theta_game = (theta_user / 5) rho theta* on both sides. The risk-seeking side
never breaks down for a positive semi-definite cost, so it may go beyond the bound.

theta* is the scene's breakdown bound in the LQ approximation about the plan (``scene_bound``):
the risk-neutral pass gives each player's margin b0_i = min_t 1 / lambda_max(G'Z^i_{t+1}G) with
Z from theta = 0; but Z grows with a positive theta (the risk-averse cost-to-go is larger), so the
recursion breaks down well before b0 (measured in the merge: b0 about 19, breakdown between 1.7
and 3.3). The bound used is therefore s* b0, s* the largest fraction (bisection, ``iterations``
passes) at which the recursion with every player at s b0_i at once still holds: all players
averse together. That is not always the tightest case: a risk-seeking opponent can break an averse
player down earlier; where the thetas played have mixed signs the planner takes the smaller of it
and the bound along the played thetas (``scene_bound(direction=...)``; ``planner.core._bound``;
on 40 random 3-player games the all-averse bound broke down at +-5 in some, this one in none). The planner computes it about its initial guess and then on the game
actually solved (its constraint penalties included), carries it over between plans
(``WarmStart.bounds``) and refreshes it on the game solved every ``refresh_steps`` plans and
after a new player appears, once the plan is out (``planner.core.refresh_bounds``).
The constraint penalties' curvature can lower the breakdown point during a solve below that bound:
a solve that still breaks down halves the theta (and says so), and that player's carried bound is
lowered by the same factor, rising again by at most 2x per refresh (``planner.core``).
``mode = "raw"`` plays the user's theta as given.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class RiskScale:
    """How the user's theta becomes the game's (units: theta is 1/cost)."""

    mode: str = "bound"  # "bound": relative to the scene's breakdown bound; "raw": as given
    user_max: float = 5.0  # |theta| at the ends of the user's scale (the paper's range)
    rho: float = 0.7  # +user_max plays at rho * theta*: inside the bound (0 < rho < 1)
    max_bound: float = 1e3  # theta* above this (little noise acts on the player) counts as this
    iterations: int = 6  # bisection passes for the breakdown fraction s* (precision 2^-iterations)
    refresh_steps: int = 10  # plans between two computations of the bound (carried in between)
    seeking: str = "premium"  # theta < 0: "premium" (divides the risk premium as +theta multiplies it) or "mirror"

    def __post_init__(self):
        if self.mode not in ("bound", "raw"):
            raise ValueError(f"risk scale mode must be 'bound' or 'raw', got {self.mode!r}")
        if self.seeking not in ("premium", "mirror"):
            raise ValueError(f"risk scale seeking must be 'premium' or 'mirror', got {self.seeking!r}")
        if not (self.user_max > 0 and 0 < self.rho < 1 and self.max_bound > 0):
            raise ValueError("risk scale: need user_max > 0, 0 < rho < 1, max_bound > 0")
        if self.iterations < 1 or self.refresh_steps < 1:
            raise ValueError("risk scale: need iterations >= 1 and refresh_steps >= 1")


def neutral_margin(lq) -> np.ndarray | None:
    """b0_i [N]: each player's margin min_t 1 / lambda_max(G'Z^i_{t+1}G) in the risk-neutral pass
    of ``lq`` (its own thetas ignored); None when the coupled system is singular (no bound known).
    ``scene_bound`` computes it, or takes it to save the pass when several bounds of one game are
    wanted."""
    from riskgame.solvers.lq_game import BreakdownError, NonUniqueEquilibriumError
    from riskgame.solvers.riccati import riccati_pass

    try:
        return riccati_pass(lq.with_theta(np.zeros(lq.N)), bound=True).theta_max
    except (BreakdownError, NonUniqueEquilibriumError):
        return None


def scene_bound(lq, scale: RiskScale, direction=None, margin=None) -> np.ndarray:
    """theta*_i [N] of the LQ game ``lq`` (its own thetas ignored): s* b0_i, see the module
    docstring. A player on whose cost no noise acts has b0 = inf (reported as inf).

    ``direction`` [N] in [-``seeking_reach`` / rho, 1] (default: all 1, every player averse together): s*
    is the largest fraction at which the recursion with player i at ``s direction_i b0_i`` still
    holds, i.e. the bound along the thetas actually played (``direction(theta_user, scale)``). A risk-seeking
    opponent can break an averse player down earlier than an averse one (measured in the
    equilibrium merge, ``experiments/equilibrium.py``), so the all-averse case is not always the
    tightest. ``margin``: b0 [N] from ``neutral_margin(lq)``, if already known (None computes it)."""
    from riskgame.solvers.lq_game import BreakdownError, NonUniqueEquilibriumError
    from riskgame.solvers.riccati import riccati_pass

    N = lq.N
    b0 = neutral_margin(lq) if margin is None else margin
    if b0 is None:  # a singular coupled system: no bound known
        return np.full(N, np.inf)
    capped = np.where(np.isfinite(b0) & (b0 > 0), np.minimum(b0, scale.max_bound), scale.max_bound)
    d = np.ones(N) if direction is None else np.clip(np.asarray(direction, float), -seeking_reach(scale) / scale.rho, 1.0)
    lo, hi = 0.0, 1.0
    for _ in range(scale.iterations):
        mid = 0.5 * (lo + hi)
        try:
            riccati_pass(lq.with_theta(mid * d * capped), bound=False)
            lo = mid
        except BreakdownError:
            hi = mid
        except NonUniqueEquilibriumError:
            hi = mid
    return np.where(np.isfinite(b0), lo * capped, np.inf)


def premium_factor(kappa: np.ndarray) -> np.ndarray:
    """f(kappa) = -log(1 - kappa) / kappa [same shape] for kappa < 1: the entropic criterion of one
    Gaussian noise mode over its risk-neutral value (module docstring); f(0) = 1."""
    k = np.asarray(kappa, float)
    small = np.abs(k) < 1e-6
    safe = np.where(small, 0.5, k)
    return np.where(small, 1.0 + 0.5 * k + k * k / 3.0, -np.log1p(-safe) / safe)


def _seeking_kappa(ka: np.ndarray) -> np.ndarray:
    """x >= 0 with f(-x) f(ka) = 1 [same shape] for averse kappas ka in [0, 1): Newton on
    log(1 + x) - c x, c = 1 / f(ka), from the series x = ka + 5/6 ka^2 + O(ka^3) (below 0.05; alone
    below 1e-5) or the Lambert-W root (branch -1) above."""
    from scipy.special import lambertw

    ka = np.asarray(ka, float)
    series = ka + 5.0 / 6.0 * ka * ka
    tiny = ka < 1e-5
    c = 1.0 / premium_factor(np.where(tiny, 0.5, ka))
    x = np.where(ka < 0.05, series, np.real(-lambertw(-c * np.exp(-c), -1) / c) - 1.0)
    for _ in range(4):
        x = x - (np.log1p(x) - c * x) / (1.0 / (1.0 + x) - c)  # the derivative is < 0 at the root
    return np.where(tiny, series, x)


def _averse_kappa(x: float) -> float:
    """The inverse of ``_seeking_kappa``: ka in [0, 1) with f(ka) = 1 / f(-x), x >= 0 (Newton on
    -log(1 - ka) - m ka, m = x / log(1 + x), from the series ka = x - 5/6 x^2 or the Lambert-W
    root, branch 0)."""
    from scipy.special import lambertw

    series = x - 5.0 / 6.0 * x * x
    if x < 1e-5:
        return series
    m = x / math.log1p(x)
    k = series if x < 0.05 else 1.0 + float(np.real(lambertw(-m * math.exp(-m), 0))) / m
    for _ in range(4):
        k = min(max(k - (-math.log1p(-k) - m * k) / (1.0 / (1.0 - k) - m), 0.0), 1.0 - 1e-15)
    return k


def kappa(theta_user: np.ndarray, scale: RiskScale) -> np.ndarray:
    """theta_game / theta* [N] for the user's thetas [N] (clipped to +-user_max; module
    docstring): rho u on the averse side (u = theta_user / user_max), and on the seeking side the
    mirror (rho u) or the premium-matched -x."""
    u = np.clip(np.asarray(theta_user, float), -scale.user_max, scale.user_max) / scale.user_max
    k = scale.rho * u
    if scale.seeking == "mirror" or not np.any(u < 0):
        return k
    seek = -_seeking_kappa(np.abs(np.where(u < 0, k, 0.0)))
    return np.where(u < 0, seek, k)


def seeking_reach(scale: RiskScale) -> float:
    """|kappa| of -user_max: how far beyond -rho the seeking side reaches (rho for "mirror")."""
    return float(-kappa(np.array([-scale.user_max]), scale)[0])


def direction(theta_user: np.ndarray, scale: RiskScale) -> np.ndarray:
    """The played thetas as a direction for ``scene_bound`` [N]: kappa / rho (1 at +user_max)."""
    return kappa(theta_user, scale) / scale.rho


def _bounds(bound, scale: RiskScale) -> np.ndarray:
    b = np.asarray(bound, float)
    return np.where(np.isfinite(b) & (b > 0), np.minimum(b, scale.max_bound), scale.max_bound)


def game_theta(theta_user: np.ndarray, bound: np.ndarray, scale: RiskScale) -> np.ndarray:
    """The game's thetas [N] for the user's ``theta_user`` [N] and the bounds ``bound`` [N]
    (theta*_i > 0; inf or NaN: no noise acts on that player's cost, ``max_bound`` is used)."""
    if scale.mode == "raw":
        return np.clip(np.asarray(theta_user, float), -scale.user_max, scale.user_max)
    return kappa(theta_user, scale) * _bounds(bound, scale)


def user_theta(theta_game: float, bound: float, scale: RiskScale) -> float:
    """The inverse of :func:`game_theta` for one player: a game theta on the user's scale
    (a theta shrunk for breakdown, reported in the user's terms)."""
    if scale.mode == "raw":
        return float(theta_game)
    k = float(theta_game) / float(_bounds(bound, scale))
    if k < 0 and scale.seeking == "premium":
        k = -_averse_kappa(-k)
    return k * scale.user_max / scale.rho
