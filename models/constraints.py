"""Constraints ``g(x_t) <= 0`` of the game's players, each knowing its value and Jacobian.

A constraint acts on a few state coordinates ``cols`` of the joint state x [n] and gives, along a
path X [T+1, n], ``evaluate(X) -> (g [T+1], dg/dx[cols] [T+1, len(cols)])``. Steps where it does
not apply (step 0, which no control can change; the other order of a pair) hold ``INACTIVE``,
a satisfied value with zero Jacobian. ``key`` names it across replans (agent ids, not indices), so
its multipliers can be warm-started. The augmented-Lagrangian term that enforces it in the game is
``models.costs.Penalty``; the outer loop is ``solvers.constrained``.

* ``Spacing``: the follower keeps a speed-dependent gap to the leader when their lateral extents
  overlap or are about to (``models.spacing``):

      h = s0 + T_h v_f + smax((v_f^2 - v_l^2) / (2 b)) - gap,   gap = (x_l - x_f) - (L_f + L_l)/2
      g = gamma(c) (h - sigma_t),   c = |y_f - y_l| - (W_f + W_l)/2  (lateral clearance)

  ``smax(z) = (z + sqrt(z^2 + eps^2)) / 2`` is a smooth max(0, z), above it by at most eps/2
  (conservative); ``gamma`` is the C1 smoothstep of the lateral offset that is 0 from a
  clearance of ``lateral_gate`` on and 1 when the centres are aligned:
  ``s = clip((gate - c) / (gate + (W_f + W_l)/2), 0, 1)``, ``gamma = 3 s^2 - 2 s^3``. Since
  ``gamma h <= 0`` holds exactly when ``h <= 0`` wherever gamma > 0, the gate's size does not
  weaken the constraint for any lateral overlap; it only lets the penalty's gradient point
  sideways too (out of the lane is a way to restore the gap) all the way to full overlap. It
  applies at the steps where the follower is behind the leader (centre x); the pair's other
  order is its own constraint. ``sigma_t`` [m] (``slack``, fixed data, default 0) lets a deficit
  that exists at the start (a cut-in) be closed over time instead of at once (``planner.game_builder``).
* ``Bound``: ``sign (x[index] - bound) <= 0`` (speed in [0, v_max]).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

INACTIVE = -1e3  # value of g [m or m/s] at steps where a constraint does not apply


@dataclass(frozen=True)
class Spacing:
    """Speed-dependent spacing of the follower (p_x at x[f], then p_y, v_x) behind the leader
    (at x[l]). Lengths L, widths W [m]; s0 [m], time_headway T_h [s], decel b [m/s2] > 0;
    lateral_gate [m] > 0; eps [m] the smoothing of the braking-distance max."""

    n: int
    f: int
    l: int
    key: tuple
    len_f: float = 5.0
    len_l: float = 5.0
    wid_f: float = 1.8
    wid_l: float = 1.8
    s0: float = 2.0
    time_headway: float = 1.5
    decel: float = 3.5
    lateral_gate: float = 1.0
    eps: float = 0.5
    slack: np.ndarray | None = None  # [m] sigma_t >= 0 per step [T+1] (None: 0)

    def __post_init__(self):
        if self.slack is not None:
            sl = np.array(self.slack, dtype=float).ravel()
            if np.any(sl < 0) or not np.all(np.isfinite(sl)):
                raise ValueError("spacing: slack must be finite and >= 0")
            sl.setflags(write=False)
            object.__setattr__(self, "slack", sl)
        if self.f == self.l or min(self.f, self.l) < 0 or max(self.f, self.l) + 2 >= self.n:
            raise ValueError(f"spacing: bad agent indices ({self.f}, {self.l}) for n={self.n}")
        if not (self.decel > 0 and self.lateral_gate > 0 and self.eps > 0 and self.time_headway >= 0
                and self.s0 >= 0):
            raise ValueError("spacing: decel, lateral_gate, eps must be > 0; s0, time_headway >= 0")

    @property
    def cols(self) -> tuple[int, ...]:
        return (self.f, self.f + 1, self.f + 2, self.l, self.l + 1, self.l + 2)

    def required(self, vf: np.ndarray, vl: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Smoothed required gap [m] and its derivatives w.r.t. v_f and v_l."""
        z = (vf * vf - vl * vl) / (2.0 * self.decel)
        root = np.sqrt(z * z + self.eps * self.eps)
        smax = 0.5 * (z + root)
        dz = 0.5 * (1.0 + z / root)
        return (self.s0 + self.time_headway * vf + smax, self.time_headway + dz * vf / self.decel,
                -dz * vl / self.decel)

    def gate(self, dy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Lateral gate gamma in [0, 1] and d gamma / d dy, dy = y_f - y_l."""
        half = 0.5 * (self.wid_f + self.wid_l)
        c = np.abs(dy) - half
        span = self.lateral_gate + half
        s = np.clip((self.lateral_gate - c) / span, 0.0, 1.0)
        inner = (s > 0.0) & (s < 1.0)
        dgam_ds = 6.0 * s * (1.0 - s)
        return s * s * (3.0 - 2.0 * s), np.where(inner, -dgam_ds * np.sign(dy) / span, 0.0)

    def evaluate(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        xf, yf, vf = X[:, self.f], X[:, self.f + 1], X[:, self.f + 2]
        xl, yl, vl = X[:, self.l], X[:, self.l + 1], X[:, self.l + 2]
        gap = (xl - xf) - 0.5 * (self.len_f + self.len_l)  # models.spacing.bumper_gap
        req, dreq_vf, dreq_vl = self.required(vf, vl)
        h = req - gap
        if self.slack is not None:
            h = h - self.slack
        gam, dgam = self.gate(yf - yl)
        g = gam * h
        J = np.stack([gam, dgam * h, gam * dreq_vf, -gam, -dgam * h, gam * dreq_vl], axis=-1)
        on = xf <= xl
        on[0] = False
        return np.where(on, g, INACTIVE), np.where(on[:, None], J, 0.0)


@dataclass(frozen=True)
class Bound:
    """``sign (x[index] - bound) <= 0`` (sign +1: an upper bound, -1: a lower bound), steps 1..T."""

    n: int
    index: int
    sign: float
    bound: float
    key: tuple

    def __post_init__(self):
        if self.sign not in (1.0, -1.0) or not 0 <= self.index < self.n:
            raise ValueError("bound: sign must be +1 or -1 and the index inside the state")

    @property
    def cols(self) -> tuple[int, ...]:
        return (self.index,)

    def evaluate(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        g = self.sign * (X[:, self.index] - self.bound)
        g[0] = INACTIVE
        J = np.full((X.shape[0], 1), self.sign)
        J[0] = 0.0
        return g, J
