"""theta on a scale that means the same in every scene.

The effect of a risk parameter grows with ``theta / theta*``, theta* the scene's breakdown bound:
the largest theta with ``I - theta G'Z G`` positive definite at every step (Wang et al. 2020,
Sec. IV: the "neurotic breakdown" of the risk-sensitive recursion; ``solvers.riccati.RiccatiPass``).
A raw theta of +2 is mild in one scene and breaks the recursion down in another. The user's theta
(the paper's range [-5, 5], from CMetric and the risk map, or given) is therefore mapped onto the
game relative to that bound (``mode = "bound"``):

    theta_game_i = (clip(theta_user_i, -5, 5) / 5) * rho * theta*_i

so +5 is strongly risk-averse but inside the bound (``rho < 1``) in every scene, and -5 is as
strongly risk-seeking as +5 is averse (the risk-seeking side never breaks down for a positive
semi-definite cost, so it is scaled by the same bound).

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

    def __post_init__(self):
        if self.mode not in ("bound", "raw"):
            raise ValueError(f"risk scale mode must be 'bound' or 'raw', got {self.mode!r}")
        if not (self.user_max > 0 and 0 < self.rho < 1 and self.max_bound > 0):
            raise ValueError("risk scale: need user_max > 0, 0 < rho < 1, max_bound > 0")
        if self.iterations < 1 or self.refresh_steps < 1:
            raise ValueError("risk scale: need iterations >= 1 and refresh_steps >= 1")


def scene_bound(lq, scale: RiskScale, direction=None) -> np.ndarray:
    """theta*_i [N] of the LQ game ``lq`` (its own thetas ignored): s* b0_i, see the module
    docstring. A player on whose cost no noise acts has b0 = inf (reported as inf).

    ``direction`` [N] in [-1, 1] (default: all 1, every player averse together): s* is the
    largest fraction at which the recursion with player i at ``s direction_i b0_i`` still holds,
    i.e. the bound along the thetas actually played (``theta_user / user_max``). A risk-seeking
    opponent can break an averse player down earlier than an averse one (measured in the
    equilibrium merge, ``experiments/equilibrium.py``), so the all-averse case is not always the
    tightest."""
    from riskgame.solvers.lq_game import BreakdownError, NonUniqueEquilibriumError
    from riskgame.solvers.riccati import riccati_pass

    N = lq.N
    try:
        b0 = riccati_pass(lq.with_theta(np.zeros(N)), bound=True).theta_max
    except (BreakdownError, NonUniqueEquilibriumError):  # a singular coupled system: no bound known
        return np.full(N, np.inf)
    capped = np.where(np.isfinite(b0) & (b0 > 0), np.minimum(b0, scale.max_bound), scale.max_bound)
    d = np.ones(N) if direction is None else np.clip(np.asarray(direction, float), -1.0, 1.0)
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


def game_theta(theta_user: np.ndarray, bound: np.ndarray, scale: RiskScale) -> np.ndarray:
    """The game's thetas [N] for the user's ``theta_user`` [N] and the bounds ``bound`` [N]
    (theta*_i > 0; inf or NaN: no noise acts on that player's cost, ``max_bound`` is used)."""
    u = np.clip(np.asarray(theta_user, float), -scale.user_max, scale.user_max)
    if scale.mode == "raw":
        return u
    b = np.asarray(bound, float)
    b = np.where(np.isfinite(b) & (b > 0), np.minimum(b, scale.max_bound), scale.max_bound)
    return u / scale.user_max * scale.rho * b


def user_theta(theta_game: float, bound: float, scale: RiskScale) -> float:
    """The inverse of :func:`game_theta` for one player: a game theta on the user's scale
    (a theta shrunk for breakdown, reported in the user's terms)."""
    if scale.mode == "raw":
        return float(theta_game)
    b = bound if math.isfinite(bound) and bound > 0 else scale.max_bound
    return float(theta_game) * scale.user_max / (scale.rho * min(b, scale.max_bound))
